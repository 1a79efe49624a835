#!/usr/bin/env python3
"""Benchmarks 4 and 5: `dedc-hil demo` (daemon + emulator in one process, python-can virtual
bus) in lockstep (throughput) and in realtime at 1 kHz (SYNC lateness), the latter side by
side with `cyclictest` at the same period on the same machine.

4. lockstep: `run_demo(mode="lockstep")`, cycles / `Report.cycling_s`, as a multiple of real
   time (x period); reference: offline `simulate` of the same scenario (the same core and
   physics with no bus and no daemon), same run.
5. realtime: `run_demo(mode="realtime", duration_s=S/6)`: SYNC lateness = wake-up time minus
   the absolute CLOCK_MONOTONIC deadline (`rt.CycleClock`), p50/p99/max, overruns; then
   ``cyclictest -q -t1 -i<period us> -l<cycles> -h<bins>`` (one SCHED_OTHER thread like the
   daemon's default config: no -p, no -m), its latency histogram read for p50/p99/max; then
   a plain Python loop on `rt.CycleClock`; the three in six turns (`_measured_in_turns`).
   cyclictest is the rt-tests package: ``apt-get install -y rt-tests``; nothing is installed
   here, the benchmark says so when it is missing.

    .venv/bin/python tools/bench/demo.py [--jitter-seconds 60]
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import idlepoll
import numpy as np
from gilwait import gil_wait_probe
from stats import Section, ratio_text, verdict

from dedc_hil import simulate
from dedc_hil.runtime import rt
from dedc_hil.runtime.daemon_config import load_config, with_overrides
from dedc_hil.runtime.demo import demo_scenario, run_demo

HISTOGRAM_BINS_US = 100_000  # cyclictest histogram range: lateness past 100 ms is "overflow"
P99_TARGET_FACTOR = 3.0  # issue 14 goal 7: SYNC lateness p99 at most 3x cyclictest's
LATE_COUNT_TARGET_FACTOR = 2.0  # ... and wake-ups later than a period at most 2x its count


def bench_lockstep_demo(duration_s: float | None = None) -> Section:
    s = Section("4", "In-process lockstep (demo, virtual bus)")
    scenario, _ = demo_scenario(None)
    with tempfile.TemporaryDirectory(prefix="dedc-bench-demo-") as tmp:
        report, _ = run_demo(None, Path(tmp) / "lockstep.mcap", "lockstep", duration_s=duration_s)
    if report.exit_code != 0:
        s.skipped = f"demo failed: {report.fault}"
        return s
    rate = report.cycles / report.cycling_s
    n_sim = report.cycles
    t0 = time.perf_counter()
    simulate.run(scenario if duration_s is None else _with_duration(scenario, duration_s))
    sim_rate = n_sim / (time.perf_counter() - t0)
    period = scenario.period_s
    s.add(
        "cycles per second (daemon + emulator + recorder, lockstep)",
        f"{rate:,.0f} cycles/s = {rate * period:.2f}x real time",
        f"offline simulate (no bus): {sim_rate:,.0f} cycles/s = {sim_rate * period:.1f}x",
        ratio_text(rate, sim_rate),
        "",
        "",
    )
    s.notes.append(
        f"{report.cycles} cycles of {scenario.name} at {1 / period:g} Hz; rate over "
        "Report.cycling_s (first SYNC to end of loop: bring-up and stop not counted). "
        "Emulator, daemon and recorder share one interpreter (one GIL)."
    )
    s.data = {"cycles": report.cycles, "cycles_per_s": rate, "simulate_cycles_per_s": sim_rate}
    return s


def _with_duration(scenario, duration_s):
    import dataclasses

    return dataclasses.replace(scenario, duration_s=duration_s)


# -- realtime jitter ----------------------------------------------------------------------------


def cyclictest(period_us: int, cycles: int) -> dict | None:
    """Run cyclictest; None when it is not installed. Percentiles from its µs histogram."""
    run = _cyclictest_run(period_us, cycles)
    return None if run is None else _cyclictest_figures([run], period_us)


def _cyclictest_run(period_us: int, cycles: int, priority: int | None = None) -> dict | None:
    """One cyclictest run (SCHED_FIFO at ``priority`` if given): its command, µs histogram,
    overflows and summary lines."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return None
    cmd = [exe, "-q", "-t1", f"-i{period_us}", f"-l{cycles}", f"-h{HISTOGRAM_BINS_US}"]
    cmd += [f"-p{priority}"] if priority else []
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    counts = np.zeros(HISTOGRAM_BINS_US, dtype=np.int64)
    summary: dict[str, int] = {}
    for line in out.splitlines():
        if line.startswith("#"):
            key, _, value = line[1:].partition(":")
            first = value.split()[0] if value.split() else ""
            if first.isdigit():
                summary[key.strip()] = int(first)
            continue
        parts = line.split()
        if len(parts) == 2 and parts[0].isdigit():
            counts[int(parts[0])] = int(parts[1])
    return {
        "command": " ".join(["cyclictest", *cmd[1:]]),
        "histogram": counts,
        "overflow": summary.get("Histogram Overflows", 0),
        "max": float(summary.get("Max Latencies", 0)),
        "avg": float(summary.get("Avg Latencies", 0)),
    }


def _cyclictest_figures(runs: list[dict], period_us: int) -> dict:
    """The figures of one or more cyclictest runs as one: histograms summed, the worst max."""
    counts = sum(r["histogram"] for r in runs)
    overflow = sum(r["overflow"] for r in runs)
    total = int(counts.sum()) + overflow
    cum = np.cumsum(counts)

    def pct(q: float) -> float:
        i = int(np.searchsorted(cum, q * total))
        return float(i) if i < HISTOGRAM_BINS_US else float("inf")

    per_run = [int(r["histogram"].sum()) + r["overflow"] for r in runs]
    return {
        "command": runs[0]["command"] + (f", {len(runs)} runs" if len(runs) > 1 else ""),
        "cycles": total,
        "p50": pct(0.50),
        "p99": pct(0.99),
        "max": max(r["max"] for r in runs),
        "avg": float(np.average([r["avg"] for r in runs], weights=per_run)),
        "over_period": int(counts[period_us:].sum()) + overflow,
    }


def logged_lateness_us(paths: list[str], period_us: int) -> dict[str, np.ndarray]:
    """Per cycle, from the log: "late" as the daemon reports it, "unskipped" against the FIRST
    deadline the cycle missed, and "exec" (µs); empty without realtime fields.

    After an overrun the daemon skips to the latest deadline already passed and reports
    lateness against that one (so Report.late_us stays below a period); cyclictest never
    skips. late_us + skipped * period is the figure cyclictest would have shown for it, and
    its count of wake-ups later than a period counts each deadline of the stall (after one,
    its timer fires for every period passed), so a cycle late by L counts floor(L / period).
    """
    from dedc_hil.recorder.reader import read_log

    c = read_log(paths).cycles
    if c.late_us is None or len(c.seq) == 0:
        return {}
    seq = np.asarray(c.seq, dtype=np.int64)
    skipped = np.diff(seq, prepend=seq[0] - 1) - 1
    late = np.asarray(c.late_us, dtype=np.float64)
    kept = np.isfinite(late)
    exec_us = np.asarray(c.exec_us, dtype=np.float64) if c.exec_us is not None else late * np.nan
    return {
        "late": late[kept],
        "unskipped": (late + skipped * period_us)[kept],
        "exec": exec_us[np.isfinite(exec_us)],
    }


def _lateness_figures(late_us: np.ndarray, period_us: int) -> dict[str, float]:
    """Percentiles of lateness against the first missed deadline (µs), and the wake-ups later
    than a period as cyclictest counts them."""
    if late_us.size == 0:
        return {}
    return {
        "p50": float(np.percentile(late_us, 50)),
        "p99": float(np.percentile(late_us, 99)),
        "max": float(late_us.max()),
        "over_period": _deadlines_passed(late_us, period_us),
        "n": int(late_us.size),
    }


def _deadlines_passed(late_us: np.ndarray, period_us: int) -> int:
    """Wake-ups later than a period as cyclictest counts them: a stall of L costs every
    deadline it passed, floor(L / period) of them."""
    return int((np.asarray(late_us) // period_us).clip(min=0).sum())


def plain_python_loop(period_us: int, cycles: int) -> np.ndarray:
    """The floor for a Python-timed loop here: `rt.CycleClock` alone in one thread, no work;
    each wake-up's lateness against the first missed deadline (µs)."""
    from dedc_hil.runtime import rt

    period_ns = period_us * 1000
    clock = rt.CycleClock(period_ns)
    late_ns = np.zeros(cycles, dtype=np.int64)
    for k in range(cycles):
        tick = clock.wait_next()
        late_ns[k] = tick.late_ns + tick.skipped * period_ns
    return late_ns / 1000.0


JITTER_BLOCKS = 6  # the demo, cyclictest and the plain loop take turns, this many each
RT_PRIORITY = 50  # the tuned runs' SCHED_FIFO priority, the daemon's and cyclictest's
# The demo's daemon settings, each followed by cyclictest as tuned: the defaults (SCHED_OTHER,
# goal 7's row), SCHED_FIFO, and SCHED_FIFO with realtime.idle_poll.
TUNED = {
    "": {},
    "fifo": {"realtime.priority": RT_PRIORITY},
    "fifo_idle_poll": {"realtime.priority": RT_PRIORITY, "realtime.idle_poll": True},
}


def _measured_in_turns(seconds: float, period_us: int):
    """The demo, cyclictest and the plain loop one after the other, in JITTER_BLOCKS turns
    of seconds / JITTER_BLOCKS each (one turn under 30 s): this machine's stalls change from
    minute to minute (cyclictest's late wake-ups: 14 and 99 in two runs three minutes apart,
    2026-12-24), and one minute each would compare different minutes. Returns, by TUNED's
    keys, the demo's turns (`Turns`: reports, logged lateness and execution times, GIL
    waits, cyclictest's runs beside them), and the plain loop's lateness (µs)."""
    n = JITTER_BLOCKS if seconds >= 30 else 1
    turn_s = seconds / n
    turn_cycles = int(round(turn_s * 1e6 / period_us))
    plain = []
    runs = {key: Turns() for key in TUNED}
    # cyclictest (a child of this thread) and the plain loop with the 1 ns timer slack of the
    # daemon's control thread, as in every run since the first; the daemon itself gives this
    # thread back as it found it after each run (rt.calling_thread_kept)
    rt.apply_realtime(rt.RealtimeSettings(timer_slack_ns=1))
    with idlepoll.stopped_pollers() as pollers:
        for turn in range(n):
            for key, overrides in TUNED.items():
                run = runs[key]
                base = with_overrides(load_config(None), **overrides) if overrides else None
                with (
                    tempfile.TemporaryDirectory(prefix="dedc-bench-rt-") as tmp,
                    gil_wait_probe() as w,
                ):
                    report, _ = run_demo(
                        None, Path(tmp) / "rt.mcap", "realtime", duration_s=turn_s, base_config=base
                    )
                    run.logged.append(logged_lateness_us(report.log_paths, period_us))
                run.reports.append(report)
                run.waits.extend(w or [])
                # cyclictest as the daemon's run before it: its priority, its pollers
                polled = overrides.get("realtime.idle_poll", False)
                with idlepoll.running(pollers) if polled else contextlib.nullcontext():
                    ct = _cyclictest_run(
                        period_us, turn_cycles, overrides.get("realtime.priority")
                    )
                if ct is not None:
                    run.ct_runs.append(ct)
            plain.append(plain_python_loop(period_us, turn_cycles))
            print(f"  bench 5: turn {turn + 1} of {n} done", file=sys.stderr, flush=True)
    return runs, np.concatenate(plain)


@dataclasses.dataclass
class Turns:
    """One kind of realtime demo over the turns, and cyclictest's runs beside it."""

    reports: list = dataclasses.field(default_factory=list)
    logged: list = dataclasses.field(default_factory=list)
    waits: list = dataclasses.field(default_factory=list)
    ct_runs: list = dataclasses.field(default_factory=list)

    def joined(self) -> dict[str, np.ndarray]:
        """The logged lateness, lateness before skips and execution times (µs)."""
        return {
            k: np.concatenate([g[k] for g in self.logged if g])
            if any(self.logged)
            else np.zeros(0)
            for k in ("late", "unskipped", "exec")
        }

    def cyclictest(self, period_us: int) -> dict | None:
        return _cyclictest_figures(self.ct_runs, period_us) if self.ct_runs else None


def bench_realtime_jitter(seconds: float = 60.0) -> Section:
    s = Section("5", "Realtime jitter at 1 kHz (demo, virtual bus) vs cyclictest")
    scenario, _ = demo_scenario(None)
    period_us = round(scenario.period_s * 1e6)
    runs, plain_us = _measured_in_turns(seconds, period_us)
    default = runs[""]
    reports, logged, waits = default.reports, default.joined(), default.waits
    ct = default.cyclictest(period_us)
    late = _lateness_figures(logged["late"], period_us)
    unskipped = _lateness_figures(logged["unskipped"], period_us)
    ex = _lateness_figures(logged["exec"], period_us)
    plain = _lateness_figures(plain_us, period_us)
    overruns = sum(r.overruns for r in reports)
    overrun_events = sum(r.overrun_events for r in reports)
    cycles = sum(r.cycles for r in reports)
    missed_tpdo = sum(r.missed_tpdo for r in reports)
    high_water = max(r.recorder_high_water for r in reports)
    ours = (
        f"p50 {late.get('p50', 0):.0f} / p99 {late.get('p99', 0):.0f} / "
        f"max {late.get('max', 0):.0f} µs; overruns {overruns} cycles in "
        f"{overrun_events} events"
    )
    if ct is None:
        s.add("SYNC lateness", ours, "cyclictest not installed", "", "", "")
        s.notes.append(
            "cyclictest missing: install rt-tests (Debian: apt-get update && apt-get install -y "
            "rt-tests) and rerun; the benchmark installs nothing itself."
        )
    else:
        s.add("SYNC lateness as the daemon reports it (after overrun skips)", ours)
        s.add(
            "SYNC lateness against the first missed deadline (as cyclictest counts)",
            *_against_cyclictest(unskipped or late, ct),
        )
        s.notes.append(f"cyclictest command: `{ct['command']}` ({ct['cycles']} wake-ups).")
    tuned_data = {}
    for key, label in (
        ("fifo", f"realtime.priority {RT_PRIORITY} (SCHED_FIFO), cyclictest -p{RT_PRIORITY}"),
        (
            "fifo_idle_poll",
            f"realtime.priority {RT_PRIORITY} and realtime.idle_poll (a SCHED_IDLE poller on "
            f"each CPU), cyclictest -p{RT_PRIORITY} beside the same pollers",
        ),
    ):
        tuned_late = _lateness_figures(runs[key].joined()["unskipped"], period_us)
        tuned_ct = runs[key].cyclictest(period_us)
        tuned_data[key] = {
            "late_before_skips_us": tuned_late,
            "exec_us": _lateness_figures(runs[key].joined()["exec"], period_us),
            "cyclictest": tuned_ct,
            "exits": sorted({int(r.exit_code) for r in runs[key].reports}),
        }
        if tuned_ct is not None:
            s.add(f"the same with {label}", *_against_cyclictest(tuned_late, tuned_ct))
    s.add(
        "reference: a plain Python loop, nothing else (rt.CycleClock in one thread, no work)",
        f"p50 {plain['p50']:.0f} / p99 {plain['p99']:.0f} / max {plain['max']:.0f} µs; "
        f"{plain['over_period']} deadlines passed late",
        "" if ct is None else f"cyclictest: p99 {ct['p99']:.0f} µs, {ct['over_period']} late",
        ""
        if ct is None
        else f"p99 {ratio_text(plain['p99'], ct['p99'])}, late wake-ups "
        f"{ratio_text(plain['over_period'], max(ct['over_period'], 1))}",
        "",
        "",
    )
    s.add(
        "cycle execution (wake-up to record queued)",
        f"p50 {ex.get('p50', 0):.0f} / p99 {ex.get('p99', 0):.0f} / max {ex.get('max', 0):.0f} µs",
        "",
        "",
        "",
        "",
    )
    gil = _gil_wait_us(waits)
    s.add(
        "control thread's GIL wait after its timer woke it",
        "no C compiler: not measured"
        if not gil
        else f"p50 {gil['p50']:.1f} / p99 {gil['p99']:.0f} / max {gil['max']:.0f} µs; "
        f"{gil['over_100']} of {gil['n']} wake-ups waited more than 100 µs",
        "",
        "",
        "",
        "",
    )
    s.add(
        "cycles run / TPDOs held / recorder",
        f"{cycles} cycles, {missed_tpdo} TPDOs held, recorder high water {high_water}, "
        f"dropped {sum(r.recorder_dropped for r in reports)}",
        "",
        "",
        "",
        "",
    )
    exits = sorted({int(r.exit_code) for r in reports})
    faults = "; ".join(sorted({r.fault for r in reports if r.fault}))
    s.notes.append(
        f"{seconds:g} s of `dedc-hil demo --mode realtime` in {len(reports)} runs of "
        f"{seconds / len(reports):g} s (daemon defaults: SCHED_OTHER, no "
        "mlockall; the emulator is in the same process: its drives answer each frame in the "
        "sending thread (fieldbus.virtual.InlineVirtualBus), so its work is in the cycle's "
        "execution time, and its own thread only keeps time (heartbeats, requests) every 10 ms; "
        "the loop runs with rt.interpreter_for_cycling: the start-up heap frozen, the recorder's "
        "writer yields to the loop's deadline), each followed by cyclictest for as many "
        "wake-ups, then a plain Python loop on rt.CycleClock for as many: the three take "
        "turns, never run together, so each sees the same mix of the machine's minutes. "
        f"Each turn also runs the demo with realtime.priority {RT_PRIORITY}, then cyclictest "
        f"-p{RT_PRIORITY}, and the demo with the priority and realtime.idle_poll, then "
        f"cyclictest -p{RT_PRIORITY} with a SCHED_IDLE poller on each CPU "
        "(tools/bench/idlepoll.py). "
        "A wake-up later than a period counts every deadline it passed (cyclictest's timer "
        "fires once for each after a stall; the daemon skips them and counts them as "
        f"overruns). Exit {', '.join(map(str, exits))}"
        + (f", fault: {faults}" if faults else "")
        + "."
    )
    s.data = {
        "late_us": late,
        "late_before_skips_us": unskipped,
        "exec_us": ex,
        "overruns": overruns,
        "overrun_events": overrun_events,
        "cycles": cycles,
        "missed_tpdo": missed_tpdo,
        "recorder_high_water": high_water,
        "turns": len(reports),
        "cyclictest": ct,
        "plain_python_loop": plain,
        "gil_wait_us": gil,
        **tuned_data,
    }
    return s


def _against_cyclictest(cmp: dict, ct: dict) -> tuple[str, str, str, str, str]:
    """A row's cells from the daemon's lateness (as cyclictest counts) and cyclictest's."""
    ok = cmp.get("p99", 0) <= P99_TARGET_FACTOR * max(ct["p99"], 1.0)
    late_ok = cmp.get("over_period", 0) <= LATE_COUNT_TARGET_FACTOR * max(ct["over_period"], 1)
    return (
        f"p50 {cmp.get('p50', 0):.0f} / p99 {cmp.get('p99', 0):.0f} / "
        f"max {cmp.get('max', 0):.0f} µs; {cmp.get('over_period', 0)} deadlines passed "
        "late (a stall's every period)",
        f"cyclictest: p50 {ct['p50']:.0f} / p99 {ct['p99']:.0f} / max {ct['max']:.0f} µs; "
        f"{ct['over_period']} wake-ups later than a period",
        f"p50 {ratio_text(cmp.get('p50', 0), ct['p50'])}, "
        f"p99 {ratio_text(cmp.get('p99', 0), ct['p99'])}, late wake-ups "
        f"{ratio_text(cmp.get('over_period', 0), max(ct['over_period'], 1))}",
        f"p99 ≤ {P99_TARGET_FACTOR:g}x cyclictest's, wake-ups later than a period "
        f"≤ {LATE_COUNT_TARGET_FACTOR:g}x its count (quiet machine)",
        verdict(ok and late_ok),
    )


def _gil_wait_us(waits_ns: list[int] | None) -> dict[str, float]:
    if not waits_ns:
        return {}
    w = np.asarray(waits_ns, dtype=np.float64) / 1e3
    return {
        "p50": float(np.percentile(w, 50)),
        "p99": float(np.percentile(w, 99)),
        "max": float(w.max()),
        "over_100": int((w > 100).sum()),
        "n": int(w.size),
    }


def main(argv=None) -> int:
    from stats import markdown

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jitter-seconds", type=float, default=60.0)
    parser.add_argument("--lockstep-seconds", type=float, default=None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    sections = [
        bench_lockstep_demo(args.lockstep_seconds),
        bench_realtime_jitter(args.jitter_seconds),
    ]
    print(markdown(sections))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
