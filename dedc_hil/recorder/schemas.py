"""Wire contract of a dedc-hil MCAP log: topics, schema names, field lists, JSON Schemas.

Writer, reader, simulate and tests take the field lists from here, so a field added to
`/cycle` is added here. What has to spell the names out is checked against these lists by
tests/unit/test_schema_fields.py: `CycleOutput.as_record` (dedc_hil.control does not import
the recorder) and the attributes of the reader's `Cycles` and `Truth`.

The JSON Schemas (draft 2020-12) are stored in each file's Schema records, which is what
lets Foxglove and the `mcap` CLI show the messages without this package.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
METADATA_NAME = "dedc_hil"
METADATA_KEYS = ("version", "config", "scenario", "mode")


class LogLevel(IntEnum):
    """foxglove.LogLevel values, so /events shows up in Foxglove's Log panel."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


# /cycle: per-link lists in link order. Order here is the key order on the wire.
CYCLE_LINK_FLOAT_FIELDS = (
    "q",
    "dq",
    "q_ref",
    "dq_ref",
    "u_pd",
    "u_cons",
    "u_outer",
    "d_hat",
    "u",
)
CYCLE_LINK_BOOL_FIELDS = ("saturated",)
CYCLE_REQUIRED = ("seq", "t", *CYCLE_LINK_FLOAT_FIELDS, *CYCLE_LINK_BOOL_FIELDS)
# late_us / exec_us exist in realtime only; missed only when some TPDO was held.
CYCLE_OPTIONAL_SCALAR_FIELDS = ("late_us", "exec_us")
CYCLE_OPTIONAL_LINK_BOOL_FIELDS = ("missed",)
CYCLE_FIELDS = (*CYCLE_REQUIRED, *CYCLE_OPTIONAL_SCALAR_FIELDS, *CYCLE_OPTIONAL_LINK_BOOL_FIELDS)

TRUTH_LINK_FLOAT_FIELDS = ("q", "dq", "i", "d_in", "d_out")
TRUTH_REQUIRED = ("t", *TRUTH_LINK_FLOAT_FIELDS)
# seq is optional so the emulator can tie a truth sample to the cycle that produced it.
TRUTH_FIELDS = ("seq", *TRUTH_REQUIRED)

CAN_REQUIRED = ("t", "id", "ext", "dlc", "data", "dir", "error")
# bus: the channel the frame was on, only in the log of a daemon with several buses (a one-bus
# log stays as it was, and readers that predate the field see the frames they always saw).
CAN_OPTIONAL_FIELDS = ("bus",)
CAN_FIELDS = (*CAN_REQUIRED, *CAN_OPTIONAL_FIELDS)
CAN_DIRECTIONS = ("rx", "tx")
CAN_MAX_DATA_BYTES = 64  # CAN FD; classic frames carry at most 8
CAN_SFF_MAX_ID = 0x7FF
CAN_EFF_MAX_ID = 0x1FFFFFFF


def _number_list(description: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "number"}, "description": description}


def _bool_list(description: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "boolean"}, "description": description}


_CYCLE_DESCRIPTIONS = {
    "q": "measured position per link (rad)",
    "dq": "measured velocity per link (rad/s)",
    "q_ref": "reference position per link (rad)",
    "dq_ref": "reference velocity per link (rad/s)",
    "u_pd": "PD current per link (A)",
    "u_cons": "consensus current per link (A)",
    "u_outer": "outer-loop current U = u_pd + u_cons per link (A)",
    "d_hat": "disturbance estimate per link (A)",
    "u": "commanded current U' after limits per link (A)",
}

CYCLE_SCHEMA: dict[str, Any] = {
    "$schema": JSON_SCHEMA_DIALECT,
    "title": "dedc_hil.Cycle",
    "description": "One control cycle; every list is ordered by link",
    "type": "object",
    "properties": {
        "seq": {"type": "integer", "minimum": 0, "description": "cycle number"},
        "t": {"type": "number", "description": "nominal cycle time seq * period (s)"},
        **{name: _number_list(text) for name, text in _CYCLE_DESCRIPTIONS.items()},
        "saturated": _bool_list("current limit active per link"),
        "late_us": {"type": "number", "description": "SYNC lateness (us), realtime only"},
        "exec_us": {"type": "number", "description": "cycle execution time (us), realtime only"},
        "missed": _bool_list("TPDO missing this cycle, previous value held, per link"),
    },
    "required": list(CYCLE_REQUIRED),
    "additionalProperties": False,
}

TRUTH_SCHEMA: dict[str, Any] = {
    "$schema": JSON_SCHEMA_DIALECT,
    "title": "dedc_hil.Truth",
    "description": "Emulator ground truth at one cycle; every list is ordered by link",
    "type": "object",
    "properties": {
        "seq": {"type": "integer", "minimum": 0, "description": "cycle number"},
        "t": {"type": "number", "description": "plant time (s)"},
        "q": _number_list("true position per link (rad)"),
        "dq": _number_list("true velocity per link (rad/s)"),
        "i": _number_list("current actually applied per link (A)"),
        "d_in": _number_list("input (load) disturbance per link (Nm)"),
        "d_out": _number_list("output (measurement) disturbance per link (rad)"),
    },
    "required": list(TRUTH_REQUIRED),
    "additionalProperties": False,
}

# The field subset of foxglove's published foxglove.Log JSON Schema that Foxglove's Log
# panel reads; kept with foxglove's title so the panel recognises the schema name.
LOG_SCHEMA: dict[str, Any] = {
    "$schema": JSON_SCHEMA_DIALECT,
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
            },
            "required": ["sec", "nsec"],
            "description": "Timestamp of log message",
        },
        "level": {
            "title": "foxglove.LogLevel",
            "description": "Log level",
            "oneOf": [{"title": level.name, "const": int(level)} for level in LogLevel],
        },
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}

CAN_SCHEMA: dict[str, Any] = {
    "$schema": JSON_SCHEMA_DIALECT,
    "title": "dedc_hil.CanFrame",
    "description": "One raw CAN frame as seen by the daemon or the emulator",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "bus timestamp (s)"},
        "id": {"type": "integer", "minimum": 0, "maximum": CAN_EFF_MAX_ID},
        "ext": {"type": "boolean", "description": "29-bit identifier"},
        "dlc": {"type": "integer", "minimum": 0, "maximum": CAN_MAX_DATA_BYTES},
        "data": {
            "type": "string",
            "pattern": "^([0-9a-f]{2})*$",
            "maxLength": 2 * CAN_MAX_DATA_BYTES,
            "description": "payload as lowercase hex",
        },
        "dir": {"enum": list(CAN_DIRECTIONS), "description": "rx or tx, seen from the logger"},
        "error": {"type": "boolean", "description": "error frame"},
        "bus": {
            "type": "string",
            "description": "channel of the bus the frame was on (a daemon with several buses)",
        },
    },
    "required": list(CAN_REQUIRED),
    "additionalProperties": False,
}


@dataclass(frozen=True)
class ChannelSpec:
    """One topic of the log: what the writer registers and the reader looks for."""

    topic: str
    schema_name: str
    schema: dict[str, Any]

    @property
    def schema_bytes(self) -> bytes:
        return json.dumps(self.schema, separators=(",", ":")).encode()


CYCLE = ChannelSpec("/cycle", "dedc_hil.Cycle", CYCLE_SCHEMA)
TRUTH = ChannelSpec("/sim/truth", "dedc_hil.Truth", TRUTH_SCHEMA)
EVENTS = ChannelSpec("/events", "foxglove.Log", LOG_SCHEMA)
CAN = ChannelSpec("/can", "dedc_hil.CanFrame", CAN_SCHEMA)
CHANNELS = (CYCLE, TRUTH, EVENTS, CAN)
