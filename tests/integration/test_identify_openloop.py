"""Open-loop identification (issue 16's second mode): a current excitation under a hard
current limit, stopped by the scenario's position window. identify_openloop through simulate
and through the daemon against the emulator in process; the window tripping in both, and
replay deciding it again from the daemon's log."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from dedc_hil import simulate
from dedc_hil.analysis import identify as idf
from dedc_hil.analysis.replay import replay_log
from dedc_hil.config import ExitCode, load_scenario
from tests.integration.test_daemon_support import event_texts, run_hil
from tests.integration.test_identify_sim import G, check_against_truth, dedc_hil
from tests.unit.helpers import SCENARIOS

OPENLOOP = SCENARIOS / "identify_openloop.yaml"
WINDOW_RAD = 1.0
TOO_LARGE_A = 0.1  # per tone: link 1, a free inertia, drifts out of the window


def _q_within_window(q: np.ndarray, q0: float) -> float:
    return float(np.max(np.abs(q - q0)))


def test_simulate_then_identify_recovers_the_links(tmp_path):
    scenario = load_scenario(OPENLOOP)
    assert scenario.controller.pd is None and scenario.controller.open_loop.window_rad == 1.0
    log = tmp_path / "sim.mcap"
    r = dedc_hil("simulate", str(OPENLOOP), "--out", str(log))
    assert r.returncode == 0, r.stderr
    r = dedc_hil("identify", str(log), "--json")
    assert r.returncode == 0, r.stderr
    fits = json.loads(r.stdout)["links"]
    for fit, link in zip(fits, scenario.plant.links, strict=True):
        check_against_truth(fit, link)
        assert fit["nrmse"] < 0.05, fit
    # the loaded links' weight is identified in open loop too
    assert fits[2]["gravity_over_J"] == pytest.approx(0.279 * G * 0.05 / 0.0003, rel=1e-3)


def test_simulate_stops_at_the_window_exit_1(tmp_path):
    text = OPENLOOP.read_text().replace("amplitude_A: 0.02", f"amplitude_A: {TOO_LARGE_A}")
    assert text != OPENLOOP.read_text()
    path = tmp_path / "too_large.yaml"
    path.write_text(text)
    r = dedc_hil("simulate", str(path), "--out", str(tmp_path / "too_large.mcap"))
    assert r.returncode == ExitCode.FAULT, r.stderr
    assert "stopped: drive node 1: link 1 left the position window at cycle " in r.stderr
    assert "(window +-1.0 rad)" in r.stderr


def test_daemon_run_inside_the_window_completes_and_identifies(tmp_path):
    scenario = load_scenario(OPENLOOP)
    run = run_hil(tmp_path, scenario, daemon={"faults.max_following_error_rad": 0.05})
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    c = run.log.cycles
    assert len(c) == scenario.n_cycles
    # a following-error limit far below the links' motion does not apply in open loop
    assert _q_within_window(c.q, -1.5707963) > 0.3
    np.testing.assert_array_equal(c.q_ref, np.full_like(c.q, -1.5707963))
    assert np.max(np.abs(c.u)) < 0.2 and not c.saturated.any()
    result = idf.identify_arrays(c.seq, c.q, c.u, c.saturated, None, scenario.period_s)
    assert result.ok, [f.problem for f in result.links]
    for fit, link in zip(result.as_dict()["links"], scenario.plant.links, strict=True):
        check_against_truth(fit, link)


def test_daemon_stops_when_a_link_leaves_the_window_and_replay_decides_it_again(tmp_path):
    base = load_scenario(OPENLOOP)
    traj = dataclasses.replace(base.trajectory, amplitude_A=TOO_LARGE_A)
    scenario = dataclasses.replace(base, trajectory=traj, duration_s=4.0)
    run = run_hil(tmp_path, scenario, daemon={"record.can": True})
    r = run.report
    assert r.exit_code == ExitCode.FAULT
    assert r.fault.startswith("drive node 1: link 1 left the position window at cycle "), r.fault
    assert r.fault.endswith(f"(window +-{WINDOW_RAD} rad)"), r.fault
    c = run.log.cycles
    detected = int(c.seq[-1]) + 1  # lockstep: the cycle after the last recorded one
    assert f"at cycle {detected}:" in r.fault
    assert _q_within_window(c.q, -1.5707963) <= WINDOW_RAD  # every sent cycle was inside
    assert f"FAULT: {r.fault}" in event_texts(run.log)
    for node in run.emulator["nodes"].values():
        assert node["applied_per_mille"] == 0
    result = replay_log(r.log_paths)
    assert result.matched
    f = result.fault
    assert f is not None and f.reproduced, f and f.as_dict()
    assert f.seq == detected
    # simulate runs the same check: the same cycle, the same reason
    with pytest.raises(simulate.Stopped) as stop:
        simulate.run(scenario)
    assert stop.value.trip.reason == r.fault
