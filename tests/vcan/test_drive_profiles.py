"""Each shipped drive profile on a real SocketCAN vcan0: dedc-sim emulating it and
`dedc-hil run` configuring it, two processes in lockstep, 5 s of hil_fig9c's motion; /cycle
`u` bit-identical to `simulate` of the same scenario (the profile's units and quantisation
modelled), one /cycle per cycle, no value held."""

from __future__ import annotations

import time

import numpy as np
import pytest
import yaml

from dedc_hil import simulate
from dedc_hil.config import load_scenario
from dedc_hil.recorder.reader import read_log
from tests.vcan.test_faults_support import (
    PATIENT_SYNC_TIMEOUT_S,
    SCENARIOS,
    Daemon,
    Sim,
    daemon_config,
)

PROFILES = ["cst_default", "rated_torque_mismatch", "geared_velocity", "fixed_mapping"]
# 2.5 s of hil_fig9c: the move (0-1 s), the hold, the disturbance step at 1.5 s and a second
# of the DE estimating it, every phase a profile's scaling shows in. test_daemon_e2e runs the
# whole 5 s twice on the default profile.
N_CYCLES = 2500


def _scenario_on(tmp_path, profile: str):
    data = yaml.safe_load((SCENARIOS / "hil_fig9c.yaml").read_text())
    data["drive"] = {"profile": profile}
    data["duration_s"] = N_CYCLES * data["period_s"]
    path = tmp_path / f"hil_fig9c_{profile}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.parametrize("profile", PROFILES)
def test_profile_lockstep_two_processes_bit_identical_to_simulate(tmp_path, profile):
    path = _scenario_on(tmp_path, profile)
    scenario = load_scenario(path)
    trace = simulate.run(scenario, keep_trace=True)
    config = daemon_config(
        tmp_path,
        drives={"eds": None},  # each node's EDS is its profile's
        cycle={"lockstep_timeout_s": 3.0},  # the guest freezes at times (as test_daemon_e2e)
        record={"can": False},
    )
    sim = Sim(tmp_path, path, eds=None, watchdog={"sync_timeout_s": PATIENT_SYNC_TIMEOUT_S})
    try:
        duration = ("--duration", str(scenario.duration_s))
        daemon = Daemon(tmp_path, config, path, "--mode", "lockstep", *duration)
        assert daemon.wait(180) == 0, daemon.stderr()
        wall = time.monotonic() - daemon.started
    finally:
        sim.stop()
    log = read_log(daemon.out)
    c = log.cycles
    assert log.files[0].complete
    assert np.array_equal(c.seq, np.arange(N_CYCLES))  # one /cycle per cycle, no gaps
    assert c.missed is None  # no value was ever held
    assert np.array_equal(c.u, trace.cycle["u"])  # the profile's quantisation and all
    assert np.abs(c.u).max() > 0.05  # it moved
    print(f"\nvcan lockstep on {profile}: {N_CYCLES} cycles, {wall:.1f} s wall incl. start-up")
