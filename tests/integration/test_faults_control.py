"""Loss of control that no drive reports (in-process, virtual bus): an encoder that freezes or
jumps leaves the drive OPERATION ENABLED, so only the daemon's own checks
(faults.max_following_error_rad, faults.max_saturated_s) can stop the current.

Without them (the defaults), a frozen encoder pins the current at the limit for as long as the
run lasts and exits 0: the first test shows that, so the checks' value is measured, not assumed.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dedc_hil.analysis.replay import replay_log
from dedc_hil.config import ExitCode
from sim_device.config import FaultSpec
from tests.integration.test_daemon_support import event_texts, hil_scenario, run_hil

LIMIT_A = 5.0
CHECKS = {
    "faults.max_following_error_rad": 0.25,
    "faults.max_saturated_s": 0.25,
    "record.can": True,  # for the replay of the fault's cycle
}


def _limited(duration_s: float):
    s = hil_scenario(duration_s=duration_s)
    return dataclasses.replace(s, controller=dataclasses.replace(s.controller, current_limit_A=5.0))


def _assert_replay_trips_as_the_daemon(run) -> None:
    detected = run.log.cycles.seq[-1] + 1  # lockstep: the cycle after the last recorded one
    result = replay_log(run.report.log_paths)
    assert result.matched  # the logged cycles themselves replay bit for bit
    f = result.fault
    assert f is not None, "replay did not see the log's control fault"
    print(f"replay: {f.as_dict()}")
    assert f.replayed == run.report.fault and f.logged == run.report.fault, f.as_dict()
    assert f.seq == detected
    assert f.reproduced


def test_without_the_checks_a_frozen_encoder_holds_the_limit_to_the_end(tmp_path):
    freeze = FaultSpec(kind="freeze_encoder", nodes=(2,), from_cycle=300)
    run = run_hil(tmp_path, _limited(1.0), faults=(freeze,))
    assert run.report.exit_code == ExitCode.OK  # nothing noticed
    c = run.log.cycles
    pinned = np.flatnonzero(c.saturated[:, 1])
    print(f"\nno checks: node 2 at the {LIMIT_A} A limit in {pinned.size} of {len(c)} cycles")
    assert pinned.size > 400 and np.all(c.saturated[pinned[0] :, 1])


def test_frozen_encoder_during_the_move_is_a_following_error(tmp_path):
    freeze = FaultSpec(kind="freeze_encoder", nodes=(2,), from_cycle=300)
    run = run_hil(tmp_path, _limited(1.0), faults=(freeze,), daemon=CHECKS)
    r = run.report
    assert r.exit_code == ExitCode.FAULT
    assert r.fault.startswith("drive node 2: following error "), r.fault
    detected = run.log.cycles.seq[-1] + 1
    print(f"\nfreeze at 300 during the move: following error at cycle {detected}")
    assert detected - 300 < 400
    assert "stop: quick stop confirmed by every answering drive" in event_texts(run.log)
    for node in run.emulator["nodes"].values():
        assert node["applied_per_mille"] == 0
    _assert_replay_trips_as_the_daemon(run)


def test_frozen_encoder_at_standstill_is_caught_by_the_saturation_time(tmp_path):
    """At the hold the measured error stays ~0: the DE integrates the motion it cannot see
    until the current reaches the limit, and the saturation time ends it."""
    freeze = FaultSpec(kind="freeze_encoder", nodes=(2,), from_cycle=1800)
    run = run_hil(tmp_path, _limited(4.0), faults=(freeze,), daemon=CHECKS)
    r = run.report
    assert r.exit_code == ExitCode.FAULT
    assert r.fault.startswith("drive node 2: current at the limit (5 A) for 251 cycles"), r.fault
    detected = run.log.cycles.seq[-1] + 1
    print(f"\nfreeze at 1800 at standstill: saturation fault at cycle {detected}")
    assert 1800 < detected < 4000  # after the freeze, before the run's end
    # the trip is the limit's 251st cycle in a row (0.25 s at 1 kHz, then one more): the log's
    # last 250 cycles are node 2's run at the limit (the tripping cycle is not logged), and
    # the cycle before them was not at it
    sat = run.log.cycles.saturated[:, 1]
    assert sat[-250:].all() and not sat[-251]
    _assert_replay_trips_as_the_daemon(run)


def test_encoder_jump_is_a_following_error_at_once_and_its_command_is_not_sent(tmp_path):
    jump = FaultSpec(kind="glitch_encoder", nodes=(3,), from_cycle=1800, counts=200_000)
    run = run_hil(tmp_path, _limited(2.5), faults=(jump,), daemon=CHECKS)
    r = run.report
    assert r.exit_code == ExitCode.FAULT
    assert r.fault.startswith("drive node 3: following error 1.19"), r.fault
    c = run.log.cycles
    assert c.seq[-1] == 1799  # the cycle with the jump is not recorded: its command never went
    # After the last normal cycle's three RPDOs, only quick-stop words with 0 A follow.
    rpdos = [f for f in run.log.can if f.direction == "tx" and 0x201 <= f.can_id <= 0x203]
    from dedc_hil.fieldbus import cia402

    words = [cia402.decode_rpdo1(f.data) for f in rpdos]
    enable = [i for i, (cw, _) in enumerate(words) if cw == 0x0F]
    after = words[enable[-1] + 1 :]
    assert after and all(cw in (0x02, 0x00) and t == 0 for cw, t in after), after[:6]
    _assert_replay_trips_as_the_daemon(run)
