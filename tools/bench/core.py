#!/usr/bin/env python3
"""Benchmark of the pure core: controller step time (3 links) and offline simulation rate.

Targets (issue 2): step median under 20 µs; a 5 s scenario at 1 kHz simulates in under 1 s.
Prints figures; asserts nothing (speed targets live in benchmarks, not in tests).

    .venv/bin/python tools/bench/core.py [--scenario FILE] [--steps N] [--repeat R]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from dedc_hil import simulate
from dedc_hil.compose import controller_params
from dedc_hil.config import load_scenario
from dedc_hil.control import controller as ctl
from dedc_hil.plant.links import LinkBank

ROOT = Path(__file__).resolve().parents[2]


def step_times_us(scenario, steps: int) -> np.ndarray:
    params = controller_params(scenario)
    bank = LinkBank(scenario)
    measurements = []
    for _ in range(steps):  # real measurements from a run, replayed into timed steps
        m = bank.measure()
        bank.apply(np.zeros(scenario.n_links))
        measurements.append((m.y_rad, m.dq_rad_s))
    state = ctl.initial_state(params, measurements[0][0])
    clock = time.perf_counter_ns
    out = np.empty(steps)
    for k, (y, dq) in enumerate(measurements):
        t0 = clock()
        state, _ = ctl.step(params, state, y, dq)
        out[k] = clock() - t0
    return out / 1000.0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = ROOT / "config/scenarios/fig9c_consensus_de.yaml"
    parser.add_argument("--scenario", default=str(default))
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)

    times = step_times_us(scenario, args.steps)
    print(f"controller step, {scenario.n_links} links, {args.steps} steps ({scenario.name}):")
    print(
        f"  median {np.median(times):.2f} us   p99 {np.percentile(times, 99):.2f} us"
        f"   max {times.max():.1f} us   (target: median < 20 us)"
    )
    runs = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        simulate.run(scenario)
        runs.append(time.perf_counter() - t0)
    best = min(runs)
    print(
        f"simulate {scenario.name}: {scenario.n_cycles} cycles ({scenario.duration_s:g} s at "
        f"{1 / scenario.period_s:g} Hz) in {best:.3f} s (best of {args.repeat}) = "
        f"{scenario.n_cycles / best:,.0f} cycles/s, {scenario.duration_s / best:.1f}x real time"
        f"   (target: under 1 s)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
