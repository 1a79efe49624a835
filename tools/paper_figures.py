#!/usr/bin/env python3
"""Run the six paper scenarios offline and draw Figs. 7, 8 and 9 as PNGs.

    .venv/bin/python tools/paper_figures.py OUT_DIR

Writes OUT_DIR/<scenario>.mcap (the logs the figures are drawn from), fig7.png, fig8.png
and fig9.png, and prints the figures' key numbers.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from dedc_hil.analysis import figures
from dedc_hil.analysis.metrics import ControlMetrics
from dedc_hil.cli import main as cli_main
from dedc_hil.recorder.reader import read_log

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = (
    "fig7a_estimation",
    "fig7b_compensation",
    "fig7c_shaping",
    "fig9a_pd",
    "fig9b_consensus",
    "fig9c_consensus_de",
)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", type=Path)
    args = parser.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    logs = {}
    for name in SCENARIOS:
        out = args.out_dir / f"{name}.mcap"
        code = cli_main(
            ["simulate", str(ROOT / "config/scenarios" / f"{name}.yaml"), "--out", str(out)]
        )
        if code:
            return code
        logs[name] = read_log(out)
    draw = {
        "fig7.png": figures.fig7(*(logs[n] for n in SCENARIOS[:3])),
        "fig8.png": figures.fig8(logs["fig7c_shaping"]),
        "fig9.png": figures.fig9(*(logs[n] for n in SCENARIOS[3:])),
    }
    for name, fig in draw.items():
        fig.savefig(args.out_dir / name, dpi=110)
        print(f"wrote {args.out_dir / name}")
    a = ControlMetrics.of(logs["fig7a_estimation"].cycles)
    print(f"fig7a: D_hat at 5 s = {a.d_hat_final[0]:.4f} A (D_in/K = {0.02 / 0.0259:.4f} A)")
    for name in SCENARIOS[3:]:
        c = logs[name].cycles
        m = ControlMetrics.of(c, after_s=1.5)
        print(
            f"{name}: final q = {np.array2string(c.q[-1], precision=4)} rad, "
            f"max |q - q_ref| after 1.5 s = {m.tracking_after.max_abs.max():.4f} rad, "
            f"max disagreement after 1.5 s = {m.disagreement_after.worst_rad:.4f} rad"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
