"""EDS files read once: the object dictionary, default values, and the questions a profile
check asks of an object (exists, PDO-mappable, readable/writable, its size and range)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import canopen
from canopen import objectdictionary as odict
from canopen.objectdictionary import ObjectDictionary, ODVariable

from dedc_hil.config import ConfigError

_CACHE: dict[tuple[Path, float], ObjectDictionary] = {}

# Bits of each integer type an EDS may give (CiA 301 data types).
TYPE_BITS = {
    odict.INTEGER8: 8,
    odict.INTEGER16: 16,
    odict.INTEGER32: 32,
    odict.UNSIGNED8: 8,
    odict.UNSIGNED16: 16,
    odict.UNSIGNED32: 32,
}
SIGNED = frozenset({odict.INTEGER8, odict.INTEGER16, odict.INTEGER32})


def read(path: str | Path, node_id: int = 1) -> ObjectDictionary:
    """The object dictionary of an EDS (ConfigError naming the file when it is unreadable)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: EDS file not found")
    key = (path.resolve(), path.stat().st_mtime + node_id * 1e-3)
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    try:
        od = canopen.import_od(str(path), node_id)
    except Exception as exc:  # noqa: BLE001 - canopen raises many kinds on a broken file
        why = " ".join(str(exc).split())[:160]  # one line, whatever the parser says
        raise ConfigError(f"{path}: not a readable EDS: {type(exc).__name__}: {why}") from None
    _CACHE[key] = od
    return od


INTERPOLATION_SUBS = {1: "sub-index 1 (time period value)", 2: "sub-index 2 (time index)"}


def interpolation_time_gap(od: ObjectDictionary) -> int | None:
    """The first sub-index of 0x60C2 (1 the value, 2 its power of ten) an EDS that has the
    object lacks, or None: without both the cycle cannot be written in a known unit."""
    return next((sub for sub in INTERPOLATION_SUBS if variable(od, 0x60C2, sub) is None), None)


def variable(od: ObjectDictionary, index: int, sub: int = 0) -> ODVariable | None:
    """The object index:sub, or None where the EDS has none."""
    try:
        obj = od[index]
    except KeyError:
        return None
    if isinstance(obj, ODVariable):
        return obj if sub == 0 else None
    try:
        return obj[sub]
    except KeyError:
        return None


def read_only_targets(
    od: ObjectDictionary, values: Mapping[tuple[int, int], int]
) -> dict[tuple[int, int], int]:
    """Of the values SDO writes would leave ((index, sub) -> value, `profile.final_values`),
    those of objects the EDS makes read-only. For a PDO's mapping writes these are a fixed
    mapping or transmission type: bring-up writes none of them (as canopen's
    ``PdoMap.save`` skips them) and checks that the drive holds them already."""
    out = {}
    for (index, sub), value in values.items():
        var = variable(od, index, sub)
        if var is not None and not var.writable:  # a missing one: the drive's abort names it
            out[index, sub] = value
    return out


def fixed_mismatch(index: int, sub: int, held: int, wanted: int) -> str:
    return (
        f"{index:#06x}:{sub:02X} is read-only and holds {held:#x}, the profile needs "
        f"{wanted:#x} (a fixed mapping: write the profile's PDO as the drive has it)"
    )


def default_of(od: ObjectDictionary, index: int, sub: int = 0) -> int | None:
    """What a drive of this file holds before a master writes: a DCF's ParameterValue (the
    configured value) where it has one, else the DefaultValue; as canopen's LocalNode, the
    emulator's dictionary, reads it."""
    var = variable(od, index, sub)
    if var is None:
        return None
    held = var.value if var.value is not None else var.default
    return None if held is None else int(held)


def value_fits(var: ODVariable, value: int) -> bool:
    bits = TYPE_BITS.get(var.data_type)
    if bits is None:
        return False
    if var.data_type in SIGNED:
        return -(1 << (bits - 1)) <= value < (1 << (bits - 1))
    return 0 <= value < (1 << bits)
