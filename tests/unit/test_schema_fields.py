"""The /cycle and /sim/truth fields: what a real run writes, what the published JSON Schemas
declare and what the reader's column classes hold are the same names.

The schemas' `properties` are written out by hand (with their descriptions), so they are a
second spelling to check against: the messages a `simulate` run really writes (through the
same encoders as the log) must validate and carry exactly the schema's fields, and the
reader's columns must be the schema's properties. The controller's `CycleOutput.as_record`
spells the names once more (dedc_hil.control stays pure and does not import the recorder).
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from typing import Any

import jsonschema
import numpy as np
import pytest

from dedc_hil import simulate
from dedc_hil.control.controller import CycleOutput
from dedc_hil.recorder import schemas
from dedc_hil.recorder.reader import Cycles, Truth
from dedc_hil.recorder.schemas import CYCLE, TRUTH
from dedc_hil.recorder.sink import RecordSink
from tests.unit.helpers import scenario

N_LINKS = 3


class Collect(RecordSink):
    """Keeps the payload bytes a sink would write, by topic."""

    def __init__(self) -> None:
        self.payloads: dict[str, list[bytes]] = {}

    def _offer(self, spec: schemas.ChannelSpec, encode: Any, args: tuple, log_time_ns: int) -> bool:
        self.payloads.setdefault(spec.topic, []).append(encode(*args))
        return True


@pytest.fixture(scope="module")
def simulated() -> dict[str, list[dict[str, Any]]]:
    sink = Collect()
    simulate.run(scenario("fig9c_consensus_de", duration_s=0.5), sink)
    return {topic: [json.loads(p) for p in raw] for topic, raw in sink.payloads.items()}


def _output() -> CycleOutput:
    names = (*schemas.CYCLE_LINK_FLOAT_FIELDS, *schemas.CYCLE_LINK_BOOL_FIELDS)
    arrays = {name: np.zeros(N_LINKS) for name in names}
    arrays["saturated"] = np.zeros(N_LINKS, dtype=bool)
    return CycleOutput(**arrays, target_torque=None)


def test_as_record_keys_are_the_schema_required_fields_in_order():
    record = _output().as_record(7, 0.001)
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


def test_reader_columns_are_the_schema_properties_in_order():
    assert _columns(Cycles) == list(CYCLE.schema["properties"])
    assert sorted(_columns(Truth)) == sorted(TRUTH.schema["properties"])  # seq last: optional
    # The reader's wire layout (key order of the fast path) is the schema's too.
    assert list(schemas.CYCLE_FIELDS) == list(CYCLE.schema["properties"])


@pytest.mark.parametrize("spec", [CYCLE, TRUTH], ids=lambda s: s.topic)
def test_a_simulate_run_writes_messages_with_exactly_the_schema_fields(simulated, spec):
    messages = simulated[spec.topic]
    assert len(messages) == 500
    validator = jsonschema.Draft202012Validator(spec.schema)
    declared = list(spec.schema["properties"])
    for obj in messages:
        validator.validate(obj)
        # simulate has no realtime fields and no held TPDOs: the required ones, in the
        # schema's order (the order the reader's fast path relies on).
        assert list(obj) == [name for name in declared if name in spec.schema["required"]]
    first = messages[0]
    assert all(len(first[name]) == N_LINKS for name in first if isinstance(first[name], list))
    with pytest.raises(jsonschema.ValidationError):
        validator.validate({**first, "unknown": 1.0})  # the schema is closed


def test_cycle_output_carries_every_per_link_field_of_the_schema():
    # simulate.Trace takes its columns (schemas' per-link fields) from CycleOutput by name.
    fields = [name for name in CycleOutput._fields if name != "target_torque"]
    assert fields == list(simulate.FIELDS)


def test_can_records_validate_with_and_without_their_bus():
    from dedc_hil.recorder.columns import CanFrame, can_frame_from_json
    from dedc_hil.recorder.encoding import encode_can

    validator = jsonschema.Draft202012Validator(schemas.CAN.schema)
    one = json.loads(encode_can(0.5, 0x181, b"\x27\x00", direction="rx"))
    several = json.loads(encode_can(0.5, 0x181, b"\x27\x00", direction="rx", bus="vcan1"))
    for obj in (one, several):
        validator.validate(obj)
    # A one-bus record is the record it always was; the bus is the one optional field.
    assert list(one) == list(schemas.CAN_REQUIRED) == schemas.CAN.schema["required"]
    assert list(several) == list(schemas.CAN_FIELDS) == list(schemas.CAN.schema["properties"])
    assert can_frame_from_json(0, one).bus is None
    assert can_frame_from_json(0, several).bus == "vcan1"
    assert sorted(f.name for f in dataclasses.fields(CanFrame)) == sorted(
        {"log_time_ns", "t_s", "can_id", "data", "ext", "direction", "error", "bus"}
    )
    with pytest.raises(jsonschema.ValidationError):
        validator.validate({**several, "bus": 1})
