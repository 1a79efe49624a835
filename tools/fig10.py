#!/usr/bin/env python3
"""The paper's experiment (Fig. 10) as HIL: the daemon against the emulated drives, one PNG.

    .venv/bin/python tools/fig10.py OUT_DIR [--interface virtual] [--channel NAME]
    .venv/bin/python tools/fig10.py OUT_DIR --logs A.mcap B.mcap C.mcap   (plot existing logs)

Runs config/scenarios/fig10{a_pd,b_consensus,c_consensus_de}.yaml with `dedc-hil demo`'s
machinery (dedc-sim's Emulator and the daemon in one process, lockstep; the gravity loads of
0, 0.165 and 0.279 kg on 5 cm levers live in the emulator), writes OUT_DIR/<scenario>.mcap
and OUT_DIR/fig10.png (PD only | PD + consensus | PD + consensus + DE, side by side), and
prints the numbers the figure shows.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ("fig10a_pd", "fig10b_consensus", "fig10c_consensus_de")
TITLES = (
    "Fig. 10 (left): PD only",
    "Fig. 10 (centre): PD + consensus",
    "Fig. 10 (right): PD + consensus + DE",
)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--interface", default="virtual")
    parser.add_argument("--channel", default=None)
    parser.add_argument("--logs", nargs=3, type=Path, help="plot these logs instead of running")
    args = parser.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)

    from dedc_hil.analysis import figures
    from dedc_hil.analysis.metrics import ControlMetrics
    from dedc_hil.recorder.reader import read_log
    from dedc_hil.runtime.demo import DEMO_CHANNEL, run_demo

    paths = args.logs
    if paths is None:
        paths = []
        channel = args.channel or (DEMO_CHANNEL if args.interface == "virtual" else "vcan0")
        for name in SCENARIOS:
            out = args.out_dir / f"{name}.mcap"
            report, _ = run_demo(
                ROOT / "config" / "scenarios" / f"{name}.yaml",
                out,
                mode="lockstep",
                interface=args.interface,
                channel=channel,
            )
            if report.exit_code != 0:
                print(f"fig10: {name}: the run failed: {report.fault}", file=sys.stderr)
                return 1
            paths.append(out)
    logs = [read_log(p) for p in paths]
    fig = figures.link_positions(logs, TITLES)
    png = args.out_dir / "fig10.png"
    fig.savefig(png, dpi=110)
    for path, log in zip(paths, logs, strict=True):
        c = log.cycles
        m = ControlMetrics.of(c)
        print(
            f"{Path(path).stem}: {len(c.seq)} cycles; final q "
            + " ".join(f"{v:.3f}" for v in c.q[-1])
            + f" rad; rms error {' '.join(f'{v:.3f}' for v in m.tracking.rms)} rad; "
            f"max spread {m.disagreement.worst_rad:.3f} rad; final D_hat "
            + " ".join(f"{v:+.3f}" for v in m.d_hat_final)
            + " A"
        )
    print(f"fig10: {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
