"""systemd notification protocol (sd_notify) and a health-gated watchdog, in plain Python.

Why not libsystemd: the daemon must run (and be tested) where libsystemd is absent, and the
protocol is one AF_UNIX datagram of ``KEY=value`` lines. Why never raise: a lost STATUS= is
harmless, but an exception out of a notification would stop the drives' control loop.

The socket is non-blocking on purpose: if systemd stops reading, a blocking ``sendto`` would
stall the cycle; a dropped notification (``send`` returns False) is the lesser evil, and a
watchdog ping that cannot be delivered ends, correctly, in a restart.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable, Mapping
from types import TracebackType


def _socket_address(notify_socket: str) -> str | None:
    """Address for ``sendto``: an absolute path, or an abstract name ('@' becomes NUL).

    Anything else (a relative path, systemd's newer ``vsock:`` form) is not supported and
    disables notifications rather than sending to the wrong place.
    """
    if notify_socket.startswith("/"):
        return notify_socket
    if notify_socket.startswith("@") and len(notify_socket) > 1:
        return "\0" + notify_socket[1:]
    return None


def _watchdog_interval_s(environ: Mapping[str, str], pid: int) -> float | None:
    """Half of WATCHDOG_USEC (systemd's own advice), or None when the watchdog is not ours.

    WATCHDOG_PID names the process the watchdog was armed for; a child that inherited the
    environment must not ping on its parent's behalf.
    """
    watchdog_pid = environ.get("WATCHDOG_PID")
    if watchdog_pid:
        try:
            if int(watchdog_pid) != pid:
                return None
        except ValueError:
            return None
    try:
        watchdog_us = int(environ.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    if watchdog_us <= 0:
        return None
    return watchdog_us / 2 / 1e6


def _clean_value(value: str | int) -> str:
    """One line per field: a newline inside STATUS= would start a bogus KEY=value line."""
    return str(value).replace("\n", " ")


class Notifier:
    """Sends sd_notify datagrams to $NOTIFY_SOCKET; a disabled notifier does nothing.

    ``enabled`` is False when NOTIFY_SOCKET is unset or unusable, so callers never branch on
    "am I under systemd": every method just returns False.
    """

    def __init__(self, address: str | None, watchdog_interval_s: float | None = None) -> None:
        self.address = address
        self.enabled: bool = address is not None
        self.watchdog_interval_s: float | None = watchdog_interval_s if self.enabled else None
        self._sock: socket.socket | None = None

    @classmethod
    def from_env(cls, environ: Mapping[str, str] = os.environ, pid: int | None = None) -> Notifier:
        """Build from NOTIFY_SOCKET / WATCHDOG_USEC / WATCHDOG_PID; no-op when unset."""
        notify_socket = environ.get("NOTIFY_SOCKET", "")
        address = _socket_address(notify_socket) if notify_socket else None
        if address is None:
            return cls(None)
        own_pid = os.getpid() if pid is None else pid
        return cls(address, _watchdog_interval_s(environ, own_pid))

    def _socket(self) -> socket.socket:
        if self._sock is None:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            sock.setblocking(False)
            self._sock = sock
        return self._sock

    def send(self, **fields: str | int) -> bool:
        """Send one datagram ``KEY=value\\n...``; True if the kernel took it, never raises."""
        if self.address is None or not fields:
            return False
        payload = "".join(f"{key}={_clean_value(value)}\n" for key, value in fields.items())
        try:
            self._socket().sendto(payload.encode("utf-8"), self.address)
        except OSError:
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        """READY=1: start-up is done (systemd holds dependants until then)."""
        if status is None:
            return self.send(READY=1)
        return self.send(READY=1, STATUS=status)

    def status(self, text: str) -> bool:
        """STATUS=: free text shown by ``systemctl status``."""
        return self.send(STATUS=text)

    def stopping(self, status: str | None = None) -> bool:
        """STOPPING=1: the safe stop has begun (so systemd does not count it as a hang)."""
        if status is None:
            return self.send(STOPPING=1)
        return self.send(STOPPING=1, STATUS=status)

    def reloading(self) -> bool:
        """RELOADING=1 with MONOTONIC_USEC, which systemd >= 253 needs to order the reload."""
        monotonic_us = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
        return self.send(RELOADING=1, MONOTONIC_USEC=monotonic_us)

    def reloaded(self, status: str | None = None) -> bool:
        """READY=1 again: the reload finished."""
        return self.ready(status)

    def watchdog(self) -> bool:
        """WATCHDOG=1: one keep-alive ping. Prefer WatchdogPetter, which checks health first."""
        return self.send(WATCHDOG=1)

    def extend_timeout(self, seconds: float) -> bool:
        """EXTEND_TIMEOUT_USEC=: a slow bring-up (SDO to three drives) asks for more time."""
        return self.send(EXTEND_TIMEOUT_USEC=int(seconds * 1e6))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> Notifier:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class WatchdogPetter:
    """Pets the systemd watchdog at its interval, but only while cycles are healthy: if no
    healthy cycle was reported within the last interval, it stops petting so systemd restarts
    a stalled daemon.

    Why gate on cycles: a separate thread pinging on a timer would keep a daemon alive whose
    control loop is stuck. With the interval at half of WatchdogSec, systemd acts at most about
    1.5 x WatchdogSec after the last good cycle.
    """

    def __init__(self, notifier: Notifier, now_s: Callable[[], float] = time.monotonic) -> None:
        self.notifier = notifier
        self.interval_s = notifier.watchdog_interval_s
        self._now_s = now_s
        self._last_ok_s: float | None = None
        self._last_pet_s: float | None = None
        self.pets = 0

    def cycle_ok(self, now_s: float | None = None) -> None:
        """The control loop calls this after every good cycle (``now_s``: the cycle's time,
        on the petter's clock; default: read it)."""
        self._last_ok_s = self._now_s() if now_s is None else now_s

    def poll(self, now_s: float | None = None) -> bool:
        """Send WATCHDOG=1 when due and healthy; return whether it sent. Call every cycle."""
        if self.interval_s is None:
            return False
        if now_s is None:
            now_s = self._now_s()
        due = self._last_pet_s is None or now_s - self._last_pet_s >= self.interval_s
        healthy = self._last_ok_s is not None and now_s - self._last_ok_s <= self.interval_s
        if not (due and healthy):
            return False
        sent = self.notifier.watchdog()
        if sent:  # a failed send is retried on the next poll, not a whole interval later
            self._last_pet_s = now_s
            self.pets += 1
        return sent
