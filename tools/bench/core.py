#!/usr/bin/env python3
"""Benchmark of the pure core: controller step time against its CPython floor, and offline
simulation rate.

The floor (issue 14, goal 1): the same cycle in plain Python floats, every gain folded in
advance (PD, consensus through the Laplacian, the DE's C(s) and G*), one link after the other
with the intermediate results reused: what hand-written CPython would do. It is checked to give
the core's numbers bit for bit before anything is timed: it is the same arithmetic.
Targets: the core's step at most 2.0x the floor (issue 14); a 5 s scenario at 1 kHz
simulates in under 1 s (issue 2). Prints figures; asserts nothing.

    .venv/bin/python tools/bench/core.py [--scenario FILE] [--steps N] [--repeat R]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from dedc_hil import simulate
from dedc_hil.compose import controller_params
from dedc_hil.config import load_scenario
from dedc_hil.control import controller as ctl
from dedc_hil.control import folded

ROOT = Path(__file__).resolve().parents[2]
TARGET_RATIO = 2.0


def float_floor(p: ctl.ControllerParams, start_q_rad: np.ndarray, y0_rad: np.ndarray):
    """(state, step) of the cycle in plain floats, hand-written for PD + consensus + a DE with
    a C(s) of order 2 (+ the drive's per-mille path): ``step(state, k, y, dq) -> (state,
    outputs)`` on lists of floats, gains folded into one tuple per link in advance."""
    if p.pd_kp is None or p.laplacian is None or p.de is None or p.de.c_a_t.shape[0] != 2:
        raise SystemExit("the float floor is written for PD + consensus + DE (fig9c and kin)")
    n = p.n_links
    coef = folded.reference_coefficients(p.trajectory, start_q_rad)
    lap = np.asarray(p.laplacian).tolist()
    de, zoh = p.de, p.de.model_zoh
    (a00, a01), (a10, a11) = de.c_a_t.T.tolist()
    (b0, b1), (cc0, cc1), cd = de.c_b.tolist(), de.c_c.tolist(), float(de.c_d)
    quantised = p.rated_current_A is not None
    link = []
    for j in range(n):
        rated = p.rated_current_A[j] if quantised else 0.0
        n_max = p.limits.n_max[j] if quantised else 0.0
        g = (
            *coef[j],
            p.pd_kp[j],
            p.pd_kd[j],
            p.current_limit_A[j],
            rated,
            n_max,
            p.accel_to_current[j],
            de.model_K[j],
            de.model_J[j],
            zoh.phi_qv[j],
            zoh.phi_vv[j],
            zoh.gam_q[j],
            zoh.gam_v[j],
        )
        link.append((tuple(float(v) for v in g), lap[j]))
    traj, period = p.trajectory, p.period_s
    kp_c, kv_c = float(p.consensus_kp), float(p.consensus_kv)
    by_difference = p.velocity_from_position
    rng = range(n)

    def step(state, k, y, dq_measured):
        prev, de_states = state
        if by_difference:
            dq = [0.0] * n if prev is None else [(y[j] - prev[j]) / period for j in rng]
        else:
            dq = dq_measured
        r0, r1, r2, rd, span = folded.basis(traj, k * period)
        s = [-kp_c * y[i] - kv_c * dq[i] for i in rng]
        outs, new_de = [], []
        for j in rng:
            g, lj = link[j]
            (
                c0,
                c1,
                c2,
                d,
                kp,
                kd,
                lim,
                rated,
                n_max,
                a2c,
                mk,
                mj,
                phi_qv,
                phi_vv,
                gam_q,
                gam_v,
            ) = g
            yj, dqj = y[j], dq[j]
            q_ref = c0 * r0 + c1 * r1 + c2 * r2
            dq_ref = d * rd / span
            u_pd = kp * (q_ref - yj) + kd * (dq_ref - dqj)
            accel = lj[0] * s[0]
            for i in range(1, n):
                accel = accel + lj[i] * s[i]
            u_cons = a2c * accel
            u_outer = u_pd + u_cons
            mq, mdq, cx0, cx1 = de_states[j]
            err = mq - yj
            d_hat = cx0 * cc0 + cx1 * cc1 + cd * err
            u_cmd = u_outer + d_hat
            sat = abs(u_cmd) > lim
            u = lim if u_cmd > lim else (-lim if u_cmd < -lim else u_cmd)
            if quantised:
                tt = float(round(u * 1000.0 / rated))  # round: half to even, like np.rint
                tt = n_max if tt > n_max else (-n_max if tt < -n_max else tt)
                u = tt * rated / 1000.0
            else:
                tt = None
            v = u - d_hat
            acc = mk * v / mj
            new_de.append(
                (
                    mq + phi_qv * mdq + gam_q * acc,
                    phi_vv * mdq + gam_v * acc,
                    cx0 * a00 + cx1 * a01 + b0 * err,
                    cx0 * a10 + cx1 * a11 + b1 * err,
                )
            )
            outs.append((yj, dqj, q_ref, dq_ref, u_pd, u_cons, u_outer, d_hat, u, sat, tt))
        return (y, new_de), outs

    return (None, [(float(y0_rad[j]), 0.0, 0.0, 0.0) for j in rng]), step


def measurements(scenario, steps: int) -> list:
    """The measurements the core saw in a simulated run, replayed into timed steps."""
    params = controller_params(scenario)
    trace = simulate.run(scenario, keep_trace=True)
    q, dq = trace.cycle["q"][:steps], trace.cycle["dq"][:steps]
    if params.velocity_from_position:
        return [(y.copy(), None) for y in q]
    return [(y.copy(), v.copy()) for y, v in zip(q, dq, strict=True)]


def timed_steps(scenario, meas: list) -> tuple[np.ndarray, np.ndarray]:
    """Step times (µs) of the core and of the float floor over the same measurements, in
    alternating blocks (so load changes hit both alike); the floor's numbers checked first."""
    p = controller_params(scenario)
    y0 = meas[0][0]
    state0 = ctl.initial_state(p, y0)
    fstate0, fstep = float_floor(p, state0.start_q_rad, y0)
    as_lists = [(y.tolist(), None if dq is None else dq.tolist()) for y, dq in meas]
    state, fstate = state0, fstate0
    worst = 0.0
    for k, ((y, dq), (yl, dql)) in enumerate(zip(meas, as_lists, strict=True)):
        state, out = ctl.step(p, state, y, dq)
        fstate, fouts = fstep(fstate, k, yl, dql)
        got = np.array([[o[i] for o in fouts] for i in (2, 3, 4, 5, 6, 7, 8)])
        want = np.array(
            [out.q_ref, out.dq_ref, out.u_pd, out.u_cons, out.u_outer, out.d_hat, out.u]
        )
        worst = max(worst, float(np.max(np.abs(got - want))))
    if worst != 0.0:
        raise SystemExit(f"the float floor is not the core's arithmetic: differs by {worst:g}")
    clock = time.perf_counter_ns
    t_core, t_float = np.empty(len(meas)), np.empty(len(meas))
    block = 500
    for lo in range(0, len(meas), block):
        state = state0 if lo == 0 else state
        for k in range(lo, min(lo + block, len(meas))):
            y, dq = meas[k]
            t0 = clock()
            state, _ = ctl.step(p, state, y, dq)
            t_core[k] = clock() - t0
        fstate = fstate0 if lo == 0 else fstate
        for k in range(lo, min(lo + block, len(meas))):
            yl, dql = as_lists[k]
            t0 = clock()
            fstate, _ = fstep(fstate, k, yl, dql)
            t_float[k] = clock() - t0
    return t_core / 1000.0, t_float / 1000.0


def bench_core(steps: int = 20000) -> object:
    """Benchmark 8 of tools/bench: the core's step against its float floor, fig9c and
    hil_fig9c, as a `stats.Section`."""
    from stats import Section, Spread, ratio_text, verdict

    s = Section("9", "The core's step against its CPython floor (3 links, µs)")
    for name in ("fig9c_consensus_de", "hil_fig9c"):
        scenario = load_scenario(ROOT / f"config/scenarios/{name}.yaml")
        t_core, t_float = timed_steps(scenario, measurements(scenario, steps))
        core, floor = Spread.of(t_core), Spread.of(t_float)
        s.add(
            f"controller.step, {name}",
            core.text("µs", 2),
            f"plain-float loop, gains folded: {floor.text('µs', 2)}",
            ratio_text(core.median, floor.median),
            f"median <= {TARGET_RATIO:.1f}x the floor",
            verdict(core.median <= TARGET_RATIO * floor.median),
        )
        s.data[name] = {"core_us": core.as_dict(), "float_us": floor.as_dict()}
    s.notes.append(
        "The floor is tools/bench/core.py's hand-written float loop of the same law, checked "
        "to give the core's numbers bit for bit before it is timed; both timed over the same "
        "measurements in alternating blocks of 500 steps."
    )
    return s


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = ROOT / "config/scenarios/fig9c_consensus_de.yaml"
    parser.add_argument(
        "--scenario",
        action="append",
        help=f"scenario file, repeatable (default {default.name} and hil_fig9c)",
    )
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    files = args.scenario or [str(default), str(ROOT / "config/scenarios/hil_fig9c.yaml")]
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    for file in files:
        scenario = load_scenario(file)
        t_core, t_float = timed_steps(scenario, measurements(scenario, args.steps))
        med_c, med_f = float(np.median(t_core)), float(np.median(t_float))
        ratio = med_c / med_f
        print(f"controller step, {scenario.n_links} links, {args.steps} steps ({scenario.name}):")
        print(f"  core   median {med_c:.2f} us   p99 {np.percentile(t_core, 99):.2f} us")
        print(
            f"  floats median {med_f:.2f} us   p99 {np.percentile(t_float, 99):.2f} us"
            "   (plain-float loop, gains folded in advance)"
        )
        print(
            f"  core / floats {ratio:.2f}x   (target <= {TARGET_RATIO:.1f}x: "
            f"{'met' if ratio <= TARGET_RATIO else 'MISSED'})"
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
            f"{scenario.n_cycles / best:,.0f} cycles/s, {scenario.duration_s / best:.1f}x real"
            " time   (target: under 1 s)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
