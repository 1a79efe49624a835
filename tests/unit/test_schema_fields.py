"""The /cycle and /sim/truth field lists of `recorder.schemas` are the only ones.

Two places have to spell the names out and are checked here instead: the controller's
`CycleOutput.as_record` (dedc_hil.control stays pure and does not import the recorder) and
the attributes of the reader's column classes.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np

from dedc_hil import simulate
from dedc_hil.control.controller import CycleOutput
from dedc_hil.recorder import schemas
from dedc_hil.recorder.reader import Cycles, Truth

N_LINKS = 3


def _output() -> CycleOutput:
    names = (*schemas.CYCLE_LINK_FLOAT_FIELDS, *schemas.CYCLE_LINK_BOOL_FIELDS)
    arrays = {name: np.zeros(N_LINKS) for name in names}
    arrays["saturated"] = np.zeros(N_LINKS, dtype=bool)
    return CycleOutput(**arrays, target_torque=None)


def test_as_record_keys_are_the_schema_required_fields_in_order():
    record = _output().as_record(7, 0.001)
    assert list(record) == list(schemas.CYCLE_REQUIRED)
    assert list(record) == schemas.CYCLE_SCHEMA["required"]


def test_as_record_values_have_the_schema_shapes():
    record = _output().as_record(7, 0.001)
    assert record["seq"] == 7 and record["t"] == 7 * 0.001
    for name in schemas.CYCLE_LINK_FLOAT_FIELDS:
        assert record[name] == [0.0] * N_LINKS
    for name in schemas.CYCLE_LINK_BOOL_FIELDS:
        assert record[name] == [False] * N_LINKS


def test_control_does_not_import_the_recorder():
    code = (
        "import sys, dedc_hil.control.controller; "
        "print(sorted(m for m in sys.modules if m.startswith('dedc_hil.recorder')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def _columns(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.name != "log_time_ns"]


def test_reader_columns_are_the_schema_fields_in_order():
    assert _columns(Cycles) == list(schemas.CYCLE_FIELDS)
    assert sorted(_columns(Truth)) == sorted(schemas.TRUTH_FIELDS)  # seq is last: optional


def test_cycle_output_carries_every_per_link_field_of_the_schema():
    # simulate.Trace takes its columns (schemas' per-link fields) from CycleOutput by name.
    fields = [name for name in CycleOutput._fields if name != "target_torque"]
    assert fields == list(simulate.FIELDS)
