"""tools/bench/sim.py on vcan0: two processes, a fraction of a second each.

Not a timed test (the figures of a short run on a shared machine mean little; the real
measurement is `tools/bench/sim.py` run on its own). What it checks is that the cycles the
figures count happened on the bus: in every phase the drive process received exactly the
SYNCs the master sent, and each was a full exchange (the master waits for every TPDO).
"""

from __future__ import annotations

import json
import subprocess
import sys

from tests.vcan.test_sim_interop import ROOT


def test_bench_sim_runs_on_vcan0():
    p = subprocess.run(
        [sys.executable, "tools/bench/sim.py", "--seconds", "0.3", "--rounds", "1", "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    result = json.loads(p.stdout)
    assert result["interface"] == "socketcan" and result["channel"] == "vcan0"
    phases = result["syncs"]
    assert [ph["side"] for ph in phases] == ["bare", "emulator"]  # one round
    for ph in phases:
        assert ph["sent"] > 0 and ph["seen"] == ph["sent"], ph
