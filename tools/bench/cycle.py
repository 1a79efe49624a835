#!/usr/bin/env python3
"""Benchmarks 1 and 7: the daemon's cycle on the host without the bus wait, stage by stage,
and how its cost grows with the number of links.

`Daemon._loop` is not factored into stage functions, so this times, one after the other, the
same calls it makes in the same order, on a real `Daemon` (real `FieldBus`, `CyclicIO`,
`ThreadedRecorder` writing an MCAP file in /tmp):

    read     io.drain(); io.sync(); io.collect()   (SYNC out, 3 TPDO1 in and decoded)
    checks   daemon.watch.check(); petter.cycle_ok(); petter.poll()
    update   stepper.step_counts(); supervision.check_control()
                                             (counts -> rad, the core's step, the control checks)
    write    io.command()                            (3 RPDO1 encoded and sent)
    record   daemon._record()   (the numbers handed to the recorder's thread: one deque append)

The python-can bus under FieldBus is a stub whose "drives" answer a SYNC at once with TPDO1s
(prebuilt frames; positions of a `simulate` run of the same scenario, so the controller sees a
real trajectory) and a heartbeat every 100 ms: what is timed is our code, not a socket.
Cycles are paced at the scenario's period by `rt.CycleClock` (the daemon's realtime clock), so
the recorder's writer thread runs between cycles as it does in the daemon; the time asleep is
not counted.

Reference, in the same run: the same work written as a hand-written loop (`_bare_cycles`:
the same stub bus and calls, codecs, `stepper.step_counts`, checks in their plainest form and
`write_cycle_of`) without the daemon's shell (FieldBus, CyclicIO, drive tracking, watch,
supervision) - the floor a hand-written loop in Python would reach. And the core's step
alone (`_step_cycles`: no bus, no recorder, one thread), for what a sleep costs the cycle
after it on this machine. Each runs paced and back to back, and the step alone once more
paced by a busy wait (no sleep), and the daemon's paced once more with
`realtime.idle_poll` (`idlepoll.py`): all eight in alternating blocks of
500 cycles (`time_alternating`), so a drift of the machine's speed falls on all of them; a
back-to-back block first runs 1000 cycles it does not count (`_Pacing`: after the paced
blocks' sleeps this machine is slower for 20-30 ms). The hand-written loop's stages are timed
as the daemon's, with the same clock reads.

    .venv/bin/python tools/bench/cycle.py [--cycles N] [--links 1,3,8,32]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from collections import deque
from collections.abc import Generator
from pathlib import Path
from typing import Any

import can
import idlepoll
import numpy as np
import yaml
from stats import Section, Spread, ratio_text, verdict

from dedc_hil import simulate
from dedc_hil.compose import control_limits, controller_params
from dedc_hil.config import Scenario, from_mapping
from dedc_hil.control import stepper, supervision, units
from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.cia402 import Controlword
from dedc_hil.recorder.writer import McapLog, ThreadedRecorder
from dedc_hil.runtime import rt
from dedc_hil.runtime.daemon import Daemon
from dedc_hil.runtime.demo import demo_config
from dedc_hil.runtime.runplan import prepare
from dedc_hil.runtime.sdnotify import Notifier
from dedc_hil.runtime.watch import Fault

ROOT = Path(__file__).resolve().parents[2]
HIL_FIG9C = ROOT / "config" / "scenarios" / "hil_fig9c.yaml"
STAGES = ("read", "checks", "update", "write", "record")
WARMUP_CYCLES = 100  # first calls fill caches and numpy's dispatch tables: not steady state
BLOCK_CYCLES = 500  # the daemon's and the bare loop's cycles alternate in blocks of this many
LEAD_IN_CYCLES = 1000  # back to back, run before each block and not counted (_Pacing)
STATUSWORD_ENABLED = 0x0237  # operation enabled, voltage enabled, remote
HEARTBEAT_EVERY_CYCLES = 100  # 100 ms at 1 kHz, as config/dedc-hil.yaml sets 0x1017
# Issue 14 goal 2: back to back under 45 µs median and at most 1.3x the straight-line loop;
# paced at 1 kHz at most 1.5x back to back.
TARGET_MEDIAN_US = 45.0
TARGET_BARE_RATIO = 1.3
TARGET_PACED_RATIO = 1.5


def scenario_with_links(n_links: int, duration_s: float, base: Path = HIL_FIG9C) -> Scenario:
    """The HIL fig9c experiment with n links (Table II links and loads repeated in turn)."""
    data = yaml.safe_load(base.read_text())
    links = data["plant"]["links"]
    data["plant"]["links"] = [links[j % len(links)] for j in range(n_links)]
    for d in data.get("disturbances") or []:
        if isinstance(d.get("value"), list):
            d["value"] = [d["value"][j % len(d["value"])] for j in range(n_links)]
    data["duration_s"] = duration_s
    data["name"] = f"{data['name']}_{n_links}links"
    return from_mapping(Scenario, data)


class InstantDrives:
    """python-can bus stand-in: every SYNC is answered at once with the next cycle's TPDO1s."""

    def __init__(self, node_ids: tuple[int, ...], counts: np.ndarray):
        self._rx: deque[can.Message] = deque()
        self._tpdos = [
            [
                can.Message(
                    arbitration_id=cia402.tpdo1_id(n),
                    data=cia402.encode_tpdo1(STATUSWORD_ENABLED, int(c), 0),
                    is_extended_id=False,
                )
                for n, c in zip(node_ids, row, strict=True)
            ]
            for row in counts
        ]
        self._heartbeats = [
            can.Message(
                arbitration_id=cia402.heartbeat_id(n),
                data=cia402.encode_heartbeat(cia402.NmtState.OPERATIONAL),
                is_extended_id=False,
            )
            for n in node_ids
        ]
        self.syncs = 0
        self.sent = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent += 1
        if msg.arbitration_id == cia402.SYNC_ID:
            k = self.syncs % len(self._tpdos)
            self.syncs += 1
            if k % HEARTBEAT_EVERY_CYCLES == 0:
                self._rx.extend(self._heartbeats)
            self._rx.extend(self._tpdos[k])

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self._rx.popleft() if self._rx else None

    def shutdown(self) -> None:
        pass


_COUNTS_OF: dict[int, tuple[Scenario, np.ndarray]] = {}


def _measured_counts(scenario: Scenario) -> np.ndarray:
    """Encoder counts per cycle of an offline run: what the drives would report (one run per
    scenario: the loops of benchmark 1 share it)."""
    kept = _COUNTS_OF.get(id(scenario))
    if kept is None or kept[0] is not scenario:
        trace = simulate.run(scenario, keep_trace=True)
        cpr = scenario.drive.encoder_counts_per_rev
        kept = _COUNTS_OF[id(scenario)] = (scenario, units.rad_to_counts(trace.cycle["q"], cpr))
    return kept[1]


def _counts_per_rev(scenario: Scenario) -> tuple[float, ...]:
    """Per link, as Daemon._loop holds them."""
    return tuple(float(d.counts_per_link_rev) for d in scenario.drive_units())


@dataclasses.dataclass
class CycleTimes:
    stages_us: dict[str, np.ndarray]
    total_us: np.ndarray
    recorder_high_water: int
    recorder_dropped: int
    daemon_faulted: str = ""


def time_daemon_cycles(scenario: Scenario, n_cycles: int, paced: bool = True) -> CycleTimes:
    """The daemon's lockstep cycle body, each stage timed (see the module docstring)."""
    return _alternate([_daemon_cycles(scenario, n_cycles, paced)])[0]


def time_alternating(
    scenario: Scenario, n_cycles: int, block: int = BLOCK_CYCLES
) -> dict[tuple[str, bool], Any]:
    """The daemon's cycles, the hand-written loop's and the core's step alone, each paced and
    back to back, in alternating blocks of ``block`` cycles: this machine's speed drifts by
    half within a minute (2026-12-23: the bare loop's median 72 to 123 µs in consecutive
    runs), and runs one after the other would put that drift into every ratio, the paced
    against back to back one too. Keys: ("daemon" | "bare" | "step", paced), and
    ("step spun", True): the step alone paced by a busy wait instead of a sleep, and
    ("daemon polled", True): the daemon's paced with a SCHED_IDLE poller on each CPU."""
    makers = {"daemon": _daemon_cycles, "bare": _bare_cycles, "step": _step_cycles}
    keys = [(who, paced) for paced in (True, False) for who in makers]
    runs = [makers[who](scenario, n_cycles, paced, block) for who, paced in keys]
    # the step alone paced by a busy wait: the same period with no sleep and no syscall
    keys.append(("step spun", True))
    runs.append(_step_cycles(scenario, n_cycles, True, block, wait_until=_spin_until_ns))
    # the daemon's cycle paced with realtime.idle_poll: its CPUs never halt while it sleeps
    with idlepoll.stopped_pollers() as pollers:
        keys.append(("daemon polled", True))
        runs.append(idlepoll.polled(_daemon_cycles(scenario, n_cycles, True, block), pollers))
        return dict(zip(keys, _alternate(runs), strict=True))


def _alternate(runs: list[Generator[None, None, Any]]) -> list[Any]:
    """Each run's result, the runs advanced a block each in turn until all have ended."""
    results: list = [None] * len(runs)
    done = [False] * len(runs)
    while not all(done):
        for i, run in enumerate(runs):
            if not done[i]:
                try:
                    next(run)
                except StopIteration as end:
                    results[i], done[i] = end.value, True
    return results


def _cycles_to_run(n_counted: int, block: int, lead_in: int) -> int:
    """Cycles of ``n_counted`` counted in blocks, with ``lead_in`` more before each block."""
    return n_counted + (-(-n_counted // block) * lead_in if block else 0)


class _Pacing:
    """A timed loop's pacing: at 1 kHz on `rt.CycleClock` or back to back, and every ``block``
    counted cycles (0: never) a pause for the loops it alternates with, after which a new
    phase. Back to back, each block after a pause first runs LEAD_IN_CYCLES cycles that are
    not counted: after the paced loops' blocks this machine runs the same code up to 1.7x
    slower for the first 20-30 ms (BENCHMARKS.md, Round 8), and a back-to-back figure is the
    code's cost warm (the paced one has the wake-up's price)."""

    def __init__(
        self, period_ns: int, paced: bool, block: int, wait_until=rt.sleep_until_ns
    ) -> None:
        self._period_ns, self._paced, self._block = period_ns, paced, block
        self._wait_until = wait_until
        self._lead_in = LEAD_IN_CYCLES if block and not paced else 0
        self._clock = self._new_clock()

    def _new_clock(self) -> rt.CycleClock | None:
        if not self._paced:
            return None
        return rt.CycleClock(self._period_ns, sleep_until=self._wait_until)

    def cycles(self, n_counted: int) -> int:
        """How many cycles to run for ``n_counted`` counted ones."""
        return _cycles_to_run(n_counted, self._block, self._lead_in)

    def counted(self, n_run: int) -> np.ndarray:
        """Which of the first ``n_run`` cycles count (a mask)."""
        if not self._block:
            return np.ones(n_run, dtype=bool)
        return np.arange(n_run) % (self._block + self._lead_in) >= self._lead_in

    def before(self, k: int) -> Generator[None, None, None]:
        """``yield from`` it before cycle ``k``: the pause when due, then the wait."""
        if self._block and k and k % (self._block + self._lead_in) == 0:
            yield
            self._clock = self._new_clock()
        if self._clock is not None:
            self._clock.wait_next()


def _daemon_cycles(
    scenario: Scenario, n_cycles: int, paced: bool, block: int = 0
) -> Generator[None, None, CycleTimes]:
    """`time_daemon_cycles`, pausing (a yield) every ``block`` cycles (0: never)."""
    n = scenario.n_links
    counts = _measured_counts(scenario)
    node_ids = tuple(range(1, n + 1))
    drives = InstantDrives(node_ids, counts)
    cfg = demo_config("lockstep", "virtual", "bench")
    cfg = dataclasses.replace(cfg, drives=dataclasses.replace(cfg.drives, node_ids=node_ids))
    with tempfile.TemporaryDirectory(prefix="dedc-bench-") as tmp:
        plan = prepare(cfg, scenario=scenario, out=Path(tmp) / "cycle.mcap")
        daemon = Daemon(
            plan, notifier=Notifier(None), bus_opener=lambda **_: drives, install_signals=False
        )
        daemon.bus.open()
        daemon.scenario = scenario
        daemon.params = p = controller_params(scenario)
        daemon._start_recorder()
        io, recorder, petter = daemon.io, daemon.recorder, daemon.petter
        # as Daemon._loop has them
        cpr = _counts_per_rev(scenario)
        f = cfg.faults
        limits = control_limits(
            scenario,
            io.names,
            f.on_control_fault,
            f.max_following_error_rad,
            f.max_saturated_s,
        )
        sat_run = supervision.no_saturation(n)
        along = stepper.Along()
        enable_words = [int(Controlword.ENABLE_OPERATION)] * n
        period_ns = round(scenario.period_s * 1e9)
        pacing = _Pacing(period_ns, paced, block)
        n_run = pacing.cycles(n_cycles)
        now = time.perf_counter_ns
        marks = np.zeros((n_run, len(STAGES) + 1), dtype=np.int64)
        faulted = ""
        try:
            for seq in range(n_run):
                yield from pacing.before(seq)
                t0 = now()
                io.drain()
                io.sync()
                sample = io.collect(time.monotonic() + cfg.cycle.lockstep_timeout_s)
                t1 = now()
                now_s = time.monotonic()
                daemon.watch.check(seq, now_s)
                petter.cycle_ok(now_s)
                petter.poll(now_s)
                t2 = now()
                along, out = stepper.step_counts(p, along, seq, sample.counts, cpr, sample.velocity)
                sat_run, trip = supervision.check_control(limits, sat_run, seq, out)
                if trip is not None:
                    raise Fault.of(trip)
                t3 = now()
                io.command(enable_words, out.values("target_torque"))
                t4 = now()
                daemon.recording.log_time_ns = seq * period_ns
                daemon._record(seq, sample, out, None)
                t5 = now()
                marks[seq] = (t0, t1, t2, t3, t4, t5)
        except Fault as exc:  # a broken stub would fault the drives: say so, keep figures
            faulted = exc.reason
            marks = marks[: max(1, seq)]
        finally:
            recorder.finish(timeout_s=30.0)
            daemon.bus.close()
    return _cycle_times(marks[pacing.counted(len(marks))], recorder, faulted)


def _cycle_times(marks: np.ndarray, recorder: ThreadedRecorder, faulted: str = "") -> CycleTimes:
    """From the clock read before each stage and after the last, cycle by cycle (the first
    WARMUP_CYCLES not counted)."""
    steady = marks[min(WARMUP_CYCLES, len(marks) // 2) :]
    d_us = np.diff(steady, axis=1) / 1000.0
    return CycleTimes(
        stages_us={s: d_us[:, j] for j, s in enumerate(STAGES)},
        total_us=(steady[:, -1] - steady[:, 0]) / 1000.0,
        recorder_high_water=recorder.high_water,
        recorder_dropped=recorder.dropped,
        daemon_faulted=faulted,
    )


def _bare_cycles(
    scenario: Scenario, n_cycles: int, paced: bool, block: int = 0
) -> Generator[None, None, CycleTimes]:
    """Reference: the daemon's work per cycle as a hand-written loop, without its shell,
    pausing every ``block`` cycles (0: never).

    The same stub bus and its calls (SYNC out, frames in until every drive's TPDO1 is there,
    a heartbeat's time kept, three RPDO1s out as can.Messages), the same codecs, the same
    checks in their plainest form (every statusword OPERATION ENABLED, heartbeat ages, the
    following error, the saturation run), the same unwrap and conversion to radians, the same
    core step, and the same recorder call; no FieldBus, CyclicIO, DriveTrack, Sample, watch or
    supervision objects. Its stages are timed as the daemon's (the same clock reads)."""
    n = scenario.n_links
    counts = _measured_counts(scenario)
    node_ids = tuple(range(1, n + 1))
    drives = InstantDrives(node_ids, counts)
    tpdo_column = {cia402.tpdo1_id(nid): j for j, nid in enumerate(node_ids)}
    heartbeat_column = {cia402.heartbeat_id(nid): j for j, nid in enumerate(node_ids)}
    rpdo_ids = [cia402.rpdo1_id(nid) for nid in node_ids]
    p = controller_params(scenario)
    cpr = _counts_per_rev(scenario)
    unpack, pack = cia402.TPDO1_STRUCT.unpack, cia402.RPDO1_STRUCT.pack
    enable = int(Controlword.ENABLE_OPERATION)
    sync = can.Message(arbitration_id=cia402.SYNC_ID, data=b"", is_extended_id=False)
    cfg = demo_config("lockstep", "virtual", "bench")
    limits = control_limits(
        scenario,
        node_ids,
        cfg.faults.on_control_fault,
        cfg.faults.max_following_error_rad,
        cfg.faults.max_saturated_s,
    )
    e_max = limits.max_following_error_rad
    if e_max is None:
        e_max = limits.window_rad if limits.window_rad is not None else float("inf")
    sat_max = limits.max_saturated_cycles
    heartbeat_timeout_s = 2.0  # a plain loop's own constant: its value does not change the cost
    period_ns = round(scenario.period_s * 1e9)
    pacing = _Pacing(period_ns, paced, block)
    n_run = pacing.cycles(n_cycles)
    now = time.perf_counter_ns
    monotonic = time.monotonic
    marks = np.zeros((n_run, len(STAGES) + 1), dtype=np.int64)
    with tempfile.TemporaryDirectory(prefix="dedc-bench-") as tmp:
        meta = {"version": "bench", "config": "", "scenario": scenario.name, "mode": "bench"}
        recorder = ThreadedRecorder(McapLog(Path(tmp) / "bare.mcap", meta))
        recorder.start()
        along = stepper.Along()
        last_heartbeat_s = [monotonic()] * n
        sat_run = [0] * n
        status = [0] * n
        raw = [0] * n
        for k in range(n_run):
            yield from pacing.before(k)
            t0 = now()
            # read
            drives.send(sync)
            got = 0
            while got < n:
                msg = drives.recv(0.0)
                if msg is None:
                    raise RuntimeError("stub: a TPDO1 missing")
                j = tpdo_column.get(msg.arbitration_id)
                if j is None:
                    h = heartbeat_column.get(msg.arbitration_id)
                    if h is not None:
                        last_heartbeat_s[h] = monotonic()
                    continue
                status[j], raw[j], _ = unpack(msg.data)
                got += 1
            t1 = now()
            # checks
            if any(sw & 0x6F != 0x27 for sw in status):
                raise RuntimeError("a drive left OPERATION ENABLED")
            t_s = monotonic()
            if any(t_s - t > heartbeat_timeout_s for t in last_heartbeat_s):
                raise RuntimeError("a heartbeat is missing")
            t2 = now()
            # update
            along, out = stepper.step_counts(p, along, k, tuple(raw), cpr)
            q, q_ref = out.values("q"), out.values("q_ref")
            if max(abs(a - b) for a, b in zip(q, q_ref, strict=True)) > e_max:
                raise RuntimeError("following error")
            if sat_max is not None:
                at_limit = out.values("saturated")
                sat_run = [r + 1 if s else 0 for r, s in zip(sat_run, at_limit, strict=True)]
                if max(sat_run) > sat_max:
                    raise RuntimeError("saturated")
            t3 = now()
            # write
            for cob, t in zip(rpdo_ids, out.values("target_torque"), strict=True):
                drives.send(
                    can.Message(arbitration_id=cob, data=pack(enable, t), is_extended_id=False)
                )
            t4 = now()
            # record
            recorder.write_cycle_of(k, k * scenario.period_s, out, k * period_ns)
            marks[k] = (t0, t1, t2, t3, t4, now())
        recorder.finish(timeout_s=30.0)
    return _cycle_times(marks[pacing.counted(n_run)], recorder)


def _spin_until_ns(deadline_ns: int) -> None:
    """Wait for a deadline on CPU: no sleep, no syscall (the clock read is the vDSO's), on the
    clock the deadlines are on."""
    now = rt.monotonic_ns
    while now() < deadline_ns:
        pass


def _step_cycles(
    scenario: Scenario,
    n_cycles: int,
    paced: bool,
    block: int = 0,
    wait_until=rt.sleep_until_ns,
) -> Generator[None, None, np.ndarray]:
    """Reference for what a sleep costs the next cycle on this machine: the core's step
    alone (`stepper.step_counts` on the same counts), in one thread with no bus, no checks
    and no recorder. Paced against back to back it shows the wake-up's price for code that
    has none of the daemon's shell or threads; paced with ``wait_until=_spin_until_ns`` (the
    thread never leaves the CPU) it shows what is left of that price without a sleep."""
    counts = _measured_counts(scenario)
    p = controller_params(scenario)
    cpr = _counts_per_rev(scenario)
    period_ns = round(scenario.period_s * 1e9)
    pacing = _Pacing(period_ns, paced, block, wait_until)
    n_run = pacing.cycles(n_cycles)
    now = time.perf_counter_ns
    out_us = np.zeros(n_run)
    along = stepper.Along()
    rows = [tuple(row) for row in counts.tolist()]  # as a Sample has them
    for k in range(n_run):
        yield from pacing.before(k)
        t0 = now()
        along, _ = stepper.step_counts(p, along, k, rows[k % len(rows)], cpr)
        out_us[k] = (now() - t0) / 1000.0
    return out_us[pacing.counted(n_run)][min(WARMUP_CYCLES, n_cycles // 2) :]


# -- the two benchmarks -------------------------------------------------------------------------


def bench_cycle_cost(n_cycles: int = 10_000) -> Section:
    """Benchmark 1: host cost of one cycle of 3 links, by stage, against the bare floor.

    Twice: paced at 1 kHz (as the daemon runs: every cycle starts after ~0.8 ms asleep) and
    back to back (warm caches, the best this code does on this machine)."""
    s = Section("1", "Cycle cost on the host, no bus wait (3 links, µs)")
    # as long as the back-to-back loops run with their lead-ins: the drives' counts do not
    # jump back to the start (the control checks would trip)
    run = _cycles_to_run(n_cycles, BLOCK_CYCLES, LEAD_IN_CYCLES)
    scenario = scenario_with_links(3, duration_s=run * 0.001)
    timed = time_alternating(scenario, n_cycles)
    labels = (("paced at 1 kHz", True), ("back to back", False))
    bare_times = {label: timed["bare", paced] for label, paced in labels}
    runs = {
        label: (timed["daemon", paced], Spread.of(bare_times[label].total_us))
        for label, paced in labels
    }
    b2b = Spread.of(runs["back to back"][0].total_us)
    for label, (t, bare) in runs.items():
        total = Spread.of(t.total_us)
        if label == "back to back":
            target = f"median < {TARGET_MEDIAN_US:g} µs and <= {TARGET_BARE_RATIO:g}x the bare loop"
            ok = total.median < TARGET_MEDIAN_US and total.median <= TARGET_BARE_RATIO * bare.median
        else:
            target = f"median <= {TARGET_PACED_RATIO:g}x back to back ({b2b.median:.1f} µs)"
            ok = total.median <= TARGET_PACED_RATIO * b2b.median
        s.add(
            f"whole cycle, {label}",
            total.text("µs"),
            "bare loop: " + bare.text("µs"),
            f"median {ratio_text(total.median, bare.median)}, "
            f"p99 {ratio_text(total.p99, bare.p99)}",
            target,
            verdict(ok),
        )
    polled = Spread.of(timed["daemon polled", True].total_us)
    s.add(
        "whole cycle, paced at 1 kHz, realtime.idle_poll (a SCHED_IDLE poller on each CPU)",
        polled.text("µs"),
        f"without: median {Spread.of(runs['paced at 1 kHz'][0].total_us).median:.1f} µs",
        f"median {ratio_text(polled.median, b2b.median)} back to back",
        f"median <= {TARGET_PACED_RATIO:g}x back to back ({b2b.median:.1f} µs)",
        verdict(polled.median <= TARGET_PACED_RATIO * b2b.median),
    )
    for stage in STAGES:
        parts, bare_parts = [], []
        for label, (t, _) in runs.items():
            sp = Spread.of(t.stages_us[stage])
            share = sp.median / np.median(t.total_us)
            parts.append(f"{label}: {sp.median:.1f} / p99 {sp.p99:.1f} ({share:.0%})")
            bare_parts.append(f"{label}: {np.median(bare_times[label].stages_us[stage]):.1f}")
        s.add(
            f"stage {stage} (median / p99 µs, share)",
            "; ".join(parts),
            "bare loop: " + "; ".join(bare_parts),
            "",
            "",
            "",
        )
    paced_total = Spread.of(runs["paced at 1 kHz"][0].total_us)
    step_paced, step_b2b = Spread.of(timed["step", True]), Spread.of(timed["step", False])
    step_spun = Spread.of(timed["step spun", True])
    s.add(
        "what a sleep costs the cycle after it (paced against back to back)",
        f"the daemon's cycle: {ratio_text(paced_total.median, b2b.median)}",
        "the core's step alone (one thread, no bus, no recorder): median "
        f"{step_paced.median:.1f} | {step_b2b.median:.1f} µs, "
        f"{ratio_text(step_paced.median, step_b2b.median)}; the bare loop: "
        f"{ratio_text(runs['paced at 1 kHz'][1].median, runs['back to back'][1].median)}",
        "",
        "",
        "",
    )
    s.add(
        "what 1 ms costs without a sleep (the step alone paced by a busy wait, against back "
        "to back)",
        f"median {step_spun.median:.1f} µs, {ratio_text(step_spun.median, step_b2b.median)}",
        "",
        "",
        "",
        "",
    )
    s.add(
        "share of one core at 1 kHz (paced median cycle / 1 ms)",
        f"{paced_total.median / 1000.0:.1%}",
        f"bare loop {runs['paced at 1 kHz'][1].median / 1000.0:.1%}",
        "",
        "most of a core to spare",
        verdict(paced_total.median < 500.0),
    )
    s.notes.append(
        f"{n_cycles - WARMUP_CYCLES} cycles per mode after {WARMUP_CYCLES} warm-up cycles; "
        "paced = rt.CycleClock at 1 kHz (time asleep not counted). Stages are the daemon's own "
        "calls in Daemon._loop order, timed one after the other (the loop is not factored into "
        "stage functions); bus = an in-memory stub answering SYNC at once; the recorder is the "
        "real ThreadedRecorder writing MCAP to /tmp."
    )
    s.notes.append(
        "Reference = the daemon's work as a hand-written loop: the same stub bus and its calls "
        "(SYNC, TPDO1s until all are in, heartbeat times, RPDO1s as can.Messages), the same "
        "codecs, stepper.step_counts and recorder call, the checks in their plainest form "
        "(statuswords, heartbeat ages, following error, saturation run); no FieldBus, "
        "CyclicIO, tracks, Sample, watch or supervision objects. The two loops alternate in "
        f"blocks of {BLOCK_CYCLES} cycles (paced: each block starts a new 1 kHz phase; back "
        f"to back: each block first runs {LEAD_IN_CYCLES} cycles not counted, the time this "
        "machine takes to run at its speed again after the paced blocks' sleeps). The bare "
        "loop's stages are timed as the daemon's, with the same clock reads."
    )
    s.notes.append(
        "The six loops (the daemon's, the hand-written one and the core's step alone, each "
        "paced and back to back) run in one process in turn, a block each, so the paced "
        "against back to back ratio is not a drift of the machine between two runs. The "
        "step alone (stepper.step_counts, no bus, no recorder, no other thread) is paced "
        "and back to back to show what the ~1 ms asleep costs the cycle after it here. A "
        "seventh loop paces the step alone by a busy wait in its own thread (clock reads in "
        "a loop until the deadline: no sleep and no syscall): what is left of that price "
        "when the thread never leaves the CPU. An eighth runs the daemon's loop paced with "
        "realtime.idle_poll: a SCHED_IDLE poller on each CPU (dedc_hil.runtime.idle_poll), "
        "running during that loop's blocks only (SIGSTOP / SIGCONT around them)."
    )
    for t, _ in runs.values():
        if t.daemon_faulted:
            s.notes.append(f"the daemon faulted during the run: {t.daemon_faulted}")
    s.data = {
        label: {
            "total_us": Spread.of(t.total_us).as_dict(),
            "bare_us": bare.as_dict(),
            "stages_us": {k: Spread.of(v).as_dict() for k, v in t.stages_us.items()},
            "bare_stages_us": {
                k: Spread.of(v).as_dict() for k, v in bare_times[label].stages_us.items()
            },
            "recorder_high_water": t.recorder_high_water,
            "recorder_dropped": t.recorder_dropped,
        }
        for label, (t, bare) in runs.items()
    }
    s.data["step_alone_us"] = {
        "paced": step_paced.as_dict(),
        "back_to_back": step_b2b.as_dict(),
        "paced_by_busy_wait": step_spun.as_dict(),
    }
    s.data["paced at 1 kHz, idle_poll"] = {"total_us": polled.as_dict()}
    return s


def bench_scaling(links=(1, 3, 8, 32), n_cycles: int = 5000, paced: bool = False) -> Section:
    """Benchmark 7: cost per cycle for N links, whole cycle and update (core step)."""
    s = Section("7", "Scaling with the number of links (µs per cycle)")
    results = {}
    for n in links:
        scenario = scenario_with_links(n, duration_s=n_cycles * 0.001)
        results[n] = time_daemon_cycles(scenario, n_cycles, paced)
    base_n = links[0]
    base_total = np.median(results[base_n].total_us)
    base_step = np.median(results[base_n].stages_us["update"])
    for n in links:
        t = results[n]
        total, step = Spread.of(t.total_us), Spread.of(t.stages_us["update"])
        io_us = sum(np.median(t.stages_us[k]) for k in ("read", "checks", "write"))
        grew = total.median / base_total
        s.add(
            f"N = {n} links",
            f"cycle median {total.median:.1f} / p99 {total.p99:.1f} µs; update median "
            f"{step.median:.1f} µs; bus I/O + checks {io_us:.1f} µs",
            f"N = {base_n}: cycle {base_total:.1f} µs, step {base_step:.1f} µs",
            f"cycle {grew:.2f}x, step {step.median / base_step:.2f}x for {n / base_n:g}x links",
            "grows far slower than N (here: < sqrt(N) x)",
            verdict(grew < np.sqrt(n / base_n)) if n != base_n else "",
        )
    s.notes.append(
        f"{n_cycles} cycles per N, {'paced at 1 kHz' if paced else 'back to back'}, same "
        "method as benchmark 1; N-link scenarios repeat "
        "the three Table II links and their loads; node ids 1..N."
    )
    s.notes.append(
        "The core (controller.step) is vectorised over links; the bus side is per frame "
        "(one TPDO decode and one RPDO encode + send per drive, in Python), so that part grows "
        "linearly with N."
    )
    s.data = {
        str(n): {
            "total_us": Spread.of(r.total_us).as_dict(),
            "stages_us": {k: Spread.of(v).as_dict() for k, v in r.stages_us.items()},
        }
        for n, r in results.items()
    }
    return s


def main(argv=None) -> int:
    from stats import markdown

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=10_000)
    parser.add_argument("--links", default="1,3,8,32")
    parser.add_argument("--paced-scaling", action="store_true", help="scaling paced at 1 kHz")
    args = parser.parse_args(argv)
    links = tuple(int(x) for x in args.links.split(","))
    sections = [
        bench_cycle_cost(args.cycles),
        bench_scaling(links, max(500, args.cycles // 2), paced=args.paced_scaling),
    ]
    print(markdown(sections))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
