"""What the reader returns: the series topics as columns, events, CAN frames, a whole log."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from dedc_hil.recorder import schemas
from dedc_hil.recorder.json_columns import decode_payloads
from dedc_hil.recorder.mcap_walk import FileStatus
from dedc_hil.recorder.schemas import LogLevel
from dedc_hil.recorder.wire import CYCLE_WIRE, TRUTH_WIRE, Field, columns_from_objects, known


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
        cols = columns_from_objects(CYCLE_WIRE, msgs)
        return cls(log_time_ns=np.asarray(log_time_ns, dtype=np.int64), **cols)

    @classmethod
    def from_payloads(
        cls, payloads: list[bytes], log_time_ns: list[int], fields: Iterable[str] | None = None
    ) -> Cycles:
        """Columns straight from the JSON bytes of /cycle messages (the fast path).

        With `fields`, only those columns are decoded and the others are None.
        """
        wanted = None if fields is None else known(CYCLE_WIRE, fields)
        cols = decode_payloads(CYCLE_WIRE, payloads, wanted)
        return cls(log_time_ns=np.asarray(log_time_ns, dtype=np.int64), **cols)

    @classmethod
    def concatenate(cls, parts: list[Cycles]) -> Cycles:
        return _concatenate(cls, parts, CYCLE_WIRE)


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
        cols = columns_from_objects(TRUTH_WIRE, msgs)
        return cls(log_time_ns=np.asarray(log_time_ns, dtype=np.int64), **cols)

    @classmethod
    def from_payloads(
        cls, payloads: list[bytes], log_time_ns: list[int], fields: Iterable[str] | None = None
    ) -> Truth:
        wanted = None if fields is None else known(TRUTH_WIRE, fields)
        cols = decode_payloads(TRUTH_WIRE, payloads, wanted)
        return cls(log_time_ns=np.asarray(log_time_ns, dtype=np.int64), **cols)

    @classmethod
    def concatenate(cls, parts: list[Truth]) -> Truth:
        return _concatenate(cls, parts, TRUTH_WIRE)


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
    bus: str | None = None  # the channel, in the log of a daemon with several buses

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


def _concatenate(cls: Any, parts: list[Any], wire: tuple[Field, ...]) -> Any:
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


def event_from_json(log_time_ns: int, obj: dict[str, Any]) -> LogEvent:
    return LogEvent(
        log_time_ns=log_time_ns,
        level=LogLevel(obj["level"]),
        message=obj["message"],
        name=obj["name"],
        file=obj["file"],
        line=obj["line"],
    )


def can_frame_from_json(log_time_ns: int, obj: dict[str, Any]) -> CanFrame:
    return CanFrame(
        log_time_ns=log_time_ns,
        t_s=obj["t"],
        can_id=obj["id"],
        data=bytes.fromhex(obj["data"]),
        ext=obj["ext"],
        direction=obj["dir"],
        error=obj["error"],
        bus=obj.get("bus"),
    )
