"""Read dedc-hil MCAP logs into numpy arrays, fast, including logs cut off by a crash.

Reading is one front-to-back pass per file that never needs the summary or the footer. A
record is used only once all of its bytes are there (and a chunk only once it decompresses
and its CRC matches), so a file cut anywhere yields every message of every complete chunk,
in order, and nothing half-parsed; `FileStatus` says whether the file ended with its footer,
how far it was readable and why reading stopped. Damage inside a file (a scribbled chunk)
ends the reading of that file there; nothing after it is resynchronised. Chunk CRCs are
checked; the data-section CRC in DataEnd is not (a second CRC pass over every byte, for
nothing the chunk CRCs and the record lengths do not already catch).

Speed (one hour at 1 kHz is 3.6 M cycles): records are walked with `struct` (mcap's
`StreamReader` spends ~4 us per message building record objects), and a chunk's messages
are located by the MessageIndex records after it, when those provably tile the chunk, so a
topic nobody asked for (a run's /can) costs nothing but decompression. /cycle and
/sim/truth payloads are not parsed as JSON objects: the writer emits every payload with its
keys in schema order, so a few thousand payloads joined by newlines are a table of numbers
between fixed keys. Booleans become 1/0 and exponents keep their 'e' (numpy, on the bytes),
keys, quotes and brackets are deleted (`bytes.translate`), and `np.loadtxt` parses only the
columns asked for (it rounds like Python's float(), so values are bit-identical). Every row
is checked to have the expected number of values, and the first, middle and last messages
are compared with `json.loads`; payloads of any other shape or writer take the plain
`json.loads` path. `LogScan(workers=N)` decodes in N processes. `tools/bench/inspect_log.py`
measures the result.

`read_log` loads everything; `iter_cycles` yields `/cycle` in fixed-size batches in bounded
memory; `LogScan` is the single pass both are built on, for callers (inspect, export) that
want several topics at once without holding them.
"""

from __future__ import annotations

import glob
import io
import json
import os
import re
import struct
import warnings
import zlib
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Channel, Metadata, Schema

from dedc_hil.recorder import schemas
from dedc_hil.recorder.schemas import CAN, CYCLE, EVENTS, TRUTH, LogLevel

PathSpec = str | os.PathLike[str] | Iterable[str | os.PathLike[str]]
DEFAULT_BATCH = 65536
ALL_TOPICS = frozenset(spec.topic for spec in schemas.CHANNELS)
_ROTATED = re.compile(r"^(?P<stem>.*)_(?P<index>\d{4,})\.mcap$")

MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX, _OP_METADATA = 0x07, 0x0C
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, body length
_MESSAGE_HEAD = struct.Struct("<HIQ")  # channel id, sequence, log time (publish time follows)
_MESSAGE_HEAD_SIZE = 22
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression len


# -- results ------------------------------------------------------------------------------------


@dataclass
class FileStatus:
    path: Path
    complete: bool = False  # footer and closing magic read
    messages: int = 0  # messages of the requested topics
    error: str | None = None  # why reading stopped early, if it did
    size_bytes: int = 0
    good_bytes: int = 0  # end of the last record that was whole (and used)
    chunks: int = 0  # chunks read whole
    topic_counts: dict[str, int] = field(default_factory=dict)  # every topic, read or not


@dataclass
class Cycles:
    """/cycle as columns: scalars have shape (n,), per-link fields (n, n_links).

    `late_us`/`exec_us` (NaN where absent) and `missed` (False where absent) are None when
    no message in the batch carried them.
    """

    seq: np.ndarray
    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    q_ref: np.ndarray
    dq_ref: np.ndarray
    u_pd: np.ndarray
    u_cons: np.ndarray
    u_outer: np.ndarray
    d_hat: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    log_time_ns: np.ndarray
    late_us: np.ndarray | None = None
    exec_us: np.ndarray | None = None
    missed: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.log_time_ns.shape[0])  # always decoded, whatever `fields` asked

    @property
    def n_links(self) -> int:
        return _n_links(self, schemas.CYCLE_LINK_FLOAT_FIELDS + schemas.CYCLE_LINK_BOOL_FIELDS)

    @classmethod
    def from_messages(cls, msgs: list[dict[str, Any]], log_time_ns: list[int]) -> Cycles:
        cols = _columns_from_objects(_CYCLE_WIRE, msgs)
        return cls(log_time_ns=np.asarray(log_time_ns, dtype=np.int64), **cols)

    @classmethod
    def from_payloads(
        cls, payloads: list[bytes], log_time_ns: list[int], fields: Iterable[str] | None = None
    ) -> Cycles:
        """Columns straight from the JSON bytes of /cycle messages (the fast path).

        With `fields`, only those columns are decoded and the others are None.
        """
        wanted = None if fields is None else _known(_CYCLE_WIRE, fields)
        cols = _decode_payloads(_CYCLE_WIRE, payloads, wanted)
        return cls(log_time_ns=np.asarray(log_time_ns, dtype=np.int64), **cols)

    @classmethod
    def concatenate(cls, parts: list[Cycles]) -> Cycles:
        return _concatenate(cls, parts, _CYCLE_WIRE)


@dataclass
class Truth:
    """/sim/truth as columns; `seq` is None if the emulator did not send it (-1 where absent)."""

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    i: np.ndarray
    d_in: np.ndarray
    d_out: np.ndarray
    log_time_ns: np.ndarray
    seq: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.log_time_ns.shape[0])

    @property
    def n_links(self) -> int:
        return _n_links(self, schemas.TRUTH_LINK_FLOAT_FIELDS)

    @classmethod
    def from_messages(cls, msgs: list[dict[str, Any]], log_time_ns: list[int]) -> Truth:
        cols = _columns_from_objects(_TRUTH_WIRE, msgs)
        return cls(log_time_ns=np.asarray(log_time_ns, dtype=np.int64), **cols)

    @classmethod
    def from_payloads(
        cls, payloads: list[bytes], log_time_ns: list[int], fields: Iterable[str] | None = None
    ) -> Truth:
        wanted = None if fields is None else _known(_TRUTH_WIRE, fields)
        cols = _decode_payloads(_TRUTH_WIRE, payloads, wanted)
        return cls(log_time_ns=np.asarray(log_time_ns, dtype=np.int64), **cols)

    @classmethod
    def concatenate(cls, parts: list[Truth]) -> Truth:
        return _concatenate(cls, parts, _TRUTH_WIRE)


def _n_links(columns: Any, names: tuple[str, ...]) -> int:
    for name in names:
        a = getattr(columns, name)
        if a is not None:
            return int(a.shape[1])
    raise ValueError("no per-link column was decoded")


@dataclass(frozen=True)
class LogEvent:
    log_time_ns: int
    level: LogLevel
    message: str
    name: str
    file: str
    line: int


@dataclass(frozen=True)
class CanFrame:
    log_time_ns: int
    t_s: float
    can_id: int
    data: bytes
    ext: bool
    direction: str
    error: bool

    @property
    def dlc(self) -> int:
        return len(self.data)


@dataclass
class LogData:
    metadata: dict[str, str]
    cycles: Cycles
    truth: Truth
    events: list[LogEvent]
    can: list[CanFrame]
    files: list[FileStatus] = field(default_factory=list)

    @property
    def truncated(self) -> bool:
        """True if any file ended before its footer (a crash, or still being written)."""
        return any(not status.complete for status in self.files)

    @property
    def recovered_cycles(self) -> int:
        return len(self.cycles)


# -- wire layout of the series topics -------------------------------------------------------------
# Taken from the field lists of `schemas`; the column classes above name the same fields as
# attributes (tests/unit/test_schema_fields.py checks they match).


@dataclass(frozen=True)
class _Field:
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
) -> tuple[_Field, ...]:
    out = []
    for name in order:
        dtype = np.bool_ if name in bool_fields else np.int64 if name in int_fields else np.float64
        is_required = name in required
        fill = None if is_required else _ABSENT[dtype]
        out.append(_Field(name, name in link_fields, dtype, is_required, fill))
    return tuple(out)


_CYCLE_WIRE = _wire(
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
_TRUTH_WIRE = _wire(
    schemas.TRUTH_FIELDS,
    schemas.TRUTH_REQUIRED,
    schemas.TRUTH_LINK_FLOAT_FIELDS,
    (),
    ("seq",),
)


def _known(wire: tuple[_Field, ...], fields: Iterable[str]) -> frozenset[str]:
    names = frozenset(fields)
    unknown = names - {f.name for f in wire}
    if unknown:
        raise ValueError(f"unknown fields {sorted(unknown)}")
    return names


def _columns_from_objects(wire: tuple[_Field, ...], msgs: list[dict[str, Any]]) -> dict[str, Any]:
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


def _key_signatures(wire: tuple[_Field, ...]) -> dict[str, tuple[int, int]]:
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
    id(_CYCLE_WIRE): _key_signatures(_CYCLE_WIRE),
    id(_TRUTH_WIRE): _key_signatures(_TRUTH_WIRE),
}


def _key_positions(wire: tuple[_Field, ...], text: _Text, name: str) -> np.ndarray:
    """Byte offsets in the text of each occurrence of the key `name` (one 'e' of it)."""
    pair = _SIGNATURES[id(wire)].get(name)
    if pair is None:
        return np.asarray(_find_all(text.data, b'"%s":' % name.encode()), dtype=np.int64)
    return text.at[(text.before == pair[0]) & (text.after == pair[1])]


def _decode_payloads(
    wire: tuple[_Field, ...], payloads: list[bytes], wanted: frozenset[str] | None = None
) -> dict[str, Any]:
    """Columns of a batch of payloads (None for fields not `wanted`); fast where it applies."""
    n = len(payloads)
    names = frozenset(f.name for f in wire) if wanted is None else wanted
    if n == 0:
        return _select(_columns_from_objects(wire, []), names)
    text = _Text.of(b"\n".join(payloads))
    optional = [f.name for f in wire if not f.required]
    positions = {name: _key_positions(wire, text, name) for name in optional}
    mixed = [name for name, at in positions.items() if 0 < at.size < n]
    always = {name for name, at in positions.items() if at.size == n}
    if not mixed:
        cols = _fast_group(wire, frozenset(always), names, text, payloads)
        if cols is None:
            cols = _select(_columns_from_objects(wire, _decode_list(payloads)), names)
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
            cols = _select(_columns_from_objects(wire, _decode_list(group)), names)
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
    wire: tuple[_Field, ...], parts: list[tuple[np.ndarray, dict[str, Any]]], n: int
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
    wire: tuple[_Field, ...],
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
    checked: list[_Field],
    cols: dict[str, Any],
    index: int,
    obj: dict[str, Any],
    layout: list[_Field],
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


def _concatenate(cls: Any, parts: list[Any], wire: tuple[_Field, ...]) -> Any:
    fill = {f.name: f.fill for f in wire}
    if not parts:
        return cls.from_messages([], [])
    if len(parts) == 1:
        return parts[0]
    cols: dict[str, Any] = {}
    for f in fields(cls):
        arrays = [getattr(part, f.name) for part in parts]
        if all(a is None for a in arrays):
            cols[f.name] = None
            continue
        if any(a is None for a in arrays):
            # A batch without an optional field: pad it like a message without it.
            like = next(a for a in arrays if a is not None)
            arrays = [
                np.full((len(part), *like.shape[1:]), fill[f.name], dtype=like.dtype)
                if a is None
                else a
                for part, a in zip(parts, arrays, strict=True)
            ]
        arrays = [a for a in arrays if a.shape[0] > 0] or arrays[:1]
        cols[f.name] = np.concatenate(arrays)
    return cls(**cols)


# -- paths ----------------------------------------------------------------------------------------


def _rotation_key(path: Path) -> tuple[str, int]:
    match = _ROTATED.match(path.name)
    if match is None:
        return (path.name, -1)
    return (match["stem"], int(match["index"]))


def resolve_paths(spec: PathSpec) -> list[Path]:
    """A file, a glob, a list of files, or the `<stem>.mcap` a rotating log was named after."""
    if isinstance(spec, str | os.PathLike):
        text = os.fspath(spec)
        if any(ch in text for ch in "*?["):
            paths = [Path(p) for p in glob.glob(text)]
        elif os.path.exists(text):
            paths = [Path(text)]
        else:
            base = Path(text)
            pattern = glob.escape(str(base.with_name(base.stem))) + "_[0-9][0-9][0-9][0-9]*.mcap"
            paths = [Path(p) for p in glob.glob(pattern) if _ROTATED.match(Path(p).name)]
        if not paths:
            raise FileNotFoundError(f"no MCAP log at {text}")
        return sorted(paths, key=_rotation_key)
    return [Path(p) for p in spec]


# -- record walking -------------------------------------------------------------------------------


class _Damaged(Exception):
    """The file cannot be read further; the text says why and where."""


class _Source:
    """A file read front to back in whole records; a cut or a wild length raises _Damaged.

    Checking a record's length against what is left in the file before reading it keeps a
    scribbled length field from allocating gigabytes.
    """

    def __init__(self, path: Path) -> None:
        self._file = open(path, "rb", buffering=1 << 20)
        self.size = os.fstat(self._file.fileno()).st_size
        self.offset = 0

    def read(self, n: int, what: str) -> bytes:
        if n > self.size - self.offset:
            raise _Damaged(
                f"cut off in {what} at byte {self.offset} "
                f"({n} bytes needed, {self.size - self.offset} left)"
            )
        data = self._file.read(n)
        if len(data) != n:
            raise _Damaged(f"short read in {what} at byte {self.offset}")
        self.offset += n
        return data

    def peek(self, n: int) -> bytes:
        """Up to n bytes from here, without consuming them."""
        data = self._file.read(n)
        self._file.seek(self.offset)
        return data

    def close(self) -> None:
        self._file.close()


def _decompress(
    zstd: zstandard.ZstdDecompressor, compression: str, data: bytes, size: int
) -> bytes:
    if compression == "zstd":
        return zstd.decompress(data, max_output_size=size)
    if compression == "":
        return data
    if compression == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise _Damaged("lz4 chunk but the lz4 package is not installed") from None
        return lz4.frame.decompress(data)
    raise _Damaged(f"unsupported chunk compression {compression!r}")


def _record_stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


@dataclass(frozen=True)
class SchemaInfo:
    """A schema record as the file holds it, for checks that do not trust this package."""

    name: str
    encoding: str
    data: bytes


# One yield of the walker: a topic and the log times and payloads of a run of its messages.
MessageRun = tuple[str, list[int], list[bytes]]


class _FileWalk:
    """Yields the messages of one file chunk by chunk, grouped by topic."""

    def __init__(self, scan: LogScan, path: Path, topics: frozenset[str], status: FileStatus):
        self.scan = scan
        self.path = path
        self.topics = topics
        self.status = status
        self.channels: dict[int, str] = {}  # channel id -> topic
        self.schema_by_id: dict[int, SchemaInfo] = {}
        self._zstd = zstandard.ZstdDecompressor()  # one per walk: not safe to share by threads

    def runs(self) -> Iterator[MessageRun]:
        source = _Source(self.path)
        try:
            yield from self._records(source)
        finally:
            source.close()

    def _records(self, source: _Source) -> Iterator[MessageRun]:
        status = self.status
        status.size_bytes = source.size
        head = source.peek(len(MCAP_MAGIC))
        if not MCAP_MAGIC.startswith(head):  # a short file is a cut MCAP only if it fits
            raise InvalidMagic(head)
        # A chunk waits for the MessageIndex records that follow it: with them its messages
        # are found without walking it (see _indexed_runs).
        pending: tuple[bytes, int, list[bytes]] | None = None  # chunk body, start, indexes
        damage: str | None = None
        try:
            source.read(len(MCAP_MAGIC), "the magic")
            status.good_bytes = source.offset
            while True:
                opcode, length = _RECORD_HEAD.unpack(source.read(_RECORD_HEAD.size, "a record"))
                start = source.offset - _RECORD_HEAD.size
                if opcode == 0:
                    # Not a record: typically the zero-filled tail a crash leaves behind.
                    raise _Damaged(f"no record at byte {start} (zero opcode)")
                body = source.read(length, _opcode_name(opcode))
                if opcode == _OP_MESSAGE_INDEX and pending is not None:
                    pending[2].append(body)
                    status.good_bytes = source.offset
                    continue
                if pending is not None:
                    chunk, pending = pending, None
                    try:
                        yield from self._chunk(*chunk)
                    except _Damaged:
                        status.good_bytes = chunk[1]  # readable up to that chunk only
                        raise
                if opcode == _OP_CHUNK:
                    pending = (body, start, [])
                elif opcode == _OP_MESSAGE:
                    yield from self._loose_message(body)
                elif opcode == _OP_CHANNEL:
                    self._channel(Channel.read(_record_stream(body)))
                elif opcode == _OP_SCHEMA:
                    self._schema(Schema.read(_record_stream(body)))
                elif opcode == _OP_METADATA:
                    self._metadata(Metadata.read(_record_stream(body)))
                elif opcode == _OP_FOOTER:
                    status.good_bytes = source.offset
                    closing = source.read(len(MCAP_MAGIC), "the closing magic")
                    if closing != MCAP_MAGIC:
                        raise _Damaged("bad magic after footer")
                    status.good_bytes = source.offset
                    status.complete = True
                    return
                status.good_bytes = source.offset
        except _Damaged as exc:
            damage = str(exc)
        except InvalidMagic:
            raise  # not an MCAP file at all: the caller gave the wrong path
        except (McapError, struct.error, zstandard.ZstdError, ValueError, UnicodeError) as exc:
            # A scribbled record: what its parser raised, and where.
            text = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            damage = f"{text} (record at byte {status.good_bytes})"
        if pending is not None:
            # Cut after a whole chunk: its messages still count (walked, as its indexes may
            # be partial). A fault of the chunk itself is the better explanation.
            body, start, _ = pending
            try:
                yield from self._chunk(body, start, [])
            except _Damaged as exc:
                damage = str(exc)
                status.good_bytes = start
        status.error = damage

    def _chunk(self, body: bytes, start: int, indexes: list[bytes]) -> Iterator[MessageRun]:
        try:
            _, _, size, crc, name_len = _CHUNK_HEAD.unpack_from(body)
            at = _CHUNK_HEAD.size
            compression = body[at : at + name_len].decode()
            at += name_len
            (data_len,) = struct.unpack_from("<Q", body, at)
            at += 8
            if at + data_len > len(body):
                raise _Damaged("chunk data longer than its record")
            data = _decompress(self._zstd, compression, body[at : at + data_len], size)
            if len(data) != size:
                raise _Damaged(f"chunk decompressed to {len(data)} bytes, header says {size}")
            if crc != 0 and zlib.crc32(data) != crc:
                raise _Damaged("chunk CRC does not match")
            # The whole chunk is read before anything is yielded: used entirely or not at all.
            runs = self._indexed_runs(data, indexes) if indexes else None
            if runs is None:
                runs = self._walk_chunk(data)
        except (McapError, struct.error, zstandard.ZstdError, ValueError, UnicodeError) as exc:
            text = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            raise _Damaged(f"{text} (chunk at byte {start})") from None
        except _Damaged as exc:
            raise _Damaged(f"{exc} (chunk at byte {start})") from None
        self.status.chunks += 1
        for topic, (times, payloads) in runs.items():
            self.status.messages += len(payloads)
            yield topic, times, payloads

    def _indexed_runs(
        self, data: bytes, indexes: list[bytes]
    ) -> dict[str, tuple[list[int], list[bytes]]] | None:
        """The chunk's messages located by its MessageIndex records, without a record walk.

        Used only when the indexes provably describe the chunk: every indexed record is a
        Message of the indexed channel, and the records tile the chunk exactly (so it holds
        no Channel or Schema record that a walk would have to see). None otherwise.
        """
        by_channel: list[tuple[int, np.ndarray]] = []
        for index in indexes:
            if len(index) < 6:
                return None
            channel_id, n_bytes = struct.unpack_from("<HI", index)
            if n_bytes % 16 or 6 + n_bytes != len(index) or channel_id not in self.channels:
                return None
            pairs = np.frombuffer(index, dtype="<u8", count=n_bytes // 8, offset=6)
            by_channel.append((channel_id, pairs[1::2].astype(np.int64)))
        if not by_channel:
            return None
        offsets = np.concatenate([o for _, o in by_channel])
        src = np.frombuffer(data, np.uint8)
        if offsets.size == 0 or offsets.min() < 0 or offsets.max() > src.size - 31:
            return None
        head = src[offsets[:, None] + np.arange(_RECORD_HEAD.size + 16)]
        lengths = head[:, 1:9].copy().view("<u8").ravel().astype(np.int64)
        order = np.argsort(offsets, kind="stable")
        ends = offsets[order] + _RECORD_HEAD.size + lengths[order]
        tiled = offsets[order][0] == 0 and ends[-1] == src.size
        if not (tiled and np.array_equal(offsets[order][1:], ends[:-1])):
            return None
        if not (head[:, 0] == _OP_MESSAGE).all():
            return None
        ids = head[:, 9:11].copy().view("<u2").ravel()
        times = head[:, 15:23].copy().view("<u8").ravel()
        at = 0
        for channel_id, chan_offsets in by_channel:
            if not (ids[at : at + chan_offsets.size] == channel_id).all():
                return None
            at += chan_offsets.size
        runs: dict[str, tuple[list[int], list[bytes]]] = {}
        counts = self.status.topic_counts
        at = 0
        for channel_id, chan_offsets in by_channel:
            n = chan_offsets.size
            rows = slice(at, at + n)
            at += n
            topic = self.channels[channel_id]
            counts[topic] = counts.get(topic, 0) + n
            if topic not in self.topics:
                continue
            within = np.argsort(chan_offsets, kind="stable")  # write order
            starts = (chan_offsets + _RECORD_HEAD.size + _MESSAGE_HEAD_SIZE)[within].tolist()
            stops = (chan_offsets + _RECORD_HEAD.size + lengths[rows])[within].tolist()
            run = runs.setdefault(topic, ([], []))
            run[0].extend(times[rows][within].tolist())
            run[1].extend([data[a:b] for a, b in zip(starts, stops, strict=True)])
        return runs

    def _walk_chunk(self, data: bytes) -> dict[str, tuple[list[int], list[bytes]]]:
        wanted: dict[int, tuple[list[int], list[bytes]]] = {}  # channel id -> its run
        runs: dict[str, tuple[list[int], list[bytes]]] = {}
        skipped: dict[int, int] = {}  # channel id -> messages counted, not kept
        channels, topics = self.channels, self.topics
        unpack_head, unpack_msg = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
        pos, end = 0, len(data)
        while pos < end:
            opcode, length = unpack_head(data, pos)
            body = pos + _RECORD_HEAD.size
            pos = body + length
            if pos > end:
                raise _Damaged("record overruns its chunk")
            if opcode == _OP_MESSAGE:
                channel_id, _, log_time = unpack_msg(data, body)
                sink = wanted.get(channel_id)
                if sink is None:
                    if channel_id in skipped:
                        skipped[channel_id] += 1
                        continue
                    topic = channels.get(channel_id)
                    if topic is None:
                        raise McapError(f"message on unknown channel {channel_id}")
                    if topic not in topics:
                        skipped[channel_id] = 1
                        continue
                    sink = wanted[channel_id] = runs.setdefault(topic, ([], []))
                sink[0].append(log_time)
                sink[1].append(data[body + _MESSAGE_HEAD_SIZE : pos])
            elif opcode == _OP_CHANNEL:
                self._channel(Channel.read(_record_stream(data[body:pos])))
            elif opcode == _OP_SCHEMA:
                self._schema(Schema.read(_record_stream(data[body:pos])))
        counts = self.status.topic_counts
        for topic, (_, payloads) in runs.items():
            counts[topic] = counts.get(topic, 0) + len(payloads)
        for channel_id, n in skipped.items():
            topic = channels[channel_id]
            counts[topic] = counts.get(topic, 0) + n
        return runs

    def _loose_message(self, body: bytes) -> Iterator[MessageRun]:
        # Messages outside chunks are legal MCAP; the dedc-hil writer never makes them.
        channel_id, _, log_time = _MESSAGE_HEAD.unpack_from(body)
        topic = self.channels.get(channel_id)
        if topic is None:
            raise McapError(f"message on unknown channel {channel_id}")
        counts = self.status.topic_counts
        counts[topic] = counts.get(topic, 0) + 1
        if topic in self.topics:
            self.status.messages += 1
            yield topic, [log_time], [body[_MESSAGE_HEAD_SIZE:]]

    def _channel(self, channel: Channel) -> None:
        self.channels[channel.id] = channel.topic
        self.scan.message_encodings.setdefault(channel.topic, channel.message_encoding)
        schema = self.schema_by_id.get(channel.schema_id)
        if schema is not None:
            self.scan.schemas.setdefault(channel.topic, schema)

    def _schema(self, schema: Schema) -> None:
        self.schema_by_id[schema.id] = SchemaInfo(schema.name, schema.encoding, schema.data)

    def _metadata(self, record: Metadata) -> None:
        if record.name == schemas.METADATA_NAME and not self.scan.metadata:
            self.scan.metadata.update(record.metadata)


def _opcode_name(opcode: int) -> str:
    names = {
        _OP_HEADER: "the header",
        _OP_FOOTER: "the footer",
        _OP_CHUNK: "a chunk",
        _OP_MESSAGE: "a message",
        _OP_METADATA: "a metadata record",
    }
    return names.get(opcode, f"a record (opcode {opcode:#04x})")


# -- one pass over a log ----------------------------------------------------------------------


# Payloads are decoded a few thousand at a time whatever the batch: the texts then stay in
# the CPU cache (measured 9 us per cycle at 4096 rows, 12 us at 65536).
_DECODE_ROWS = 4096


class _Done:
    """A piece decoded in this process, with the interface of a Future."""

    def __init__(self, value: Any) -> None:
        self._value = value

    def result(self) -> Any:
        return self._value


_SERIES = {"cycles": Cycles, "truth": Truth}


def _decode_piece(kind: str, payloads: list[bytes], times: list[int], fields: Any) -> Any:
    """Worker-process entry point: one piece of one series topic to columns."""
    return _SERIES[kind].from_payloads(payloads, times, fields)


class _Batcher:
    """Collects the payloads of one series topic; yields columns of exactly `batch` rows.

    With a process pool, pieces are decoded in the workers while this process walks on;
    batches are yielded in order, at most `lag` batches behind the walk (bounded memory).
    """

    def __init__(
        self,
        kind: str,
        batch: int,
        fields: Iterable[str] | None,
        pool: Any = None,
        lag: int = 0,
    ) -> None:
        self._kind = kind
        self._cls = _SERIES[kind]
        self._batch = batch
        self._fields = None if fields is None else tuple(fields)
        self._pool = pool
        self._lag = lag
        self._raw: list[bytes] = []
        self._times: list[int] = []
        self._parts: list[Any] = []  # pieces (futures) of the batch being filled
        self._rows = 0
        self._ready: deque[list[Any]] = deque()  # whole batches still decoding

    def add(self, times: list[int], payloads: list[bytes]) -> Iterator[Any]:
        self._raw.extend(payloads)
        self._times.extend(times)
        while True:
            # Never decode across a batch boundary, so a batch is a plain concatenation.
            take = min(_DECODE_ROWS, self._batch - self._rows)
            if len(self._raw) < take:
                return
            self._decode(take)
            if self._rows == self._batch:
                self._close_batch()
                while len(self._ready) > self._lag:
                    yield self._emit(self._ready.popleft())

    def flush(self) -> Iterator[Any]:
        while self._raw:
            self._decode(min(_DECODE_ROWS, self._batch - self._rows, len(self._raw)))
            if self._rows == self._batch:
                self._close_batch()
        if self._parts:
            self._close_batch()
        while self._ready:
            yield self._emit(self._ready.popleft())

    def _decode(self, n: int) -> None:
        raw, times = self._raw[:n], self._times[:n]
        del self._raw[:n], self._times[:n]
        if self._pool is None:
            self._parts.append(_Done(self._cls.from_payloads(raw, times, self._fields)))
        else:
            piece = self._pool.submit(_decode_piece, self._kind, raw, times, self._fields)
            self._parts.append(piece)
        self._rows += n

    def _close_batch(self) -> None:
        self._ready.append(self._parts)
        self._parts, self._rows = [], 0

    def _emit(self, parts: list[Any]) -> Any:
        return self._cls.concatenate([p.result() for p in parts])


def _process_pool(workers: int) -> Any:
    """Worker processes for decoding. forkserver: the workers never inherit this process's
    threads (a caller's, or a live view's) and the locks they might hold."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
    if context.get_start_method() == "forkserver":
        context.set_forkserver_preload([__name__])
    return ProcessPoolExecutor(max_workers=workers, mp_context=context)


def _event(log_time_ns: int, obj: dict[str, Any]) -> LogEvent:
    return LogEvent(
        log_time_ns=log_time_ns,
        level=LogLevel(obj["level"]),
        message=obj["message"],
        name=obj["name"],
        file=obj["file"],
        line=obj["line"],
    )


def _can_frame(log_time_ns: int, obj: dict[str, Any]) -> CanFrame:
    return CanFrame(
        log_time_ns=log_time_ns,
        t_s=obj["t"],
        can_id=obj["id"],
        data=bytes.fromhex(obj["data"]),
        ext=obj["ext"],
        direction=obj["dir"],
        error=obj["error"],
    )


def _decode_list(payloads: list[bytes]) -> list[Any]:
    # One json.loads over the joined run is several times faster than one per message.
    return json.loads(b"[" + b",".join(payloads) + b"]")


class LogScan:
    """One streaming pass over a log or a rotated set, in bounded memory.

    `parts(topics)` yields `(topic, part)`: a `Cycles` or `Truth` batch of at most `batch`
    rows, or a list of `LogEvent` / `CanFrame` (one chunk's worth). While and after it runs,
    `metadata` (the `dedc_hil` record of the first file that has one), `schemas` and
    `message_encodings` (by topic, as the files declare them) and `files` (one `FileStatus`
    per file read so far) fill in. A truncated or damaged file ends its part of the pass
    quietly; only a file that is not MCAP at all raises.
    """

    def __init__(self, paths: PathSpec, *, batch: int = DEFAULT_BATCH, workers: int = 0) -> None:
        if batch <= 0:
            raise ValueError("batch must be positive")
        if workers < 0:
            raise ValueError("workers must be >= 0")
        self.paths = resolve_paths(paths)
        self.batch = batch
        self.workers = workers
        self.metadata: dict[str, str] = {}
        self.schemas: dict[str, SchemaInfo] = {}
        self.message_encodings: dict[str, str] = {}
        self.files: list[FileStatus] = []

    @property
    def truncated(self) -> bool:
        return any(not status.complete for status in self.files)

    def topic_counts(self) -> dict[str, int]:
        """Messages per topic over all files read so far (read or merely counted)."""
        total: dict[str, int] = {}
        for status in self.files:
            for topic, n in status.topic_counts.items():
                total[topic] = total.get(topic, 0) + n
        return total

    def runs(self, topics: Iterable[str] = ALL_TOPICS) -> Iterator[MessageRun]:
        """The raw messages, chunk by chunk: (topic, log times, JSON payloads)."""
        wanted = frozenset(topics)
        for path in self.paths:
            status = FileStatus(path=path)
            self.files.append(status)
            yield from _FileWalk(self, path, wanted, status).runs()

    def parts(
        self,
        topics: Iterable[str] = ALL_TOPICS,
        *,
        cycle_fields: Iterable[str] | None = None,
        truth_fields: Iterable[str] | None = None,
    ) -> Iterator[tuple[str, Any]]:
        """See the class; `cycle_fields` / `truth_fields` decode only those columns (the
        others are None), which is what makes a pass that needs a few columns fast."""
        pool = _process_pool(self.workers) if self.workers else None
        lag = 2 * self.workers  # batches decoding while the walk goes on
        series = {
            CYCLE.topic: _Batcher("cycles", self.batch, cycle_fields, pool, lag),
            TRUTH.topic: _Batcher("truth", self.batch, truth_fields, pool, lag),
        }
        try:
            yield from self._parts(topics, series)
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)

    def _parts(
        self, topics: Iterable[str], series: dict[str, _Batcher]
    ) -> Iterator[tuple[str, Any]]:
        for topic, times, payloads in self.runs(topics):
            if topic in series:
                for part in series[topic].add(times, payloads):
                    yield topic, part
            elif topic == EVENTS.topic:
                objs = _decode_list(payloads)
                yield topic, [_event(t, o) for t, o in zip(times, objs, strict=True)]
            elif topic == CAN.topic:
                objs = _decode_list(payloads)
                yield topic, [_can_frame(t, o) for t, o in zip(times, objs, strict=True)]
        for topic, batcher in series.items():
            for part in batcher.flush():
                yield topic, part


# -- public API ---------------------------------------------------------------------------------


def read_log(paths: PathSpec, *, batch: int = DEFAULT_BATCH) -> LogData:
    """Everything in a log (or rotated set) in one pass; never raises for a truncated file."""
    scan = LogScan(paths, batch=batch)
    parts: dict[str, list[Any]] = {topic: [] for topic in ALL_TOPICS}
    for topic, part in scan.parts(ALL_TOPICS):
        parts[topic].append(part)
    return LogData(
        metadata=scan.metadata,
        cycles=Cycles.concatenate(parts[CYCLE.topic]),
        truth=Truth.concatenate(parts[TRUTH.topic]),
        events=[e for part in parts[EVENTS.topic] for e in part],
        can=[f for part in parts[CAN.topic] for f in part],
        files=scan.files,
    )


def iter_cycles(
    paths: PathSpec,
    *,
    batch: int = DEFAULT_BATCH,
    status: list[FileStatus] | None = None,
    fields: Iterable[str] | None = None,
) -> Iterator[Cycles]:
    """/cycle in batches of `batch` rows (the last may be shorter), in bounded memory.

    Pass a list as `status` to get one FileStatus per file once iteration ends. With
    `fields` (names of /cycle fields) only those columns are decoded; the others are None.
    """
    scan = LogScan(paths, batch=batch)
    try:
        for _, part in scan.parts({CYCLE.topic}, cycle_fields=fields):
            yield part
    finally:
        if status is not None:
            status.extend(scan.files)


def iter_truth(
    paths: PathSpec, *, batch: int = DEFAULT_BATCH, fields: Iterable[str] | None = None
) -> Iterator[Truth]:
    """/sim/truth in batches, like `iter_cycles`."""
    for _, part in LogScan(paths, batch=batch).parts({TRUTH.topic}, truth_fields=fields):
        yield part


def iter_can(paths: PathSpec) -> Iterator[CanFrame]:
    """/can frames in log order, one at a time (a run can hold tens of millions)."""
    for _, part in LogScan(paths).parts({CAN.topic}):
        yield from part


def read_truth(paths: PathSpec) -> Truth:
    return Truth.concatenate(list(iter_truth(paths)))


def read_events(paths: PathSpec) -> list[LogEvent]:
    return [e for _, part in LogScan(paths).parts({EVENTS.topic}) for e in part]


def read_can(paths: PathSpec) -> list[CanFrame]:
    return list(iter_can(paths))


def read_metadata(paths: PathSpec) -> dict[str, str]:
    """The `dedc_hil` metadata record of the first file that has one."""
    scan = LogScan(resolve_paths(paths)[:1])
    # The record precedes the first chunk, so the first message means it is known.
    for _ in scan.runs(ALL_TOPICS):
        break
    return scan.metadata
