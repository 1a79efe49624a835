"""Smoke test of tools/bench/sim.py (a benchmark, not a timed test: only that it runs)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_bench_sim_runs_on_the_virtual_bus():
    p = subprocess.run(
        [sys.executable, "tools/bench/sim.py", "--interface", "virtual", "--seconds", "0.2"]
        + ["--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    result = json.loads(p.stdout)
    assert result["bare_cycles_per_s"] > 0 and result["emulator_cycles_per_s"] > 0
    assert result["ratio"] == result["emulator_cycles_per_s"] / result["bare_cycles_per_s"]
