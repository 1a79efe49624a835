"""Realtime mode in one process on the virtual bus at 1 kHz for 10 s: absolute deadlines keep
the phase, overruns are skipped and counted, lateness and execution time are recorded.

The emulator and the daemon share one GIL here, so lateness and overruns are those of this
machine, not of the daemon; the checks are about bookkeeping and phase, with tolerances wide
enough for stalls of tens of milliseconds. That the links were kept under control is
checked too (the following error).
"""

from __future__ import annotations

import numpy as np

from dedc_hil.analysis.replay import replay_log
from dedc_hil.runtime.demo import run_demo
from tests.integration.test_daemon_support import HIL_FIG9C, event_texts


def test_realtime_1khz_virtual_bus_keeps_phase_and_counts_overruns(tmp_path):
    report, text = run_demo(HIL_FIG9C, tmp_path / "rt.mcap", mode="realtime", duration_s=10.0)
    print("\n" + text)
    assert report.exit_code == 0, report.fault
    from dedc_hil.recorder.reader import read_log

    log = read_log(report.log_paths)
    c = log.cycles
    period_us = 1000.0
    late, ex = c.late_us, c.exec_us
    skipped = int(np.sum(np.diff(c.seq) - 1))
    print(
        f"1 kHz virtual: {len(c.seq)} cycles, late p50 {np.percentile(late, 50):.0f} us, "
        f"p99 {np.percentile(late, 99):.0f} us, max {late.max():.0f} us; exec p50 "
        f"{np.percentile(ex, 50):.0f} us, p99 {np.percentile(ex, 99):.0f} us; "
        f"overruns {report.overruns} cycles in {report.overrun_events} events; "
        f"TPDOs held {report.missed_tpdo}"
    )
    # The run covered its 10 s of cycles, each recorded or counted as skipped.
    assert c.seq[-1] >= 9990
    assert len(c.seq) + skipped == c.seq[-1] - c.seq[0] + 1
    # Every skipped cycle is counted, none hidden (the last tick may skip past the end).
    assert skipped <= report.overruns <= skipped + (10_000 - c.seq[-1])
    if skipped:
        assert any(t.startswith("overrun: woke") for t in event_texts(log))
    # After the skip logic no cycle runs a period or more behind its deadline.
    assert np.all(late >= 0) and np.all(late < period_us)
    # Phase: CLOCK_REALTIME at each SYNC (log time) follows seq * period on an independent
    # clock, within the recorded lateness (plus clock-reading jitter).
    t_us = (c.log_time_ns - c.log_time_ns[0]) / 1000.0
    residual = t_us - (c.seq - c.seq[0]) * period_us - (late - late[0])
    assert np.percentile(np.abs(residual), 99) < 500.0
    assert np.abs(residual).max() < 50_000.0  # a stall between wake-up and SYNC
    # Control was kept, not only the timing: timing bookkeeping alone passes while the links
    # run away. The bound is config/dedc-hil.yaml's faults.max_following_error_rad.
    following_rad = float(np.abs(c.q - c.q_ref).max())
    print(f"largest following error {following_rad:.3f} rad; final q {c.q[-1].round(4)}")
    assert following_rad < 0.5
    # The log proves the commands, overruns included: the core stepped along the logged
    # measurements (catching up the skipped cycles as the daemon did) gives every one again.
    replayed = replay_log(report.log_paths)
    print(f"replay: {replayed.cycles} cycles, match {replayed.matched}, {skipped} skipped")
    assert replayed.matched, replayed.first
    # Most cycles ran. This 2-CPU VM alone (an idle CycleClock, no bus) overruns ~10 % of 1 ms
    # cycles, and other test runs share it: only a collapse of the schedule fails here.
    assert len(c.seq) > 5000
