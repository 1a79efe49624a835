"""How the emulator's bus loop receives: python-can's ``recv``, or on SocketCAN one
``recvmsg`` per frame on the bus's own socket (`SocketcanReceiver`)."""

from __future__ import annotations

import contextlib
import errno
import socket
import struct

import can

from sim_device.timing import TICK_S


class Receiver:
    """``recv(timeout)`` for the bus loop: python-can's own, the portable default."""

    def __init__(self, bus: can.BusABC):
        self.recv = bus.recv

    def close(self) -> None:  # noqa: B027 - nothing to undo by default
        pass


class SocketcanReceiver(Receiver):
    """One ``recvmsg`` per frame on the bus's own SocketCAN socket, instead of three calls.

    python-can's ``recv`` reads the clock, ``select``s, then ``recvmsg``s; inside a VM each
    syscall can cost as much as the frame. Here the socket's SO_RCVTIMEO does the waiting,
    so a frame that is there costs one syscall; the timeout is only set again when the loop
    wants a clearly different one. Sending stays python-can's ``bus.send``. Frames are
    parsed by python-can's own ``capture_message``, so nothing about them changes.
    """

    def __init__(self, bus: can.BusABC):
        from can.interfaces.socketcan.socketcan import capture_message

        self._capture = capture_message
        self._sock = bus.socket
        self._timeout: float | None = None
        self._saved = self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, 16)
        self.recv = self._recv

    def _recv(self, timeout: float | None) -> can.Message | None:
        want = TICK_S if timeout is None else max(min(timeout, TICK_S), 1e-4)
        current = self._timeout
        if current is None or abs(want - current) > 0.25 * current:
            sec, usec = divmod(round(want * 1e6), 1_000_000)
            self._sock.setsockopt(
                socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", sec, usec)
            )
            self._timeout = want
        try:
            return self._capture(self._sock)
        except can.CanOperationError as exc:
            if exc.error_code in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR):
                return None
            raise

    def close(self) -> None:
        # The bus belongs to the caller: leave its socket as python-can expects it.
        with contextlib.suppress(OSError):
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, self._saved)


def is_socketcan(bus: can.BusABC) -> bool:
    return type(bus).__name__ == "SocketcanBus" and isinstance(
        getattr(bus, "socket", None), socket.socket
    )


def make_receiver(bus: can.BusABC) -> Receiver:
    if is_socketcan(bus):
        return SocketcanReceiver(bus)
    return Receiver(bus)
