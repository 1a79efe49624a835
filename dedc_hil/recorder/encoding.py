"""Records to payload bytes: compact JSON, keys in schema order, every float exact.

Python's float repr round-trips float64 exactly, so a value read back from the log is
bit-identical to the value the controller used, which `replay` depends on. Non-finite
numbers are refused (JSON has none). Keys are written in schema order whatever order the
caller built its dict in, which the reader's fast path (`json_columns`) relies on.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from dedc_hil.recorder import schemas
from dedc_hil.recorder.schemas import CYCLE, TRUTH, ChannelSpec, LogLevel

_NS_PER_S = 1_000_000_000


def _json_default(obj: Any) -> Any:
    # np.float64 subclasses float and is encoded natively; everything else numpy lands here.
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    raise TypeError(f"cannot encode {type(obj).__name__} as JSON")


def _non_finite_path(obj: Any, path: str = "") -> str | None:
    if isinstance(obj, dict):
        for key, value in obj.items():
            found = _non_finite_path(value, f"{path}.{key}" if path else str(key))
            if found is not None:
                return found
        return None
    if isinstance(obj, np.ndarray):
        obj = obj.tolist()
    if isinstance(obj, list | tuple):
        for index, value in enumerate(obj):
            found = _non_finite_path(value, f"{path}[{index}]")
            if found is not None:
                return found
        return None
    if isinstance(obj, float | np.floating) and not np.isfinite(obj):
        return f"{path} = {obj}"
    return None


# One encoder for every payload: json.dumps with options builds a new one per call (~2 µs).
# It holds no state between calls, so threads may share it.
_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=_json_default)


def encode_json(obj: Any) -> bytes:
    """Deterministic compact JSON bytes; numpy arrays and scalars become plain lists/numbers.

    Raises ValueError for NaN or infinity: callers guarantee finiteness, and a silent null
    would break replay.
    """
    try:
        text = _ENCODER.encode(obj)
    except ValueError as exc:
        where = _non_finite_path(obj)
        raise ValueError(f"non-finite number in record: {where or exc}") from exc
    return text.encode()


def _ordered(
    record: dict[str, Any], fields: tuple[str, ...], required: tuple[str, ...], spec: ChannelSpec
) -> dict[str, Any]:
    # Re-keying in schema order makes the bytes independent of how the caller built the dict.
    missing = [name for name in required if name not in record]
    unknown = record.keys() - fields
    if missing or unknown:
        raise ValueError(
            f"{spec.topic} record: missing {sorted(missing)}, unknown {sorted(unknown)}"
        )
    return {name: record[name] for name in fields if name in record}


def encode_cycle(record: dict[str, Any]) -> bytes:
    return encode_json(_ordered(record, schemas.CYCLE_FIELDS, schemas.CYCLE_REQUIRED, CYCLE))


_CYCLE_LINK_FIELDS = (*schemas.CYCLE_LINK_FLOAT_FIELDS, *schemas.CYCLE_LINK_BOOL_FIELDS)


def encode_cycle_of(
    seq: int,
    t_s: float,
    links: Any,
    missed: Any = None,
    late_us: float | None = None,
    exec_us: float | None = None,
) -> bytes:
    """The /cycle payload from the numbers themselves: `links` is a `CycleOutput` (its
    `values(name)`: the link fields of the schema as lists, made of the step's own floats
    without an array); the optional fields are left out when None.

    The same bytes as `encode_cycle` of the equivalent dict: the dict is built here, in schema
    order, so a recorder can run this in its writer thread instead of the control thread.
    """
    record: dict[str, Any] = {"seq": seq, "t": t_s}
    for name in _CYCLE_LINK_FIELDS:
        record[name] = links.values(name)
    if late_us is not None:
        record["late_us"] = late_us
    if exec_us is not None:
        record["exec_us"] = exec_us
    if missed is not None:
        record["missed"] = [bool(m) for m in missed]
    return encode_json(record)


def encode_truth(record: dict[str, Any]) -> bytes:
    return encode_json(_ordered(record, schemas.TRUTH_FIELDS, schemas.TRUTH_REQUIRED, TRUTH))


def encode_event(
    level: int,
    message: str,
    log_time_ns: int,
    name: str = "dedc_hil",
    file: str = "",
    line: int = 0,
) -> bytes:
    sec, nsec = divmod(int(log_time_ns), _NS_PER_S)
    return encode_json(
        {
            "timestamp": {"sec": sec, "nsec": nsec},
            "level": int(LogLevel(level)),
            "message": message,
            "name": name,
            "file": file,
            "line": line,
        }
    )


def encode_can(
    t_s: float,
    can_id: int,
    data: bytes,
    ext: bool = False,
    direction: str = "rx",
    error: bool = False,
    bus: str | None = None,
) -> bytes:
    max_id = schemas.CAN_EFF_MAX_ID if ext else schemas.CAN_SFF_MAX_ID
    if not 0 <= can_id <= max_id:
        raise ValueError(f"CAN id {can_id:#x} out of range for {'29' if ext else '11'}-bit")
    if len(data) > schemas.CAN_MAX_DATA_BYTES:
        raise ValueError(f"CAN payload of {len(data)} bytes exceeds {schemas.CAN_MAX_DATA_BYTES}")
    if direction not in schemas.CAN_DIRECTIONS:
        raise ValueError(f"CAN direction must be one of {schemas.CAN_DIRECTIONS}: {direction!r}")
    record = {
        "t": float(t_s),
        "id": int(can_id),
        "ext": bool(ext),
        "dlc": len(data),
        "data": bytes(data).hex(),
        "dir": direction,
        "error": bool(error),
    }
    if bus is not None:
        record["bus"] = str(bus)
    return encode_json(record)
