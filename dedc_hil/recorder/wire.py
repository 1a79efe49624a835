"""The wire layout of the series topics (/cycle, /sim/truth) and the plain JSON path.

Taken from the field lists of `schemas`: each field's name, whether it is per link, its
dtype, whether every message carries it and what fills it where a message does not. The
column classes (`columns.Cycles`, `columns.Truth`) name the same fields as attributes
(tests/unit/test_schema_fields.py checks they match). `columns_from_objects` is the plain
path every payload can take: columns from decoded JSON objects.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from dedc_hil.recorder import schemas


@dataclass(frozen=True)
class Field:
    name: str
    per_link: bool
    dtype: Any
    required: bool
    fill: Any = None  # value where an optional field is absent


# Where a message lacks an optional field: NaN for a number, False for a flag, -1 for an int.
_ABSENT = {np.float64: np.nan, np.bool_: False, np.int64: -1}


def _wire(
    order: tuple[str, ...],
    required: tuple[str, ...],
    link_fields: tuple[str, ...],
    bool_fields: tuple[str, ...],
    int_fields: tuple[str, ...],
) -> tuple[Field, ...]:
    out = []
    for name in order:
        dtype = np.bool_ if name in bool_fields else np.int64 if name in int_fields else np.float64
        is_required = name in required
        fill = None if is_required else _ABSENT[dtype]
        out.append(Field(name, name in link_fields, dtype, is_required, fill))
    return tuple(out)


CYCLE_WIRE = _wire(
    schemas.CYCLE_FIELDS,
    schemas.CYCLE_REQUIRED,
    (
        *schemas.CYCLE_LINK_FLOAT_FIELDS,
        *schemas.CYCLE_LINK_BOOL_FIELDS,
        *schemas.CYCLE_OPTIONAL_LINK_BOOL_FIELDS,
    ),
    (*schemas.CYCLE_LINK_BOOL_FIELDS, *schemas.CYCLE_OPTIONAL_LINK_BOOL_FIELDS),
    ("seq",),
)
TRUTH_WIRE = _wire(
    schemas.TRUTH_FIELDS,
    schemas.TRUTH_REQUIRED,
    schemas.TRUTH_LINK_FLOAT_FIELDS,
    (),
    ("seq",),
)


def known(wire: tuple[Field, ...], fields: Iterable[str]) -> frozenset[str]:
    names = frozenset(fields)
    unknown = names - {f.name for f in wire}
    if unknown:
        raise ValueError(f"unknown fields {sorted(unknown)}")
    return names


def columns_from_objects(wire: tuple[Field, ...], msgs: list[dict[str, Any]]) -> dict[str, Any]:
    """The plain path: columns from decoded JSON objects."""
    n_links = len(msgs[0]["q"]) if msgs else 0
    cols: dict[str, Any] = {}
    for f in wire:
        if f.required:
            if f.per_link:
                cols[f.name] = _link_column(msgs, f.name, f.dtype, n_links)
            else:
                cols[f.name] = _scalar_column(msgs, f.name, f.dtype)
        elif f.per_link:
            cols[f.name] = _optional_link(msgs, f.name, f.dtype, f.fill, n_links)
        else:
            cols[f.name] = _optional_scalar(msgs, f.name, f.dtype, f.fill)
    return cols


def _scalar_column(msgs: list[dict[str, Any]], name: str, dtype: Any) -> np.ndarray:
    return np.fromiter((m[name] for m in msgs), dtype=dtype, count=len(msgs))


def _link_column(msgs: list[dict[str, Any]], name: str, dtype: Any, n_links: int) -> np.ndarray:
    # Build via a flat list: np.array on a list of lists would accept ragged rows as objects.
    flat = [x for m in msgs for x in m[name]]
    if len(flat) != len(msgs) * n_links:
        raise ValueError(f"{name}: rows do not all have {n_links} links")
    return np.asarray(flat, dtype=dtype).reshape(len(msgs), n_links)


def _optional_scalar(
    msgs: list[dict[str, Any]], name: str, dtype: Any, fill: Any
) -> np.ndarray | None:
    if not any(name in m for m in msgs):
        return None
    return np.fromiter((m.get(name, fill) for m in msgs), dtype=dtype, count=len(msgs))


def _optional_link(
    msgs: list[dict[str, Any]], name: str, dtype: Any, fill: Any, n_links: int
) -> np.ndarray | None:
    if not any(name in m for m in msgs):
        return None
    absent = [fill] * n_links
    return _link_column([{name: m.get(name, absent)} for m in msgs], name, dtype, n_links)


def decode_list(payloads: list[bytes]) -> list[Any]:
    # One json.loads over the joined run is several times faster than one per message.
    return json.loads(b"[" + b",".join(payloads) + b"]")
