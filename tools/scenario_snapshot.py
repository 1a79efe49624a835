"""Every shipped scenario simulated and decoded to arrays, for "behaviour unchanged" checks.

    python tools/scenario_snapshot.py OUT_DIR                  # /cycle and /sim/truth per scenario
    python tools/scenario_snapshot.py OUT_DIR --compare BASE   # and bit for bit against BASE

Each scenario of config/scenarios/ is run by `dedc-hil simulate` (the checkout this script
lives in), its log read back with the public reader, and the decoded columns of /cycle and
/sim/truth written to OUT_DIR/NAME.npz. With --compare every array of BASE_DIR/NAME.npz must
be there with the same dtype, shape and bytes; exit 1 naming each difference and by how much
(elements, largest difference, in ulps and relative). A snapshot taken
before a refactor and one after it prove the refactor changed no number (issue 11 was checked
this way after every merge). Decoded arrays, not file bytes: the check is on the numbers.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CYCLE = ("seq", "t", "q", "dq", "q_ref", "dq_ref", "u_pd", "u_cons", "u_outer", "d_hat", "u")
CYCLE += ("saturated",)
TRUTH = ("t", "q", "dq", "i", "d_in", "d_out")


def snapshot(out: Path) -> list[str]:
    from dedc_hil.recorder import read_log

    out.mkdir(parents=True, exist_ok=True)
    failed = []
    for scenario in sorted((ROOT / "config" / "scenarios").glob("*.yaml")):
        log = out / f"{scenario.stem}.mcap"
        run = subprocess.run(
            [sys.executable, "-m", "dedc_hil.cli", "simulate", str(scenario), "--out", str(log)],
            capture_output=True,
            text=True,
            cwd=ROOT,
        )
        if run.returncode != 0:
            failed.append(f"{scenario.stem}: simulate exit {run.returncode}: {run.stderr[-200:]}")
            continue
        data = read_log(str(log))
        arrays = {f"cycle_{k}": np.asarray(getattr(data.cycles, k)) for k in CYCLE}
        if data.truth is not None:
            arrays |= {f"truth_{k}": np.asarray(getattr(data.truth, k)) for k in TRUTH}
        np.savez(out / f"{scenario.stem}.npz", **arrays)
        print(f"{scenario.stem}: {len(data.cycles.seq)} cycles")
    return failed


def compare(out: Path, base: Path) -> list[str]:
    differences = []
    for before in sorted(base.glob("*.npz")):
        after = out / before.name
        if not after.exists():
            differences.append(f"{before.stem}: missing")
            continue
        a, b = np.load(before), np.load(after)
        for key in a.files:
            if key not in b.files:
                differences.append(f"{before.stem}: {key} missing")
            elif (a[key].dtype, a[key].shape, a[key].tobytes()) != (
                b[key].dtype,
                b[key].shape,
                b[key].tobytes(),
            ):
                differences.append(f"{before.stem}: {key} differs{_how(a[key], b[key])}")
    return differences


def _how(a: np.ndarray, b: np.ndarray) -> str:
    """By how much: elements that differ, the largest difference, in ulps and relative."""
    if a.shape != b.shape or a.dtype != b.dtype:
        return f" ({a.dtype} {a.shape} -> {b.dtype} {b.shape})"
    if a.dtype.kind != "f":
        return f": {int(np.count_nonzero(a != b))} of {a.size} elements"
    differ = ~((a == b) | (np.isnan(a) & np.isnan(b)))
    if not np.any(differ):
        return ": only the sign of zeros"
    x, y = a[differ], b[differ]
    ulps = np.array([abs(i - j) for i, j in zip(_ordered(x), _ordered(y), strict=True)])
    diff = np.abs(x - y)
    relative = float(np.max(diff / np.maximum(np.abs(x), np.abs(y))))
    return (
        f": {int(np.count_nonzero(differ))} of {a.size} elements, max |diff| "
        f"{float(np.max(diff)):.3g} (max relative {relative:.3g}, max {int(np.max(ulps))} ulps,"
        f" median {int(np.median(ulps))})"
    )


def _ordered(x: np.ndarray) -> list[int]:
    """float64 as integers in the order of the floats (adjacent floats differ by 1)."""
    return [i if i >= 0 else -(2**63) - i for i in x.astype(np.float64).view(np.int64).tolist()]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="folder for the logs and NAME.npz")
    parser.add_argument("--compare", type=Path, metavar="BASE", help="a snapshot folder")
    args = parser.parse_args()
    problems = snapshot(args.out)
    if args.compare is not None:
        problems += compare(args.out, args.compare)
        if not problems:
            print(f"identical: every array of {args.compare} bit for bit")
    for problem in problems:
        print(problem, file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
