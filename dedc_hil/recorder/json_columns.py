"""JSON payloads to numbers without parsing JSON objects: the reader's fast path.

The writer emits every /cycle and /sim/truth payload with its keys in schema order, so a
few thousand payloads joined by newlines are a table of numbers between fixed keys.
Booleans become 1/0 and exponents keep their 'e' (numpy, on the bytes), keys, quotes and
brackets are deleted (`bytes.translate`), and `np.loadtxt` parses only the columns asked
for (it rounds like Python's float(), so values are bit-identical). Every row is checked to
have the expected number of values, and the first, middle and last messages are compared
with `json.loads`; payloads of any other shape or writer take the plain path
(`wire.columns_from_objects`).
"""

from __future__ import annotations

import io
import json
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from dedc_hil.recorder.wire import (
    CYCLE_WIRE,
    TRUTH_WIRE,
    Field,
    columns_from_objects,
    decode_list,
)

# Deleted before parsing: key letters and '_', quotes, brackets, braces, colons. By then
# every 'e' of a number is an 'E' and every boolean a digit.
_NON_NUMERIC = b'abcdefghijklmnopqrstuvwxyz_"{}[]:'
_E, _U, _S, _COMMA, _NEWLINE, _CLOSE, _MINUS, _PLUS = (ord(c) for c in "eus,\n]-+")
_ONE, _ZERO, _BIG_E = (ord(c) for c in "10E")
_KEY_NEXT = np.frombuffer(b'abcdefghijklmnopqrstuvwxyz_"', np.uint8)  # an 'e' inside a key


@dataclass(frozen=True)
class _Text:
    """A joined text as bytes, and where its lowercase 'e's are with the bytes around them."""

    data: bytes
    src: np.ndarray
    at: np.ndarray
    before: np.ndarray
    after: np.ndarray

    @classmethod
    def of(cls, data: bytes) -> _Text:
        src = np.frombuffer(data, np.uint8)
        at = np.flatnonzero(src[:-1] == _E)
        at = at[at > 0]  # a text starting with 'e' is not JSON; the checks below reject it
        return cls(data, src, at, src[at - 1], src[at + 1])


def _key_signatures(wire: tuple[Field, ...]) -> dict[str, tuple[int, int]]:
    """For each optional key, an (byte before, byte after) pair around one of its 'e's that
    no other key, boolean or exponent has: counting those pairs among the 'e's the decoder
    finds anyway tells which messages carry the key, without one more pass per key."""

    def pairs(name: str) -> list[tuple[int, int]]:
        quoted = b'"%s":' % name.encode()
        return [(quoted[i - 1], quoted[i + 1]) for i, ch in enumerate(quoted) if ch == _E]

    out = {}
    for f in wire:
        if f.required:
            continue
        others = {p for g in wire if g is not f for p in pairs(g.name)}
        mine = pairs(f.name)
        for pair in mine:
            ambiguous = pair[1] in b",]-+" or pair in others or mine.count(pair) > 1
            if not ambiguous:
                out[f.name] = pair
                break
    return out


_SIGNATURES = {
    id(CYCLE_WIRE): _key_signatures(CYCLE_WIRE),
    id(TRUTH_WIRE): _key_signatures(TRUTH_WIRE),
}


def _key_positions(wire: tuple[Field, ...], text: _Text, name: str) -> np.ndarray:
    """Byte offsets in the text of each occurrence of the key `name` (one 'e' of it)."""
    pair = _SIGNATURES[id(wire)].get(name)
    if pair is None:
        return np.asarray(_find_all(text.data, b'"%s":' % name.encode()), dtype=np.int64)
    return text.at[(text.before == pair[0]) & (text.after == pair[1])]


def decode_payloads(
    wire: tuple[Field, ...], payloads: list[bytes], wanted: frozenset[str] | None = None
) -> dict[str, Any]:
    """Columns of a batch of payloads (None for fields not `wanted`); fast where it applies."""
    n = len(payloads)
    names = frozenset(f.name for f in wire) if wanted is None else wanted
    if n == 0:
        return _select(columns_from_objects(wire, []), names)
    text = _Text.of(b"\n".join(payloads))
    optional = [f.name for f in wire if not f.required]
    positions = {name: _key_positions(wire, text, name) for name in optional}
    mixed = [name for name, at in positions.items() if 0 < at.size < n]
    always = {name for name, at in positions.items() if at.size == n}
    if not mixed:
        cols = _fast_group(wire, frozenset(always), names, text, payloads)
        if cols is None:
            cols = _select(columns_from_objects(wire, decode_list(payloads)), names)
        return cols
    # Optional fields in some messages only (a TPDO held now and then): decode each shape
    # on its own and scatter the rows back, filling what a message did not carry. Which
    # message holds a key comes from where the key is in the joined text.
    starts = np.cumsum([0] + [len(p) + 1 for p in payloads[:-1]])
    shape_bits = np.zeros(n, dtype=np.int64)
    for bit, name in enumerate(mixed):
        rows = np.searchsorted(starts, positions[name], side="right") - 1
        shape_bits[rows] |= 1 << bit
    parts = []
    for code in np.unique(shape_bits).tolist():
        indices = np.flatnonzero(shape_bits == code)
        group = [payloads[i] for i in indices.tolist()]
        present = frozenset(always | {name for b, name in enumerate(mixed) if code >> b & 1})
        cols = _fast_group(wire, present, names, _Text.of(b"\n".join(group)), group)
        if cols is None:
            cols = _select(columns_from_objects(wire, decode_list(group)), names)
        parts.append((indices, cols))
    return _scatter(wire, parts, n)


def _find_all(text: bytes, key: bytes) -> list[int]:
    found, at = [], text.find(key)
    while at >= 0:
        found.append(at)
        at = text.find(key, at + 1)
    return found


def _select(cols: dict[str, Any], names: frozenset[str]) -> dict[str, Any]:
    return {name: (value if name in names else None) for name, value in cols.items()}


def _scatter(
    wire: tuple[Field, ...], parts: list[tuple[np.ndarray, dict[str, Any]]], n: int
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in wire:
        pieces = [(idx, cols[f.name]) for idx, cols in parts]
        like = next((a for _, a in pieces if a is not None), None)
        if like is None:
            out[f.name] = None
            continue
        shape = (n, *like.shape[1:])
        # Required fields are in every group, so every row gets written.
        column = np.empty(shape, like.dtype) if f.required else np.full(shape, f.fill, like.dtype)
        for idx, a in pieces:
            if a is not None:
                column[idx] = a
        out[f.name] = column
    return out


def _numbers_only(text: _Text) -> bytes | None:
    """The JSON text with only numbers, commas and newlines left; None if that is unsafe.

    Every lowercase 'e' is classified by the byte after it: a key letter (dropped), ',' or ']'
    after the 'e' of true/false (the word becomes 1 or 0), or '-'/'+' of an exponent (kept as
    'E'). Anything else, an exponent without a sign (not Python's repr) or a word such as
    null, would be mangled by the deletion, so the caller takes the json path instead.
    """
    after = text.after
    bool_end = (after == _COMMA) | (after == _CLOSE)
    exponent = (after == _MINUS) | (after == _PLUS)
    in_key = np.isin(after, _KEY_NEXT)
    if not (bool_end | exponent | in_key).all() or text.src[0] == _E:
        return None
    ends = text.at[bool_end]
    before = text.before[bool_end]
    is_true = before == _U
    if not (is_true | (before == _S)).all():
        return None
    out = text.src.copy()
    out[ends] = np.where(is_true, _ONE, _ZERO)
    out[text.at[exponent]] = _BIG_E
    return out.tobytes().translate(None, _NON_NUMERIC)


def _fast_group(
    wire: tuple[Field, ...],
    present: frozenset[str],
    names: frozenset[str],
    joined: _Text,
    payloads: list[bytes],
) -> dict[str, Any] | None:
    """Parse payloads that all carry the same fields, one message per line of `joined`.

    Only the columns of `names` are converted (np.loadtxt's usecols), which is most of the
    cost. None if anything is not as expected.
    """
    layout = [f for f in wire if f.required or f.name in present]
    try:
        first = json.loads(payloads[0])
        n_links = len(first["q"])
    except (ValueError, KeyError, TypeError):
        return None
    if n_links == 0 or list(first) != [f.name for f in layout]:
        return None
    numbers = _numbers_only(joined)
    if numbers is None:
        return None
    usecols: list[int] = []
    spans: dict[str, tuple[int, int]] = {}
    at = 0
    for f in layout:
        k = n_links if f.per_link else 1
        if f.name in names:
            spans[f.name] = (len(usecols), k)
            usecols.extend(range(at, at + k))
        at += k
    width = at
    if not usecols:
        return {f.name: None for f in wire}
    n = len(payloads)
    # Every row must have exactly `width` values: loadtxt with usecols does not check the
    # columns it skips, and a short list in one message would shift the rest of its row.
    text = np.frombuffer(numbers, np.uint8)
    separators = np.flatnonzero((text == _COMMA) | (text == _NEWLINE))
    if (
        separators.size != n * width - 1
        or not (text[separators[width - 1 :: width]] == _NEWLINE).all()
    ):
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            rows = np.loadtxt(
                io.BytesIO(numbers),
                delimiter=",",
                dtype=np.float64,
                usecols=usecols,
                ndmin=2,
                comments=None,
            )
    except (ValueError, UserWarning):
        return None
    if rows.shape != (n, len(usecols)):
        return None
    cols: dict[str, Any] = {f.name: None for f in wire}
    for f in layout:
        if f.name not in spans:
            continue
        first_col, k = spans[f.name]
        block = rows[:, first_col : first_col + k] if f.per_link else rows[:, first_col]
        if f.dtype is np.bool_:
            cols[f.name] = block != 0.0
        elif f.dtype is np.int64:
            cols[f.name] = block.astype(np.int64)
        else:
            cols[f.name] = np.ascontiguousarray(block)
    # Spot checks against json.loads: the first, a middle and the last message.
    checked = [f for f in layout if f.name in spans]
    for index in sorted({0, n // 2, n - 1}):
        if not _row_matches(checked, cols, index, json.loads(payloads[index]), layout):
            return None
    return cols


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _is_int(x: Any) -> bool:
    return type(x) is int


def _is_bool(x: Any) -> bool:
    return type(x) is bool


# What json.loads must have produced for a value the fast path parsed as a number.
_TYPE_CHECKS = {np.float64: _is_number, np.int64: _is_int, np.bool_: _is_bool}


def _row_matches(
    checked: list[Field],
    cols: dict[str, Any],
    index: int,
    obj: dict[str, Any],
    layout: list[Field],
) -> bool:
    if list(obj) != [f.name for f in layout]:
        return False
    for f in checked:
        value = obj[f.name]
        items = value if f.per_link else [value]
        if not isinstance(items, list):
            return False
        if not all(map(_TYPE_CHECKS[f.dtype], items)):
            return False
        got = cols[f.name][index]
        want = np.asarray(value, dtype=f.dtype)
        if got.shape != want.shape:
            return False
        if f.dtype is np.float64:
            if not np.array_equal(got.view(np.int64), want.view(np.int64)):
                return False
        elif not np.array_equal(got, want):
            return False
    return True
