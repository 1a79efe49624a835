"""Realtime mode in one process on the virtual bus at 1 kHz for 10 s: absolute deadlines keep
the phase, overruns are skipped and counted, lateness and execution time are recorded.

The emulator and the daemon share one GIL here, so lateness and overruns are those of this
machine, not of the daemon: the checks are about bookkeeping and phase, each bounded by what
the protocol and the log's own measurements allow, and that `replay` reproduces the log. How
well the links are held depends on the stalls of the machine (a stall runs the plant open loop
with the last current), so the tracking is reported, not asserted; control itself is checked
bit for bit against `simulate` in lockstep (test_daemon_lockstep.py).
"""

from __future__ import annotations

import numpy as np

from dedc_hil import simulate
from dedc_hil.analysis.replay import replay_log
from dedc_hil.config import load_scenario
from dedc_hil.runtime.demo import run_demo
from tests.integration.test_daemon_support import HIL_FIG9C, event_texts

# The settling time the tracking report allows after a stall: the PD puts a double pole at
# -20 rad/s on G*, and (1 + 20 t) e^(-20 t) is 5e-4 at 0.5 s (1 rad down to the hold's figure).
SETTLE_S = 0.5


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
    assert len(c.seq) + skipped == c.seq[-1] - c.seq[0] + 1
    # The run covered its 10 s of cycles, each recorded or counted as skipped, none hidden:
    # the gaps in the log, and the cycles after the last record (a stall at the very end;
    # a run stopped early would fail here). Cycles before the first record are overruns or
    # the wait for the drives' first TPDOs (not recorded, not an overrun).
    counted = skipped + (10_000 - 1 - int(c.seq[-1]))
    assert counted <= report.overruns <= counted + int(c.seq[0]), (report.overruns, counted)
    if skipped:
        assert any(t.startswith("overrun: woke") for t in event_texts(log))
    # After the skip logic no cycle runs a period or more behind its deadline.
    assert np.all(late >= 0) and np.all(late < period_us)
    # Phase: CLOCK_REALTIME at each SYNC (log time) follows seq * period on an independent
    # clock. The residual after the recorded lateness is the time from the wake-up to the SYNC's
    # time stamp, taken within the cycle, less cycle 0's: so it lies between -exec_us of
    # cycle 0 and exec_us of the cycle itself (a stall between the wake-up and the stamp is in
    # both). A schedule that drifted (deadlines relative to the wake-up) leaves that band as
    # the run goes on; so would a late figure measured against the wrong deadline.
    t_us = (c.log_time_ns - c.log_time_ns[0]) / 1000.0
    residual = t_us - (c.seq - c.seq[0]) * period_us - (late - late[0])
    outside = (residual > ex) | (residual < -ex[0])
    print(
        f"phase residual p99 {np.percentile(np.abs(residual), 99):.0f} us, max "
        f"{np.abs(residual).max():.0f} us; outside [-exec_0, exec_k]: {int(outside.sum())}"
    )
    assert not outside.any(), (np.flatnonzero(outside)[:5], residual[outside][:5])
    # Tracking, reported: cycles judged are those of the hold after the load step's transient
    # (t >= 2 s) and at least SETTLE_S after the last measured stall (skipped cycles or a held
    # TPDO1); the design's figure over the same hold is that of `simulate`.
    err = np.abs(c.q - c.q_ref).max(axis=1)
    stalled = np.diff(c.seq, prepend=c.seq[0] - 1) > 1
    if c.missed is not None:
        stalled |= c.missed.any(axis=1)
    stall_t = np.where(stalled, c.t, -np.inf)
    since_stall = c.t - np.maximum.accumulate(stall_t)
    judged = (c.t >= 2.0) & (since_stall >= SETTLE_S)
    design = simulate.run(load_scenario(HIL_FIG9C), keep_trace=True)
    d_err = np.abs(design.cycle["q"] - design.cycle["q_ref"]).max(axis=1)[design.t >= 2.0]
    print(
        f"largest following error {err.max():.3f} rad; {int(stalled.sum())} cycles after a "
        f"stall; hold judged on {int(judged.sum())} cycles >= {SETTLE_S} s after one: max "
        f"{err[judged].max() if judged.any() else float('nan'):.2e} rad (simulate "
        f"{d_err.max():.2e} rad); final q {c.q[-1].round(4)}"
    )
    # The log proves the commands, overruns included: the core stepped along the logged
    # measurements (catching up the skipped cycles as the daemon did) gives every one again.
    replayed = replay_log(report.log_paths)
    print(f"replay: {replayed.cycles} cycles, match {replayed.matched}, {skipped} skipped")
    assert replayed.matched, replayed.first
    # How many of the 10,000 cycles ran is a figure of this machine's load (other test runs
    # share its 2 CPUs; 26-95 % seen), not of the daemon: reported. A collapse of the schedule
    # still fails above: a skipped cycle sends no SYNC, so a gap longer than the emulated
    # drives' SYNC watchdog (watchdog.sync_timeout_s, 0.5 s by default) faults them and the run
    # does not end with exit 0.
    print(f"cycles run: {len(c.seq)} of 10000 ({len(c.seq) / 100:.0f} %)")
