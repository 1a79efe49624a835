"""Where a cycle's output arrays are made: not in the daemon's cycle, not in a kept trace.

`CycleOutput` keeps the step's floats and makes its ndarrays when a field is first read
(tests/unit/test_cycle_output.py). The daemon's loop takes the numbers as lists; reading an
array field in the cycle would put a quarter of the step back (issue 14). A trace `simulate`
keeps holds every cycle's output: one whose arrays were made holds its numbers twice (that
ran the vcan guest out of memory on a 60 s run). Counted, not timed.
"""

from __future__ import annotations

import traceback
from collections import Counter

import pytest

from dedc_hil import simulate
from dedc_hil.control import controller as ctl
from dedc_hil.runtime import demo
from tests.unit.helpers import scenario


@pytest.fixture
def made(monkeypatch) -> Counter:
    """Each place that made an output's arrays (the caller's line) and how often."""
    counts: Counter = Counter()
    make = ctl.CycleOutput._made

    def counting(out):
        caller = traceback.extract_stack(limit=3)[0]
        counts[f"{caller.name} ({caller.filename.rsplit('/', 1)[-1]}:{caller.lineno})"] += 1
        return make(out)

    monkeypatch.setattr(ctl.CycleOutput, "_made", counting)
    return counts


def test_the_daemons_cycle_makes_no_array(made, tmp_path):
    report, _ = demo.run_demo(None, tmp_path / "demo.mcap", duration_s=1.0)
    assert report.cycles == 1000
    # once for the start's journal line, once for the stop ramp's last current
    assert sum(made.values()) <= 2, made
    assert {where.split(" ")[0] for where in made} <= {"_loop", "_safe_stop"}, made


def test_a_kept_trace_holds_the_numbers_once(made):
    sc = scenario("hil_fig9c", duration_s=0.5)
    trace = simulate.run(sc, keep_trace=True)
    assert trace.cycle["q"].shape == (500, 3) and trace.cycle["saturated"].dtype == bool
    assert sum(made.values()) == 0, made
