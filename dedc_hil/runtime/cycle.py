"""The bus side of one control cycle: SYNC out, TPDO1s in, RPDO1s out (read and write of
ros2_control's read -> update -> write), and the drive bookkeeping between them.

`CyclicIO` knows frames and drives, not control: it hands the daemon a `Sample` per cycle
(statusword, position counts, velocity and torque per drive, which ones are fresh) and takes
back a controlword and a target torque per drive. Each drive's PDOs are decoded and encoded
with its profile's precompiled codecs (`fieldbus.profile.codecs`); a drive is fresh once every
TPDO of its profile arrived in the cycle. Missing TPDOs are held here, counted per drive,
and reported; EMCYs and heartbeats seen on the way are queued as `DriveEvent`s.

The frames are read with `FieldBus.pump`, routed by COB-ID to a handler each; the per-cycle
work (each TPDO taken, the SYNC's reset, the Sample, the RPDOs) is compiled for this
configuration by `runtime.frameplan`.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.bus import FieldBus, FrameHandler
from dedc_hil.fieldbus.cia402 import FrameError, NmtState
from dedc_hil.fieldbus.pdo import Codec
from dedc_hil.fieldbus.profile import (
    DEFAULT_PROFILE,
    POSITION,
    RX_KNOWN,
    STATUSWORD,
    TORQUE,
    VELOCITY,
    DriveProfile,
    codecs,
    load_profile,
)
from dedc_hil.runtime.frameplan import compile_plan

# The track's field each object of a TPDO goes to (others are decoded and not kept).
_FIELD = {STATUSWORD: "statusword", POSITION: "counts", TORQUE: "torque", VELOCITY: "velocity"}


def tpdo_ids(node_ids: tuple[int, ...], profiles: tuple[DriveProfile, ...]) -> tuple[int, ...]:
    """The COB-IDs of every TPDO the drives send as their profiles map them."""
    profiles = profiles or (load_profile(DEFAULT_PROFILE),) * len(node_ids)
    return tuple(
        c.cob_id for n, p in zip(node_ids, profiles, strict=True) for c in codecs(p, "tx", n)
    )


_SYNC_ID = cia402.SYNC_ID


@dataclass(frozen=True)
class DriveEvent:
    """Something a drive said outside its TPDO: an EMCY, an NMT state change, a bad frame."""

    node_id: int
    kind: str  # "emcy", "nmt", "bad_frame"
    code: int = 0  # EMCY error code, NMT state
    register: int = 0
    detail: str = ""


@dataclass(slots=True)
class DriveTrack:
    """Per-drive state across cycles: the last good sample, what is missing, the NMT state."""

    node_id: int
    statusword: int | None = None
    counts: int | None = None
    torque: int = 0
    velocity: int = 0  # 0x606C, counts/s, where the profile maps it
    fresh: bool = False
    got: int = 0  # bit per TPDO of the profile received in this cycle
    all_tpdos: int = 1
    missed_run: int = 0  # consecutive cycles without a TPDO
    missed_total: int = 0
    stale_tpdo: int = 0  # TPDOs that arrived after their cycle was over
    duplicates: int = 0
    nmt_state: int | None = None
    last_heartbeat_s: float | None = None
    emcy_total: int = 0


class Sample(NamedTuple):
    """What the drives reported for one cycle (held values where ``fresh`` is False).

    A NamedTuple, not a frozen dataclass: one is built every cycle, and a frozen dataclass's
    __init__ costs several times a tuple's. The numbers are Python ints, as the frames gave
    them: the core takes them so (`stepper.step_counts`), and an array of three costs more
    than the tuple (issue 14)."""

    statusword: tuple[int | None, ...]
    counts: tuple[int, ...] | None  # None until every drive reported once
    torque: tuple[int, ...]
    fresh: tuple[bool, ...]
    velocity: tuple[int, ...] | None = None  # counts/s, where the profiles map 0x606C

    @property
    def complete(self) -> bool:
        return all(self.fresh)


@dataclass
class CyclicIO:
    bus: FieldBus
    node_ids: tuple[int, ...]
    clock: Callable[[], float] = time.monotonic
    profiles: tuple[DriveProfile, ...] = ()  # per node; () = the default profile for all
    tracks: list[DriveTrack] = field(init=False)
    events: list[DriveEvent] = field(init=False, default_factory=list)
    syncs_sent: int = 0
    syncs_seen: int = 0  # SYNC frames received (kernel-timed SYNC)
    sync_time_ns: int | None = None  # kernel receive time of the last SYNC received

    def __post_init__(self) -> None:
        self.tracks = [DriveTrack(n) for n in self.node_ids]
        self._column = {n: j for j, n in enumerate(self.node_ids)}
        profiles = self.profiles or (load_profile(DEFAULT_PROFILE),) * len(self.node_ids)
        # COB-ID -> (column, bit, codec, (value's place in the frame, the track's field) kept)
        self._tpdo: dict[int, tuple[int, int, Codec, tuple[tuple[int, str], ...]]] = {}
        # per drive: each RPDO's codec and where its objects are in (controlword, torque)
        self._rpdo: list[tuple[tuple[Codec, tuple[int, ...]], ...]] = []
        self.velocity_measured = any(p.velocity_measured for p in profiles)
        for j, (n, prof) in enumerate(zip(self.node_ids, profiles, strict=True)):
            tx = codecs(prof, "tx", n)
            for bit, codec in enumerate(tx):
                kept = tuple((i, _FIELD[k]) for i, k in enumerate(codec.keys) if k in _FIELD)
                self._tpdo[codec.cob_id] = (j, 1 << bit, codec, kept)
            self.tracks[j].all_tpdos = (1 << len(tx)) - 1
            rx = codecs(prof, "rx", n)
            self._rpdo.append(tuple((c, tuple(RX_KNOWN.index(k) for k in c.keys)) for c in rx))
        self._in_cycle = False
        self._all = (True,) * len(self.tracks)
        self._want = self._all  # the drives collect() waits for
        self._n_want = len(self.tracks)
        self._outstanding = 0
        self._stop_at_sync = False  # wait_sync: the SYNC ends the pump
        self._plan = plan = compile_plan(self, Sample)
        self._start_cycle = plan.start_cycle
        # sync() -> bool: the SYNC opens the cycle and goes out (whether it went out).
        self.sync = plan.sync
        # collect(deadline_s, wait_for=None) -> Sample: the TPDOs of this cycle until all (of
        # ``wait_for``) are in or the deadline passes; begin_collect, take, end_collect in one.
        self.collect = plan.collect
        self.end_collect = plan.end_collect
        self._command = plan.command
        # COB-ID -> handler of every frame the cycle reads (FieldBus.pump); SDO responses and
        # anything else of our drives: nothing to do in the cycle. Where ids collide, the SYNC
        # comes first, then a TPDO, then an EMCY or heartbeat.
        handlers: dict[int, FrameHandler] = {}
        for j, n in enumerate(self.node_ids):
            handlers[cia402.heartbeat_id(n)] = functools.partial(self._on_heartbeat, j)
            handlers[cia402.emcy_id(n)] = functools.partial(self._on_emcy, j)
        handlers.update(plan.tpdo)
        handlers[_SYNC_ID] = self._on_sync
        self._handlers = handlers

    # read

    def drain(self) -> None:
        """Before a SYNC: whatever is waiting belongs to no cycle (late TPDOs, EMCYs, HBs)."""
        self._in_cycle = False
        self.bus.pump(self._handlers, None)

    # sync() is the frame plan's (above)

    def wait_sync(self, deadline_s: float) -> int | None:
        """Kernel-timed SYNC (the bus receives the SYNC frames a BCM task sends): read until a
        SYNC starts a cycle, frames before it belong to no cycle. Returns the SYNC's kernel
        receive time (CLOCK_REALTIME, ns), None if none came by the deadline (monotonic s)."""
        self._in_cycle = False
        self.sync_time_ns = None
        self._stop_at_sync = True
        try:
            self.bus.pump(self._handlers, deadline_s)
        finally:
            self._stop_at_sync = False
        return self.sync_time_ns

    def catch_up(self) -> int | None:
        """Behind by a period or more: take everything queued; the latest SYNC in it opens
        the cycle, those before it are skipped. Returns that SYNC's time."""
        self.bus.pump(self._handlers, None)
        return self.sync_time_ns

    # collect() is the frame plan's (above); for some of the drives, it comes here:

    def _collect_some(self, deadline_s: float, wait_for: tuple[bool, ...]) -> Sample:
        self.begin_collect(wait_for)
        self.take(deadline_s)
        return self.end_collect()

    # collect in three steps, for a loop that waits on several buses at once (buses.MultiIO)

    def begin_collect(self, wait_for: tuple[bool, ...] | None = None) -> None:
        # Counted down by the TPDO handlers as drives become fresh (and reset by a SYNC that
        # opens a cycle meanwhile): no scan of the tracks per frame.
        if wait_for is None:
            self._want, self._n_want = self._all, len(self._all)
            self._plan.begin_collect()
            return
        tracks, want = self.tracks, tuple(wait_for)
        self._want, self._n_want = want, sum(want)
        self._outstanding = sum([w and not t.fresh for t, w in zip(tracks, want, strict=True)])

    @property
    def outstanding(self) -> int:
        """Drives collect still waits for (0 once the bus is down: nothing more will come)."""
        return self._outstanding if self.bus.active else 0

    def take(self, deadline_s: float | None) -> None:
        """Frames until every wanted drive is in or none comes by the deadline; None: only
        what is queued (no wait, no clock read)."""
        # Whatever is queued is taken first, also past the deadline (this process may itself
        # have been descheduled while the frames arrived); the bus waits, and reads the
        # clock, only when nothing is queued.
        if self._outstanding > 0:
            self.bus.pump(self._handlers, deadline_s)

    # end_collect() -> Sample is the frame plan's: held values, missed TPDOs counted

    # the frames that are not TPDOs

    def _on_sync(self, data: bytes, timestamp_s: float) -> bool:
        """A kernel-timed SYNC: it opens the next cycle."""
        self._start_cycle(round(timestamp_s * 1e9))
        self.syncs_seen += 1
        return self._stop_at_sync

    def _bad_tpdo(self, column: int, codec: Codec, data: bytes) -> None:
        try:
            codec.unpack(data)  # raises the FrameError that names the PDO and its size
        except FrameError as exc:
            self._bad_frame(column, exc)

    def _bad_frame(self, column: int, exc: FrameError) -> None:
        self.events.append(DriveEvent(self.tracks[column].node_id, "bad_frame", detail=str(exc)))

    def _on_emcy(self, column: int, data: bytes, timestamp_s: float) -> bool:
        try:
            code, register, vendor = cia402.decode_emcy(data)
        except FrameError as exc:
            self._bad_frame(column, exc)
            return False
        track = self.tracks[column]
        track.emcy_total += 1
        self.events.append(DriveEvent(track.node_id, "emcy", code, register, detail=vendor.hex()))
        return False

    def _on_heartbeat(self, column: int, data: bytes, timestamp_s: float) -> bool:
        try:
            state = cia402.decode_heartbeat(data)
        except FrameError as exc:
            self._bad_frame(column, exc)
            return False
        track = self.tracks[column]
        track.last_heartbeat_s = self.clock()
        if state != track.nmt_state:
            if track.nmt_state is not None or state != NmtState.OPERATIONAL:
                self.events.append(DriveEvent(track.node_id, "nmt", state))
            track.nmt_state = state
        return False

    # write

    def command(self, controlwords: list[int] | tuple[int, ...], target_torques) -> int:
        """Every RPDO of every drive (a controlword and a target torque per drive, ints);
        returns how many went out (a full queue loses frames). Values out of an object's
        range raise FrameError."""
        return self._command(controlwords, target_torques)

    def _command_checked(self, controlwords, target_torques) -> int:
        """`command` one value at a time: the frame plan's path for what it cannot pack (a
        float is truncated to an int as before; out of range raises the FrameError naming
        the PDO)."""
        sent, send = 0, self.bus.send_data
        if isinstance(target_torques, np.ndarray):
            target_torques = target_torques.tolist()  # Python ints at once, not one by one
        for rpdos, word, torque in zip(self._rpdo, controlwords, target_torques, strict=True):
            values = (int(word), int(torque))  # RX_KNOWN order
            for codec, picks in rpdos:
                sent += send(codec.cob_id, codec.pack_values([values[i] for i in picks]))
        return sent

    def take_events(self) -> list[DriveEvent]:
        events, self.events = self.events, []
        return events

    def reset_after_reopen(self) -> None:
        """A reopened bus: heartbeat ages restart (no frames could arrive while it was off)."""
        now = self.clock()
        for t in self.tracks:
            t.last_heartbeat_s = now
            t.fresh = False
            t.got = 0  # with fresh: the frame plan's TPDO handlers keep the two together
