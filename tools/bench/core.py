#!/usr/bin/env python3
"""Benchmark of the pure core: controller step time against its CPython floor, and offline
simulation rate.

The floor (issue 14, goal 1): the same cycle in plain Python floats, every gain folded in
advance (PD, consensus through the Laplacian, the DE's C(s) and G*), one link after the other
with the intermediate results reused: what hand-written CPython would do. It is checked to give
the core's numbers (to 1e-9) before anything is timed, so it is the same arithmetic.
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
    """(state, step) of the cycle in plain floats for PD + consensus (+ DE) (+ the drive's
    per-mille path): ``step(state, k, y, dq) -> (state, outputs)`` with lists of floats."""
    if p.pd_kp is None or p.laplacian is None:
        raise SystemExit("the float floor is written for PD + consensus (fig9c and kin)")
    n = p.n_links
    cq, cdq = folded.reference_coefficients(p.trajectory, start_q_rad)
    lap = np.asarray(p.laplacian)
    # consensus folded: u_cons_j = sum_i cy[j][i] y_i + cv[j][i] dq_i
    cy = (p.accel_to_current[:, None] * lap * -p.consensus_kp).tolist()
    cv = (p.accel_to_current[:, None] * lap * -p.consensus_kv).tolist()
    nc = 0 if p.de is None else p.de.c_a_t.shape[0]
    if p.de is not None and nc != 2:
        raise SystemExit("the float floor is written for a C(s) of order 2 (eq. 29)")
    link = []  # per link, one flat tuple of folded gains (unpacked into locals per link)
    for j in range(n):
        g = [cq[j, 0], cq[j, 1], cdq[j, 2], p.pd_kp[j], p.pd_kd[j], p.current_limit_A[j]]
        if p.rated_current_A is not None:
            rated = p.rated_current_A[j]
            g += [1000.0 / rated, rated, p.limits.per_mille_max[j]]
        else:
            g += [0.0, 0.0, 0.0]
        if p.de is not None:
            de, zoh = p.de, p.de.model_zoh
            gain = de.model_K[j] / de.model_J[j]
            a = de.c_a_t.T
            g += [*de.c_c, de.c_d, a[0, 0], a[0, 1], a[1, 0], a[1, 1], *de.c_b,
                  zoh.phi_qv[j], zoh.phi_vv[j], zoh.gam_q[j] * gain, zoh.gam_v[j] * gain]
        else:
            g += [0.0] * 13
        link.append((tuple(float(v) for v in g), cy[j], cv[j]))
    traj, period, inv_period = p.trajectory, p.period_s, 1.0 / p.period_s
    has_de, quantised = p.de is not None, p.rated_current_A is not None
    by_difference = p.velocity_from_position
    compensate = has_de and p.compensate
    rng = range(n)
    no_de = (0.0, 0.0, (0.0, 0.0))

    def step(state, k, y, dq_measured):
        prev, de_states = state
        if by_difference:
            dq = [0.0] * n if prev is None else [(y[j] - prev[j]) * inv_period for j in rng]
        else:
            dq = dq_measured
        r0, r1, r2, _ = folded.basis(traj, k * period)
        outs, new_de = [], []
        for j in rng:
            g, cyj, cvj = link[j]
            (cq0, cq1, cdq2, kp, kd, lim, s, rated, nmax, cc0, cc1, cd, a00, a01, a10, a11,
             b0, b1, phi_qv, phi_vv, g_q, g_v) = g
            yj, dqj = y[j], dq[j]
            q_ref = cq0 * r0 + cq1 * r1
            dq_ref = cdq2 * r2
            u_pd = kp * (q_ref - yj) + kd * (dq_ref - dqj)
            u_cons = 0.0
            for i in rng:
                u_cons += cyj[i] * y[i] + cvj[i] * dq[i]
            u_outer = u_pd + u_cons
            mq, mdq, (cx0, cx1) = de_states[j] if has_de else no_de
            err = mq - yj
            d_hat = cc0 * cx0 + cc1 * cx1 + cd * err
            u_cmd = u_outer + d_hat if compensate else u_outer
            sat = abs(u_cmd) > lim
            if quantised:
                tt = float(round(u_cmd * s))  # round: half to even, like np.rint
                tt = nmax if tt > nmax else (-nmax if tt < -nmax else tt)
                u = tt * rated / 1000.0
            else:
                tt = None
                u = lim if u_cmd > lim else (-lim if u_cmd < -lim else u_cmd)
            if has_de:
                v = u - d_hat
                new_de.append((mq + phi_qv * mdq + g_q * v, phi_vv * mdq + g_v * v,
                               (a00 * cx0 + a01 * cx1 + b0 * err, a10 * cx0 + a11 * cx1 + b1 * err)))
            outs.append((yj, dqj, q_ref, dq_ref, u_pd, u_cons, u_outer, d_hat, u, sat, tt))
        return (y, new_de), outs

    de0 = [(float(y0_rad[j]), 0.0, (0.0, 0.0)) for j in rng] if has_de else None
    return (None, de0), step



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
        want = np.array([out.q_ref, out.dq_ref, out.u_pd, out.u_cons, out.u_outer, out.d_hat,
                         out.u])
        worst = max(worst, float(np.max(np.abs(got - want))))
    if worst > 1e-9:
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = ROOT / "config/scenarios/fig9c_consensus_de.yaml"
    parser.add_argument("--scenario", action="append",
                        help=f"scenario file, repeatable (default {default.name} and hil_fig9c)")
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
        print(f"  floats median {med_f:.2f} us   p99 {np.percentile(t_float, 99):.2f} us"
              "   (plain-float loop, gains folded in advance)")
        print(f"  core / floats {ratio:.2f}x   (target <= {TARGET_RATIO:.1f}x: "
              f"{'met' if ratio <= TARGET_RATIO else 'MISSED'})")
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
