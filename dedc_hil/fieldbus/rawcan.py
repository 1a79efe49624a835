"""SocketCAN frames straight on python-can's socket, and the SYNC as a kernel (BCM) task.

Why not `SocketcanBus.send`/`recv`: each of them does logging calls, a wall-clock read and a
`select()` before the one syscall that moves the frame. Where a syscall is cheap that is a few
microseconds; in a user-mode-Linux guest every syscall (clock reads included: no vDSO) traps to
the host and costs 8-125 us, and a cycle of seven frames paid about 17 syscalls and 25 clock
reads. Here the socket python-can opened (bound, with its CAN_RAW_FILTER of the drives' ids,
error frames enabled, SO_TIMESTAMPNS on) is switched to non-blocking, and a frame costs one
`recvmsg` or one `send`. `wait` (one poll) is called only when nothing is queued.

`KernelSync` is the SYNC of realtime mode as a SocketCAN broadcast manager task (python-can's
`send_periodic`): the kernel's hrtimer sends it, so a stall of the interpreter is no jitter on
the bus. Safety: the task runs in count mode (ival1, `count` frames, then silence), and the
loop re-arms the count while it cycles. A loop that stops servicing the bus stops the SYNCs
after ``count`` periods; the drives' SYNC/RPDO watchdogs and the master heartbeat consumer stop
the drives in any case. Deleted (TX_DELETE) on stop and on close (python-can stops every
periodic task of a bus at its shutdown).
"""

from __future__ import annotations

import errno
import select
import socket
import struct

import can
from can.interfaces.socketcan import constants
from can.interfaces.socketcan.socketcan import (
    build_bcm_header,
    build_can_frame,
    dissect_can_frame,
)

# struct can_frame: id, len, pad, res, len8_dlc, data[8] (linux/can.h)
_FRAME = struct.Struct("=IB3x8s")
_TIMESPEC = struct.Struct("@ll")
_ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size)
_EFF_MASK = 0x1FFFFFFF
_SFF_MASK = 0x7FF
_CAN_MTU = 16  # sizeof(struct can_frame); CANFD_MTU is 72


def socket_of(raw: can.BusABC) -> socket.socket | None:
    """The raw CAN socket of a python-can SocketCAN bus; None for any other interface."""
    try:
        from can.interfaces.socketcan import SocketcanBus
    except ImportError:  # pragma: no cover - python-can always ships it
        return None
    if not isinstance(raw, SocketcanBus) or raw.channel == "":
        return None  # channel "" (any interface) needs sendto with an address per frame
    return raw.socket


class RawSocket:
    """Non-blocking frames on one bound CAN_RAW socket. Errors are OSError, as the socket's."""

    def __init__(self, sock: socket.socket, timestamps: bool = True) -> None:
        sock.setblocking(False)
        self.sock = sock
        # recvmsg gives the kernel's receive time (SO_TIMESTAMPNS), and CPython resolves the
        # frame's source address with an ioctl (SIOCGIFNAME) on every call; recv has neither.
        self.timestamps = timestamps

    def fileno(self) -> int:
        return self.sock.fileno()

    def recv_raw(self) -> Frame | None:
        """The next queued frame (error frames included) as it came: (id with its EFF, RTR and
        ERR flags, DLC, payload, kernel receive time in s or 0.0, CAN FD); None if nothing is
        queued. No can.Message: the cycle's frames are routed on id and payload alone."""
        try:
            if self.timestamps:
                cf, anc, _flags, _addr = self.sock.recvmsg(constants.CANFD_MTU, _ANC_SIZE)
            else:
                cf, anc = self.sock.recv(constants.CANFD_MTU), None
        except BlockingIOError:
            return None
        timestamp = 0.0
        if anc:
            sec, nsec = _TIMESPEC.unpack_from(anc[0][2])
            timestamp = sec + nsec * 1e-9
        if len(cf) == _CAN_MTU:
            can_id, dlc, data = _FRAME.unpack(cf)
            return can_id, dlc, data[:dlc] if dlc <= 8 else data, timestamp, False
        can_id, dlc, _fl, data = dissect_can_frame(cf)
        return can_id, dlc, data, timestamp, True

    def recv(self) -> can.Message | None:
        """The next queued frame (error frames included), None if nothing is queued."""
        frame = self.recv_raw()
        return None if frame is None else message_of(frame)

    def wait(self, timeout_s: float | None) -> bool:
        """Block until a frame (or an error) is queued or the timeout passes; True if ready."""
        ms = None if timeout_s is None else max(0, int(timeout_s * 1000.0 + 0.999))
        # A poll object per wait: one object used by two threads at once raises RuntimeError
        # (the bring-up pump and the caller may both wait), and making one costs no syscall.
        poller = select.poll()
        poller.register(self.sock, select.POLLIN)
        return bool(poller.poll(ms))

    def send(self, msg: can.Message) -> None:
        """One send of the packed frame; a full queue raises OSError ENOBUFS (or EAGAIN)."""
        if msg.is_fd or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            frame = build_can_frame(msg)
        else:
            frame = _FRAME.pack(msg.arbitration_id, len(msg.data), bytes(msg.data))
        self.sock.send(frame)

    def send_data(self, can_id: int, data: bytes) -> None:
        """`send` of a standard (11-bit) data frame of at most 8 bytes, from id and payload."""
        self.sock.send(_FRAME.pack(can_id, len(data), data))


# (id with flags, DLC, payload, kernel receive time s, CAN FD), as RawSocket.recv_raw gives it
Frame = tuple[int, int, bytes, float, bool]
# A frame whose id carries one of these is not a standard data frame of a drive.
NOT_STANDARD_DATA = constants.CAN_EFF_FLAG | constants.CAN_RTR_FLAG | constants.CAN_ERR_FLAG


def message_of(frame: Frame) -> can.Message:
    can_id, dlc, data, timestamp, fd = frame
    ext = bool(can_id & constants.CAN_EFF_FLAG)
    return can.Message(
        timestamp=timestamp,
        arbitration_id=can_id & (_EFF_MASK if ext else _SFF_MASK),
        is_extended_id=ext,
        is_remote_frame=bool(can_id & constants.CAN_RTR_FLAG),
        is_error_frame=bool(can_id & constants.CAN_ERR_FLAG),
        is_fd=fd,
        dlc=dlc,
        data=data,
        check=False,
    )


def is_tx_full(exc: OSError) -> bool:
    return exc.errno in (errno.ENOBUFS, errno.EAGAIN)


class KernelSync:
    """The SYNC frame as a BCM task on ``raw``: ``count`` frames every ``period_s``, re-armed
    by `rearm` (SETTIMER without STARTTIMER: the count is reset and the timer's phase kept)."""

    def __init__(self, raw: can.BusABC, msg: can.Message, period_s: float, count: int) -> None:
        if count < 2:
            raise ValueError(f"count must be >= 2 periods, got {count}")
        self.period_s = period_s
        self.count = count
        self._msg = msg
        # duration -> count mode: ival1 = period for count frames, ival2 = 0 (then silence).
        self.task = raw.send_periodic(msg, period_s, duration=count * period_s)
        if not hasattr(self.task, "bcm_socket"):
            self.task.stop()
            raise NotImplementedError("no SocketCAN broadcast manager on this bus")
        period_us = round(period_s * 1e6)
        self._rearm = build_bcm_header(
            constants.CAN_BCM_TX_SETUP,
            constants.SETTIMER,
            count,
            period_us // 1_000_000,
            period_us % 1_000_000,
            0,
            0,
            self.task.task_id,
            1,
        ) + build_can_frame(msg)
        self.stopped = False

    def rearm(self) -> None:
        """Another ``count`` periods of SYNC from now (one syscall)."""
        self.task.bcm_socket.send(self._rearm)

    def stop(self) -> None:
        """TX_DELETE; idempotent. Errors are swallowed: a closed socket sends nothing anyway."""
        if self.stopped:
            return
        self.stopped = True
        try:
            self.task.stop()
        except (can.CanError, OSError):
            pass
