"""CiA 402's interpolation time period 0x60C2: the cycle a CSx drive interpolates (or watches)
its targets over, value (sub 1, u8) x 10^index (sub 2, i8) s; and the bring-up step that
writes the cycle there.

Drives constrain the index though their EDS calls it rw: Nanotec PD4-E / PD4-C ("must have
the value -3"), Delta ASDA ("always -3"), Kollmorgen AKD ("only multiples of 1 ms", and it
takes a new period only when both sub-indices are written). So the index a drive holds is
kept wherever the cycle is a whole value in it, and a new one is ms where the cycle allows.
"""

from __future__ import annotations

import logging
from typing import Protocol

from canopen.objectdictionary import ObjectDictionary

from dedc_hil.fieldbus import eds as eds_mod

log = logging.getLogger("dedc_hil.fieldbus.bringup")  # bring-up's lines, under its name

MS_INDEX = -3  # 10^-3 s: the index drives preset, and the only one some accept
COARSEST, FINEST = 0, -6  # s .. µs: the search for a period that is no whole number of ms
VALUE_MAX = 255  # sub 1 is an UNSIGNED8
INDEX_STEP = "interpolation time index 0x60C2:02"
VALUE_STEP = "interpolation time period 0x60C2:01"


def value_at(period_s: float, index: int) -> int | None:
    """The 0x60C2:01 that gives ``period_s`` at ``index``, or None where it is no whole
    number in 1..255."""
    value = period_s * 10.0**-index
    whole = round(value)
    if abs(value - whole) < 1e-6 * max(1.0, value) and 1 <= whole <= VALUE_MAX:
        return whole
    return None


def interpolation_time(period_s: float, index: int | None = None) -> tuple[int, int]:
    """0x60C2's (time period value, time index) for a cycle: period = value x 10^index s.

    With ``index`` given (the index a drive holds, or one it fixes), the value at that index.
    Without: ms (index -3) where the period is a whole 1..255 ms, since drives that accept
    only one index accept that one; else the coarsest index from 0 (s) down to -6 (µs) that
    gives a whole value up to 255. ValueError where there is none."""
    if index is not None:
        order: tuple[int, ...] = (index,)
    else:
        order = (MS_INDEX, *range(COARSEST, FINEST - 1, -1))
    for i in order:
        value = value_at(period_s, i)
        if value is not None:
            return value, i
    at = "" if index is None else f" at index {index}"
    raise ValueError(f"{period_s} s is no 0x60C2 time period{at} (1..255 x 10^0..10^-6 s)")


class SdoAccess(Protocol):
    """What the step needs of `Bringup`: its SDO read and write, each naming its step."""

    def read(self, node_id: int, index: int, sub: int, step: str) -> int: ...
    def write(self, node_id: int, index: int, sub: int, value: int, step: str) -> None: ...


def write_cycle(
    sdo: SdoAccess,
    n: int,
    od: ObjectDictionary,
    period_s: float,
    given_index: int | None = None,
) -> None:
    """Write the cycle ``period_s`` to drive ``n``'s 0x60C2.

    The index is read first (or given: a profile's startup SDOs wrote it): where the cycle is
    a whole 1..255 at the index the drive holds, that index stays, so a drive that refuses
    any other is never asked for one. Where it is not, and the EDS makes sub 2 writable, a
    new pair (`interpolation_time`: ms first). Sub 1 is written first, then sub 2 (with its
    own value where it stays) wherever the EDS makes it writable and the startup SDOs did not
    give it: the EDS cannot say whether a drive takes the new period at the value or only
    with the index (AKD: both must be written), and CiA 402 defines the period as the pair,
    so both go; a drive accepts the index it holds. A read-only sub 2 (Elmo: -3) is never
    written: the value is given in it, or nothing is written (with a warning) where the
    cycle is no whole value in it. An EDS that lists no index counts the value in a unit of
    its own: nothing is written."""
    gap = eds_mod.interpolation_time_gap(od)
    if gap is not None:
        unit = ", so the unit of 0x60C2:01 is the drive's own" if gap == 2 else ""
        log.warning(
            "drive node %d: 0x60C2 not written: its EDS has no %s%s; "
            "give the cycle in startup_sdo",
            n,
            eds_mod.INTERPOLATION_SUBS[gap],
            unit,
        )
        return
    writable = given_index is None and eds_mod.variable(od, 0x60C2, 2).writable
    held = given_index if given_index is not None else sdo.read(n, 0x60C2, 2, INDEX_STEP)
    try:
        value, index = interpolation_time(period_s, held)
    except ValueError as exc:
        if not writable:
            log.warning("drive node %d: 0x60C2 not written: %s", n, exc)
            return
        try:
            value, index = interpolation_time(period_s)
        except ValueError as exc:
            log.warning("drive node %d: 0x60C2 not written: %s", n, exc)
            return
    sdo.write(n, 0x60C2, 1, value, VALUE_STEP)
    if writable:
        sdo.write(n, 0x60C2, 2, index, INDEX_STEP)
