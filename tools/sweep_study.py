#!/usr/bin/env python3
"""The README's robustness study: two sweeps of the same J x K grid (fig10b, PD + consensus;
fig10c, PD + consensus + DE; config/sweeps/study_fig10{b,c}_jk.yaml) next to what `design`'s
Theorem 1 check predicts for each grid point.

Prediction per grid point: every link, linearised at the hold position (q1_rad) with its
load, G = K / (J s^2 + B s - m g l sin q1), passes Theorem 1 (i)-(iii) for the scenario's
C(s) (sigma = 0) and the discrete loop 1 + C_d G_d is stable at the scenario's rate: the DE
loop of eq. (8) is then stable. It says nothing of PD + consensus alone (no DE).

    dedc-hil sweep config/sweeps/study_fig10b_jk.yaml --out /tmp/study_b
    dedc-hil sweep config/sweeps/study_fig10c_jk.yaml --out /tmp/study_c
    .venv/bin/python tools/sweep_study.py /tmp/study_b /tmp/study_c [--bound 0.05]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dedc_hil.analysis.sweep.results import read_results  # noqa: E402
from dedc_hil.analysis.sweep.spec import load_spec, member_scenario  # noqa: E402
from dedc_hil.control.design.discrete import discrete_check  # noqa: E402
from dedc_hil.control.design.plants import linearised_link  # noqa: E402
from dedc_hil.control.design.theorem1 import theorem1_checks  # noqa: E402


def theorem1_predicts_stable(scenario) -> bool:
    c = scenario.controller.de.C
    num, den = np.array(c.num), np.array(c.den)
    q_hold = scenario.trajectory.q1_rad
    for link in scenario.plant.links:
        plant = linearised_link(link.K, link.J, link.B, link.mass_kg, link.lever_m, q_hold)
        if not all(check.passed for check in theorem1_checks(plant, num, den, 0.0)[:3]):
            return False
        g = plant.g
        if not discrete_check(num, den, g.num, g.den, 1.0 / scenario.period_s).stable:
            return False
    return True


def cell(row: dict, bound: float) -> str:
    if row["diverged"]:
        return "DIV"
    return "ok" if row["tracking_after_max_rad"] < bound else "hi"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pd_consensus", type=Path)
    ap.add_argument("with_de", type=Path)
    ap.add_argument("--bound", type=float, default=0.05)
    args = ap.parse_args()
    spec = load_spec(ROOT / "config/sweeps/study_fig10c_jk.yaml")
    b = {r["member"]: r for r in read_results(args.pd_consensus).to_pylist()}
    c = {r["member"]: r for r in read_results(args.with_de).to_pylist()}
    j_axis, k_axis = (a.grid for a in spec.grid_axes)
    print(f"cells: PD+consensus / PD+consensus+DE / Theorem 1 (T stable, U unstable); ok = max "
          f"|q_ref - q| after {spec.metrics.after_s} s < {args.bound} rad, hi = above, "
          "DIV = diverged\n")
    print("| J \\ K | " + " | ".join(f"{k:.2f}x" for k in k_axis) + " |")
    print("|---" * (len(k_axis) + 1) + "|")
    counts = {"b_ok": 0, "c_ok": 0, "T": 0, "c_ok_T": 0, "n": 0}
    for i, j_scale in enumerate(j_axis):
        cells = []
        for jj in range(len(k_axis)):
            m = i * len(k_axis) + jj
            t = theorem1_predicts_stable(member_scenario(spec, m))
            cb, cc = cell(b[m], args.bound), cell(c[m], args.bound)
            cells.append(f"{cb} / {cc} / {'T' if t else 'U'}")
            counts["n"] += 1
            counts["b_ok"] += cb == "ok"
            counts["c_ok"] += cc == "ok"
            counts["T"] += t
            counts["c_ok_T"] += (cc == "ok") == t
        print(f"| {j_scale:.2f}x | " + " | ".join(cells) + " |")
    n = counts["n"]
    print(f"\nunder {args.bound} rad: PD+consensus {counts['b_ok']}/{n}, with DE "
          f"{counts['c_ok']}/{n}; Theorem 1 predicts stable {counts['T']}/{n}; "
          f"DE 'ok' agrees with the prediction at {counts['c_ok_T']}/{n}")
    for name, rows in (("PD+consensus", b), ("with DE", c)):
        worst = max(r["tracking_after_max_rad"] for r in rows.values())
        best = min(r["tracking_after_max_rad"] for r in rows.values())
        print(f"{name}: max tracking error after {spec.metrics.after_s} s from {best:.4f} to "
              f"{worst:.4f} rad; diverged {sum(r['diverged'] for r in rows.values())}/{n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
