"""The daemon's CAN bus: python-can with receive filters for the drives' ids, error frames
counted, bus-off detected and the bus reopened with backoff, ENOBUFS on send counted.

`FieldBus` wraps one python-can bus the way `can.BusABC` wraps a backend: `recv()` and
`send()` live here once and do the bookkeeping (filtering, counters, the /can hook, bus-off),
the backend only moves frames. On SocketCAN the frames move straight on python-can's socket
(`rawcan.RawSocket`: non-blocking, one syscall per frame, a poll only when nothing is queued);
any other interface goes through python-can's `send`/`recv`. The control cycle reads with
`pump`, which routes each frame by id to a handler of the caller's (`runtime.cycle`) and makes
no can.Message on SocketCAN. A send never raises: a full transmit queue (ENOBUFS on
SocketCAN, "Transmit buffer full" from python-can) is counted and the frame is lost, because
in a control cycle a late frame is worth nothing and a crash is worth less; any other send or
receive error means the bus is gone and puts it in BUS_OFF.
"""

from __future__ import annotations

import errno
import logging
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from enum import Enum
from typing import Any

import can

from dedc_hil.fieldbus import cia402, rawcan

log = logging.getLogger(__name__)

# CiA 301 function codes (the id base) of the frames a drive sends to the daemon.
DRIVE_RX_BASES = (
    cia402.EMCY_BASE,
    cia402.TPDO1_BASE,
    cia402.SDO_TX_BASE,
    cia402.HEARTBEAT_BASE,
)

# linux/can/error.h: error class bits in the id of an error frame, controller status in data[1].
CAN_ERR_CRTL = 0x004
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL_PASSIVE = 0x30  # rx or tx error passive

# Interfaces whose python-can filtering is done in software and would drop error frames
# (they carry no drive id); for those the ids are filtered here only.
SOFTWARE_FILTERED = frozenset({"virtual"})


# The SYNC (CiA 301, no counter): one Message for every send of it, never changed.
SYNC_FRAME = can.Message(arbitration_id=cia402.SYNC_ID, data=b"", is_extended_id=False)


class BusState(Enum):
    CLOSED = "closed"
    ACTIVE = "active"
    BUS_OFF = "bus_off"  # lost; frames are neither sent nor read until reopened


# The members as module constants for the per-frame checks: an Enum member's attribute access
# (BusState.ACTIVE) costs ~0.3 us on CPython 3.11 here, a global's a twentieth of that.
_ACTIVE, _BUS_OFF = BusState.ACTIVE, BusState.BUS_OFF


class BusOpenError(RuntimeError):
    """The interface could not be opened; str names the interface and channel."""


@dataclass(frozen=True)
class BusSettings:
    interface: str = "socketcan"
    channel: str = "vcan0"
    node_ids: tuple[int, ...] = (1, 2, 3)
    # The drives' TPDOs beyond the pre-defined TPDO1 (a profile's TPDO2-4 or given COB-IDs).
    tpdo_ids: tuple[int, ...] = ()
    bitrate: int | None = None
    reopen_initial_s: float = 0.1  # first reopen attempt this long after a bus-off
    reopen_max_s: float = 2.0  # backoff doubles up to this
    options: tuple[tuple[str, Any], ...] = ()  # extra python-can keyword arguments
    # SocketCAN: frames on python-can's socket directly (False: through SocketcanBus.send/recv,
    # for comparison in the benchmarks).
    direct_socket: bool = True
    # Receive the SYNC frames too (the kernel's BCM task sends them; the loop is woken by them).
    sync_rx: bool = False


@dataclass
class BusCounters:
    """Everything that happened on the bus, for STATUS=, the log and the tests."""

    rx_frames: int = 0
    tx_frames: int = 0
    rx_ignored: int = 0  # frames with ids no drive of ours sends
    error_frames: int = 0
    error_passive: int = 0
    bus_off: int = 0
    tx_enobufs: int = 0  # frames lost to a full transmit queue
    tx_failed: int = 0  # frames not sent because the bus was gone
    reopen_attempts: int = 0
    reopened: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


def drive_rx_ids(
    node_ids: Iterable[int], tpdo_ids: Iterable[int] = (), sync: bool = False
) -> frozenset[int]:
    """Ids of every frame the drives send us: EMCY, TPDO1, SDO response, heartbeat, and the
    profiles' other TPDOs; with ``sync`` the SYNC as well."""
    ids = frozenset(base + n for n in node_ids for base in DRIVE_RX_BASES) | set(tpdo_ids)
    return ids | {cia402.SYNC_ID} if sync else ids


def drive_filters(
    node_ids: Iterable[int], tpdo_ids: Iterable[int] = (), sync: bool = False
) -> list[dict[str, Any]]:
    return [
        {"can_id": can_id, "can_mask": 0x7FF, "extended": False}
        for can_id in sorted(drive_rx_ids(node_ids, tpdo_ids, sync))
    ]


def _data_frame(can_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


def _is_tx_full(exc: can.CanError) -> bool:
    code = getattr(exc, "error_code", None)
    return code in (errno.ENOBUFS, errno.EAGAIN) or "buffer full" in str(exc).lower()


FrameHook = Callable[[can.Message, str], None]  # (frame, "rx" | "tx"), error frames included
# What `pump` calls for a frame of its id: (payload, kernel receive time s or 0.0) -> whether
# the caller has what it waited for (pump returns at once).
FrameHandler = Callable[[bytes, float], bool]
Opener = Callable[..., can.BusABC]


@dataclass
class _Backoff:
    initial_s: float
    max_s: float
    delay_s: float = 0.0
    next_at: float = 0.0

    def start(self, now: float) -> None:
        self.delay_s = self.initial_s
        self.next_at = now + self.delay_s

    def failed(self, now: float) -> None:
        self.delay_s = min(self.delay_s * 2.0, self.max_s)
        self.next_at = now + self.delay_s


class FieldBus:
    """One python-can bus carrying the drives; a context manager like `can.BusABC`."""

    def __init__(
        self,
        settings: BusSettings,
        *,
        opener: Opener = can.Bus,
        on_frame: FrameHook | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.settings = settings
        self.state = BusState.CLOSED
        self.counters = BusCounters()
        self.raw: can.BusABC | None = None
        self.on_frame = on_frame
        self.bus_off_reason = ""
        self._opener = opener
        self._clock = clock
        self._accept = drive_rx_ids(settings.node_ids, settings.tpdo_ids, settings.sync_rx)
        self._sock: rawcan.RawSocket | None = None  # SocketCAN: frames on python-can's socket
        self._backoff = _Backoff(settings.reopen_initial_s, settings.reopen_max_s)

    # lifecycle

    def open(self) -> None:
        s = self.settings
        kwargs: dict[str, Any] = dict(s.options)
        if s.interface not in SOFTWARE_FILTERED:
            kwargs["can_filters"] = drive_filters(s.node_ids, s.tpdo_ids, s.sync_rx)
        if s.bitrate is not None:
            kwargs["bitrate"] = s.bitrate
        try:
            self.raw = self._opener(interface=s.interface, channel=s.channel, **kwargs)
        except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
            raise BusOpenError(
                f"cannot open CAN interface {s.interface!r} channel {s.channel!r}: {exc}"
            ) from None
        sock = rawcan.socket_of(self.raw) if s.direct_socket else None
        # Kernel timestamps where someone reads them: the /can hook and the SYNC's time.
        stamps = self.on_frame is not None or s.sync_rx
        self._sock = rawcan.RawSocket(sock, stamps) if sock is not None else None
        self.state = BusState.ACTIVE

    def close(self) -> None:
        raw, self.raw = self.raw, None
        self._sock = None
        self.state = BusState.CLOSED
        if raw is not None:
            try:
                raw.shutdown()
            except (can.CanError, OSError) as exc:
                log.debug("bus shutdown: %s", exc)

    def __enter__(self) -> FieldBus:
        self.open()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def active(self) -> bool:
        return self.state is _ACTIVE

    def fileno(self) -> int:
        """The socket to poll for frames (a loop over several buses waits on all of them),
        then `recv(0.0)` takes what is queued without blocking. -1 when closed or when the
        interface has no file descriptor (python-can's virtual bus)."""
        if self._sock is not None:
            return self._sock.fileno()
        try:
            return self.raw.fileno() if self.raw is not None else -1
        except (NotImplementedError, AttributeError, OSError):
            return -1

    # frames

    def send(self, msg: can.Message) -> bool:
        """True if the frame went out; False (counted) when the queue was full or the bus gone."""
        return self.send_data(msg.arbitration_id, msg.data, msg)

    def send_data(self, can_id: int, data: bytes, msg: can.Message | None = None) -> bool:
        """`send` of a standard (11-bit) data frame of at most 8 bytes given as id and payload
        (a PDO; or ``msg``, any frame): on SocketCAN a PDO is packed straight into the
        socket's frame, and a can.Message is made only for the /can hook."""
        if self.state is not _ACTIVE:  # ACTIVE: raw is open (and _sock, on SocketCAN)
            self.counters.tx_failed += 1
            return False
        sock = self._sock
        try:
            if sock is None:
                if msg is None:
                    msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
                self.raw.send(msg)
            elif msg is None:
                sock.send_data(can_id, data)
            else:
                sock.send(msg)
        except (can.CanError, OSError) as exc:  # OSError: the raw socket, or a backend's
            full = _is_tx_full(exc) if isinstance(exc, can.CanError) else rawcan.is_tx_full(exc)
            if full:
                self.counters.tx_enobufs += 1
                return False
            self.counters.tx_failed += 1
            self.mark_bus_off(f"send failed: {exc}")
            return False
        self.counters.tx_frames += 1
        if self.on_frame is not None:
            self.on_frame(_data_frame(can_id, data) if msg is None else msg, "tx")
        return True

    def recv(self, timeout_s: float | None) -> can.Message | None:
        """The next data frame from one of our drives, or None at the timeout (0: only what
        is queued, never blocking).

        Error frames are counted (and passed to the /can hook) but not returned; a bus-off
        error frame or a receive error moves the bus to BUS_OFF and returns None.
        """
        if self._sock is not None:
            return self._recv_socket(timeout_s)
        if not timeout_s:  # 0: a poll; None: wait for ever
            return self._recv_backend(None, timeout_s)
        return self._recv_backend(self._clock() + timeout_s, timeout_s)

    def _recv_backend(self, deadline: float | None, wait_s: float | None) -> can.Message | None:
        """`recv` on python-can's recv: the first wait ``wait_s``, then up to ``deadline`` (or
        ``wait_s`` again each time, without one)."""
        while self.state is _ACTIVE and self.raw is not None:
            try:
                msg = self.raw.recv(wait_s)
            except (can.CanError, OSError, ValueError) as exc:
                self.mark_bus_off(f"receive failed: {exc}")
                return None
            if msg is None:
                return None
            if self._take(msg):
                return msg
            # A poll (timeout 0) goes on past a skipped frame to what is queued behind it: a
            # frame of ours behind an error frame is not left for the next poll.
            if deadline is not None:
                now = self._clock()
                if now >= deadline:
                    return None
                wait_s = deadline - now
        return None

    def _recv_socket(self, timeout_s: float | None) -> can.Message | None:
        """As `recv`, on the raw socket: frames already queued cost one recvmsg each and no
        clock read; the clock is read (and the socket polled) only when it must wait."""
        deadline = None
        while self.state is _ACTIVE and self._sock is not None:
            try:
                msg = self._sock.recv()
            except OSError as exc:
                self.mark_bus_off(f"receive failed: {exc}")
                return None
            if msg is not None:
                if self._take(msg):
                    return msg
                continue
            if timeout_s == 0 and deadline is None:
                return None
            left = None
            if timeout_s is not None or deadline is not None:
                now = self._clock()
                if deadline is None:
                    deadline = now + timeout_s
                left = deadline - now
                if left <= 0:
                    return None
            try:
                ready = self._sock.wait(left)
            except OSError as exc:
                self.mark_bus_off(f"receive failed: {exc}")
                return None
            if not ready:
                return None
        return None

    def pump(self, handlers: Mapping[int, FrameHandler], deadline_s: float | None) -> bool:
        """Route frames to ``handlers`` by id, until one returns True (then True) or, with
        ``deadline_s`` None, nothing more is queued, or the deadline (on the bus's clock)
        passes (then False). Frames of our drives with no handler are counted and dropped.

        The cycle's way to read: no can.Message per frame on SocketCAN (one is made for the
        /can hook only), one call per frame into the handler instead of a Message handed up
        through `recv`. Queued frames are taken first, also past the deadline; the clock is
        read only when nothing is queued. Bookkeeping as `recv`'s."""
        if self._sock is not None:
            return self._pump_socket(handlers, deadline_s)
        return self._pump_backend(handlers, deadline_s)

    def _pump_socket(self, handlers: Mapping[int, FrameHandler], deadline_s: float | None) -> bool:
        sock, accept, counters = self._sock, self._accept, self.counters
        recv_raw = sock.recv_raw
        while self.state is _ACTIVE:
            try:
                frame = recv_raw()
            except OSError as exc:
                self.mark_bus_off(f"receive failed: {exc}")
                return False
            if frame is None:
                if deadline_s is None:
                    return False
                left = deadline_s - self._clock()
                if left <= 0:
                    return False
                try:
                    ready = sock.wait(left)
                except OSError as exc:
                    self.mark_bus_off(f"receive failed: {exc}")
                    return False
                if not ready:
                    return False
                continue
            can_id, _dlc, data, timestamp, fd = frame
            if fd or can_id & rawcan.NOT_STANDARD_DATA:
                msg = rawcan.message_of(frame)  # error, remote, extended or FD: as recv has it
                if not self._take(msg):
                    continue
            elif can_id in accept:
                counters.rx_frames += 1
                if self.on_frame is not None:
                    self.on_frame(rawcan.message_of(frame), "rx")
            else:
                counters.rx_ignored += 1
                continue
            handler = handlers.get(can_id)
            if handler is not None and handler(data, timestamp):
                return True
        return False

    def _pump_backend(self, handlers: Mapping[int, FrameHandler], deadline_s: float | None) -> bool:
        raw, accept, counters = self.raw, self._accept, self.counters
        wait_s = 0.0  # what is queued first; a wait only when nothing is
        while self.state is _ACTIVE:
            try:
                msg = raw.recv(wait_s)
            except (can.CanError, OSError, ValueError) as exc:
                self.mark_bus_off(f"receive failed: {exc}")
                return False
            if msg is None:
                if deadline_s is None or wait_s:
                    return False
                wait_s = deadline_s - self._clock()
                if wait_s <= 0:
                    return False
                continue
            wait_s = 0.0
            can_id = msg.arbitration_id
            if msg.is_error_frame or msg.is_extended_id or can_id not in accept:
                self._take(msg)  # counted as skipped
                continue
            counters.rx_frames += 1
            if self.on_frame is not None:
                self.on_frame(msg, "rx")
            handler = handlers.get(can_id)
            if handler is not None and handler(msg.data, msg.timestamp):
                return True
        return False

    def _take(self, msg: can.Message) -> bool:
        """Count a received frame; True if it is a data frame of ours for the caller."""
        if msg.is_error_frame:
            self._error_frame(msg)
            return False
        if msg.is_extended_id or msg.arbitration_id not in self._accept:
            self.counters.rx_ignored += 1
            return False
        self.counters.rx_frames += 1
        if self.on_frame is not None:
            self.on_frame(msg, "rx")
        return True

    def _error_frame(self, msg: can.Message) -> None:
        self.counters.error_frames += 1
        if self.on_frame is not None:
            self.on_frame(msg, "rx")
        err_class = msg.arbitration_id
        if err_class & CAN_ERR_CRTL and len(msg.data) > 1 and msg.data[1] & CAN_ERR_CRTL_PASSIVE:
            self.counters.error_passive += 1
        if err_class & CAN_ERR_BUSOFF:
            self.mark_bus_off("bus-off error frame")

    # bus-off and reopening

    def mark_bus_off(self, reason: str) -> None:
        if self.state is _BUS_OFF:
            return
        log.error("CAN %s %s: %s", self.settings.interface, self.settings.channel, reason)
        self.state = BusState.BUS_OFF
        self.bus_off_reason = reason
        self.counters.bus_off += 1
        self._backoff.start(self._clock())

    def try_reopen(self) -> bool:
        """Reopen a bus in BUS_OFF when its backoff has elapsed; True once it is ACTIVE.

        Cheap when not yet due, so the control loop may call it every cycle.
        """
        if self.state is _ACTIVE:
            return True
        now = self._clock()
        if self.state is not _BUS_OFF or now < self._backoff.next_at:
            return False
        self.counters.reopen_attempts += 1
        raw, self.raw = self.raw, None
        self._sock = None
        if raw is not None:
            try:
                raw.shutdown()
            except (can.CanError, OSError):
                pass  # the old handle is broken; closing it is best effort
        try:
            self.open()
        except BusOpenError as exc:
            self.state = BusState.BUS_OFF
            self._backoff.failed(self._clock())
            log.warning("%s; next attempt in %.2f s", exc, self._backoff.delay_s)
            return False
        self.counters.reopened += 1
        log.warning("CAN %s reopened after bus-off", self.settings.channel)
        return True

    @property
    def next_reopen_in_s(self) -> float:
        return max(0.0, self._backoff.next_at - self._clock())
