"""Drive profiles in process (virtual bus): the daemon against the emulator of each shipped
profile, bit-identical to `simulate` of the same scenario; the units of CiA 402 honoured."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dedc_hil import simulate
from dedc_hil.config import DriveUnits, ExitCode
from dedc_hil.fieldbus import profile
from sim_device.truth import MemoryTruth
from tests.integration.test_daemon_support import hil_scenario, run_hil

PROFILES = ["cst_default", "rated_torque_mismatch", "geared_velocity"]


def _on_profile(name: str, duration_s: float):
    return dataclasses.replace(hil_scenario(duration_s=duration_s), drive=DriveUnits(profile=name))


@pytest.mark.parametrize("name", PROFILES)
def test_daemon_on_each_profile_is_bit_identical_to_simulate(tmp_path, name):
    scenario = _on_profile(name, 1.6)  # past the load step at 1.5 s
    truth = MemoryTruth()
    run = run_hil(tmp_path, scenario, truth=truth)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    c = run.log.cycles
    assert np.array_equal(c.seq, np.arange(scenario.n_cycles))
    assert c.missed is None
    expected = simulate.run(scenario, keep_trace=True)
    assert np.array_equal(c.u, expected.cycle["u"])
    applied = np.array([r.i for r in truth.records[: scenario.n_cycles]])
    assert np.array_equal(applied, expected.truth["i"])


def test_torque_is_per_mille_of_rated_torque_not_rated_current(tmp_path):
    """0x6076 = 120 mN·m, K_t = 0.05 N·m/A, 0x6075 = 2 A: the current the emulated drive
    applies (/sim/truth i) is the DE's u only if the master scales by 0x6076 / K_t = 2.4 A;
    scaled by the rated current it would be 1.2 x u."""
    units = profile.resolve_units(DriveUnits(profile="rated_torque_mismatch"), "test")
    assert units.full_scale_A == pytest.approx(2.4)
    assert units.rated_current_A == 2.0
    scenario = _on_profile("rated_torque_mismatch", 0.5)
    truth = MemoryTruth()
    run = run_hil(tmp_path, scenario, truth=truth)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    u = run.log.cycles.u
    applied = np.array([r.i for r in truth.records[: len(u)]])
    moving = np.abs(u) > 0.05
    assert moving.sum() > 100
    assert np.array_equal(applied[moving], u[moving])
