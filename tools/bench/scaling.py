#!/usr/bin/env python3
"""Benchmark 8: N = 3, 6, 12 links on 1, 2, 4 buses (issue 15): cycle cost, cycles/s, bus load.

The cycle of several buses in one thread, as issue 15 describes it: a SYNC on every bus (back
to back, in bus order), the TPDOs of every bus collected, ONE controller step over all N links
(consensus over the whole graph), the RPDOs of every bus sent, the cycle recorded. Each bus is
the daemon's own real `FieldBus` + `CyclicIO` (profile codecs, drive tracking, held TPDOs)
over the in-memory stub of tools/bench/cycle.py (`InstantDrives`: every SYNC answered at once
with TPDO1s from a `simulate` run of the same scenario), so what is timed is our code and not
a socket; the recorder is the real `ThreadedRecorder` writing MCAP to /tmp.

What it does not cover: the daemon's several-bus loop itself (issue 15's helper "multibus"
builds it; until that is merged this times the same per-bus calls without the daemon's shell:
DriveWatch, the watchdog petter and the realtime clock, which benchmark 1 prices at a few µs
per cycle for 3 links), and the kernel's socket cost per frame (benchmark 3, on vcan).

Goals (issue 15): the cycle cost grows at most linearly in the number of frames (B SYNCs +
2 N PDOs per cycle: the cost per frame stays flat), and the controller step far slower than N.
Per-bus load is `dedc_hil.fieldbus.busload` (classical CAN, 1 Mbit/s, worst-case stuffing).
Prints figures; asserts nothing.

    .venv/bin/python tools/bench/scaling.py [--cycles N] [--links 3,6,12] [--buses 1,2,4]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from cycle import WARMUP_CYCLES, InstantDrives, _measured_counts, scenario_with_links
from stats import Section, Spread, verdict

from dedc_hil.compose import controller_params
from dedc_hil.config import Scenario
from dedc_hil.control import controller as ctl
from dedc_hil.control import units
from dedc_hil.fieldbus import busload
from dedc_hil.fieldbus.bus import BusSettings, FieldBus
from dedc_hil.fieldbus.cia402 import Controlword
from dedc_hil.recorder.writer import McapLog, ThreadedRecorder
from dedc_hil.runtime.cycle import CyclicIO

STAGES = ("sync", "collect", "step", "command", "record")
LINKS = (3, 6, 12)
BUSES = (1, 2, 4)
COLLECT_TIMEOUT_S = 0.1  # the stub answers at once; a timeout here means a broken stub


def split_links(n_links: int, n_buses: int) -> list[range]:
    """The scenario's links in order onto the buses, as evenly as they go (links 1..k on bus 0)."""
    edges = np.linspace(0, n_links, n_buses + 1).round().astype(int)
    return [range(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


@dataclass
class BusRun:
    n_links: int
    n_buses: int
    stages_us: dict[str, np.ndarray]
    total_us: np.ndarray
    loads: list[float]  # worst-case load per bus
    incomplete: int  # cycles where some drive's TPDO was missing (a broken stub)

    @property
    def frames(self) -> int:
        return self.n_buses + 2 * self.n_links  # SYNC per bus, TPDO1 + RPDO1 per drive


def time_bus_cycles(scenario: Scenario, n_buses: int, n_cycles: int) -> BusRun:
    """Back-to-back cycles of `scenario`'s links on `n_buses` stub buses (module docstring)."""
    n = scenario.n_links
    counts = _measured_counts(scenario)
    groups = split_links(n, n_buses)
    ios = []
    for links in groups:
        node_ids = tuple(range(1, len(links) + 1))  # node ids repeat on different buses
        drives = InstantDrives(node_ids, counts[:, links.start : links.stop])
        bus = FieldBus(
            BusSettings(interface="virtual", channel=f"bench{len(ios)}", node_ids=node_ids),
            opener=lambda _d=drives, **_: _d,
        )
        bus.open()
        ios.append(CyclicIO(bus, node_ids))
    p = controller_params(scenario)
    cpr = scenario.drive.encoder_counts_per_rev
    unwrap = units.PositionUnwrapper(n)
    words = [int(Controlword.ENABLE_OPERATION)] * n
    period_ns = round(scenario.period_s * 1e9)
    now = time.perf_counter_ns
    marks = np.zeros((n_cycles, len(STAGES) + 1), dtype=np.int64)
    incomplete = 0
    with tempfile.TemporaryDirectory(prefix="dedc-bench-") as tmp:
        meta = {"version": "bench", "config": "", "scenario": scenario.name, "mode": "bench"}
        recorder = ThreadedRecorder(McapLog(Path(tmp) / "scaling.mcap", meta))
        recorder.start()
        state = None
        try:
            for seq in range(n_cycles):
                t0 = now()
                for io in ios:
                    io.drain()
                    io.sync()
                t1 = now()
                deadline = time.monotonic() + COLLECT_TIMEOUT_S
                samples = [io.collect(deadline) for io in ios]
                raw = np.concatenate([s.counts for s in samples])
                incomplete += not all(s.complete for s in samples)
                t2 = now()
                y = units.counts_to_rad(unwrap.update(raw), cpr)
                if state is None:
                    state = ctl.initial_state(p, y)
                state, out = ctl.step(p, state, y)
                t3 = now()
                torque = out.values("target_torque")
                for io, links in zip(ios, groups, strict=True):
                    io.command(words[links.start : links.stop], torque[links.start : links.stop])
                t4 = now()
                recorder.write_cycle(out.as_record(seq, scenario.period_s), seq * period_ns)
                t5 = now()
                marks[seq] = (t0, t1, t2, t3, t4, t5)
        finally:
            recorder.finish(timeout_s=30.0)
            for io in ios:
                io.bus.close()
    steady = marks[min(WARMUP_CYCLES, n_cycles // 2) :]
    d_us = np.diff(steady, axis=1) / 1000.0
    loads = [
        busload.load_fraction(
            busload.cycle_frame_dlcs(len(links)), scenario.period_s, busload.CLASSICAL_MAX_BITRATE
        )
        for links in groups
    ]
    return BusRun(
        n_links=n,
        n_buses=n_buses,
        stages_us={s: d_us[:, j] for j, s in enumerate(STAGES)},
        total_us=(steady[:, -1] - steady[:, 0]) / 1000.0,
        loads=loads,
        incomplete=incomplete,
    )


def bench_bus_scaling(
    n_cycles: int = 3000, links: tuple[int, ...] = LINKS, buses: tuple[int, ...] = BUSES
) -> Section:
    s = Section("8", "Scaling over links and buses: N links on B buses, one cycle (µs)")
    runs: dict[tuple[int, int], BusRun] = {}
    for n in links:
        scenario = scenario_with_links(n, duration_s=n_cycles * 0.001)
        for b in buses:
            if b <= n:  # every bus carries at least one drive
                runs[n, b] = time_bus_cycles(scenario, b, n_cycles)
    base = runs[min(runs)]
    base_total = float(np.median(base.total_us))
    base_step = float(np.median(base.stages_us["step"]))
    base_per_frame = base_total / base.frames
    for (n, b), r in runs.items():
        total, step = Spread.of(r.total_us), Spread.of(r.stages_us["step"])
        bus_us = sum(float(np.median(r.stages_us[k])) for k in ("sync", "collect", "command"))
        per_frame = total.median / r.frames
        loads = ", ".join(f"{x:.0%}" for x in r.loads)
        frame_ratio = per_frame / base_per_frame
        step_ratio = step.median / base_step
        link_ratio = n / base.n_links
        # With the base's links on more buses the step is the base's own computation: its
        # ratio is the machine's drift (1.05x once), and only µs/frame is being tested.
        step_ok = link_ratio == 1 or step_ratio < link_ratio
        s.add(
            f"N = {n} links on {b} bus{'es' if b > 1 else ''} ({r.frames} frames/cycle)",
            f"cycle median {total.median:.1f} / p99 {total.p99:.1f} µs "
            f"= {1e6 / total.median:,.0f} cycles/s; bus I/O {bus_us:.1f} µs, "
            f"step {step.median:.1f} µs, record "
            f"{float(np.median(r.stages_us['record'])):.1f} µs; load per bus {loads}",
            f"N = {base.n_links}, 1 bus: {base_per_frame:.2f} µs/frame, step {base_step:.1f} µs",
            f"{per_frame:.2f} µs/frame ({frame_ratio:.2f}x); step {step_ratio:.2f}x for "
            f"{link_ratio:g}x links",
            "µs/frame flat (<= 1.25x); step << N x (where N grows)",
            "" if (n, b) == min(runs) else verdict(frame_ratio <= 1.25 and step_ok),
        )
    over = [
        f"N = {n} on {b}: bus {j} at {x:.0%}"
        for (n, b), r in runs.items()
        for j, x in enumerate(r.loads)
        if x > busload.WARN_LOAD_FRACTION
    ]
    if over:
        s.notes.append(
            f"above the daemon's {busload.WARN_LOAD_FRACTION:.0%} bus-load warning at 1 kHz on "
            f"1 Mbit/s (a real bus could not carry these; timed anyway): {'; '.join(over)}"
        )
    broken = [f"N = {n} on {b}" for (n, b), r in runs.items() if r.incomplete]
    if broken:
        s.notes.append(f"cycles with a missing TPDO (the stub misbehaved): {', '.join(broken)}")
    s.notes.append(
        f"{n_cycles - WARMUP_CYCLES} cycles per case after {WARMUP_CYCLES} warm-up, back to back. "
        "Per bus the daemon's FieldBus + CyclicIO over the in-memory stub of cycle.py; one "
        "controller.step over all links; the real ThreadedRecorder. Not covered: the daemon's "
        "several-bus loop (not merged when this was written) with its DriveWatch/petter checks "
        "and clock (benchmark 1: a few µs), and the kernel's cost per frame (benchmark 3)."
    )
    s.notes.append(
        "Scenarios: hil_fig9c with its Table II links and loads repeated (cycle.py, "
        "scenario_with_links); links split over the buses in order, node ids 1..k on each bus."
    )
    s.data = {
        f"{n}x{b}": {
            "frames": r.frames,
            "loads": r.loads,
            "total_us": Spread.of(r.total_us).as_dict(),
            "stages_us": {k: Spread.of(v).as_dict() for k, v in r.stages_us.items()},
        }
        for (n, b), r in runs.items()
    }
    return s


def main(argv=None) -> int:
    from stats import markdown

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=3000)
    parser.add_argument("--links", default=",".join(map(str, LINKS)))
    parser.add_argument("--buses", default=",".join(map(str, BUSES)))
    parser.add_argument("--quick", action="store_true", help="400 cycles per case")
    args = parser.parse_args(argv)
    links = tuple(int(x) for x in args.links.split(","))
    buses = tuple(int(x) for x in args.buses.split(","))
    print(markdown([bench_bus_scaling(400 if args.quick else args.cycles, links, buses)]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
