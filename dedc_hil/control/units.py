"""What crosses the bus, in the core's terms: encoder counts and per-mille current.

These conversions live in the core (not in fieldbus) because the controller must command
exactly the current the drive will apply: the drive computes ``i = n * I_rated / 1000`` and
the sub-model of the DE has to see that same float, bit for bit.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

TWO_PI = 2.0 * np.pi
# The integer ranges of the bus's fields (0x6064 i32, 0x6071/0x6077 i16); fieldbus uses these.
I32_SPAN = 1 << 32
I32_MIN, I32_MAX = -(1 << 31), (1 << 31) - 1
I16_MIN, I16_MAX = -(1 << 15), (1 << 15) - 1


def wrap_i32(counts: np.ndarray) -> np.ndarray:
    """Wrap integer counts to the signed 32-bit range, as a drive's position register does:
    ``(c - I32_MIN) % I32_SPAN + I32_MIN``, as int64. A cast to int32 keeps the low 32 bits,
    which is that residue (numpy's integer casts wrap), at a fifth of the cost of the three
    int64 operations (the emulator wraps every sample)."""
    wrapped = np.asarray(counts, dtype=np.int64).astype(np.int32).astype(np.int64)
    return wrapped if wrapped.ndim else wrapped[()]  # a scalar stays a scalar, as before


def rad_to_counts(y_rad: np.ndarray, counts_per_rev: np.ndarray) -> np.ndarray:
    """Encoder reading (nearest count), wrapped to int32."""
    return wrap_i32(np.rint(np.asarray(y_rad) * (np.asarray(counts_per_rev) / TWO_PI)))


def counts_to_rad(counts: np.ndarray, counts_per_rev: np.ndarray) -> np.ndarray:
    return np.asarray(counts, dtype=np.float64) * (TWO_PI / np.asarray(counts_per_rev))


def current_to_per_mille(i_A: np.ndarray, rated_current_A: np.ndarray) -> np.ndarray:
    """Target torque 0x6071 in 0.1 % of rated, as int64 (caller checks the int16 range)."""
    return np.rint(np.asarray(i_A) * 1000.0 / np.asarray(rated_current_A)).astype(np.int64)


def per_mille_to_current(n: np.ndarray, rated_current_A: np.ndarray) -> np.ndarray:
    """The current a drive applies for target torque n: ``n * I_rated / 1000``."""
    return np.asarray(n, dtype=np.float64) * np.asarray(rated_current_A) / 1000.0


class Unwrapped(NamedTuple):
    """Multi-turn position from 32-bit wrapping counts, as a value: the last raw reading and
    the total since the first one."""

    raw: np.ndarray
    total: np.ndarray


def unwrap(prev: Unwrapped | None, raw_counts: np.ndarray) -> Unwrapped:
    """The position after reading ``raw_counts``; it starts at the first reading."""
    raw = np.asarray(raw_counts, dtype=np.int64)
    if prev is None:
        return Unwrapped(raw, raw.copy())
    return Unwrapped(raw, prev.total + wrap_i32(raw - prev.raw))


def unwrap_ints(prev: Unwrapped | None, raw: tuple[int, ...]) -> Unwrapped:
    """`unwrap` of one run's few links on Python ints (``raw`` a tuple, total a list): numpy's
    per-call cost is most of a cycle's conversion for three values, and the arithmetic is the
    same."""
    if prev is None:
        return Unwrapped(raw, list(raw))
    pairs = zip(prev.total, raw, prev.raw, strict=True)
    # `wrap_i32`'s expression written out: a call per link costs as much as the arithmetic
    return Unwrapped(raw, [t + ((r - q - I32_MIN) % I32_SPAN + I32_MIN) for t, r, q in pairs])


def per_link(counts_per_rev, n_links: int) -> tuple:
    """Counts per revolution as one Python number per link, from a tuple (as it is), an
    array (per link, or one for all, as numpy would broadcast it) or a number."""
    if type(counts_per_rev) is tuple:
        return counts_per_rev
    values = np.asarray(counts_per_rev).tolist()
    return tuple(values) if isinstance(values, list) else (values,) * n_links


def counts_to_rad_floats(counts, counts_per_rev: tuple) -> list[float]:
    """`counts_to_rad` on Python numbers, bit for bit (the same IEEE quotient and product);
    ``counts_per_rev`` per link (`per_link`)."""
    return [c * (TWO_PI / k) for c, k in zip(counts, counts_per_rev, strict=True)]


class PositionUnwrapper:
    """`unwrap` with its state kept (for the tools and tests that read counts one by one)."""

    def __init__(self, n_links: int):
        self._state: Unwrapped | None = None

    def update(self, raw_counts: np.ndarray) -> np.ndarray:
        self._state = unwrap(self._state, raw_counts)
        return self._state.total.copy()
