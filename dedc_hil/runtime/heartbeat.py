"""The daemon's own CiA 301 heartbeat (0x700 + master node id, the NMT state 0x05 operational).

Each drive's heartbeat consumer (0x1016, written at bring-up) watches it and, when it stops for
longer than the consumer time, stops the drive by its abort connection option (0x6007): the
drives protect themselves when the master dies, whatever killed it.

It is a python-can periodic task rather than a frame from the cycle loop. On SocketCAN that is
the kernel's broadcast manager: the frames go out on time whatever the Python process is
doing (a slow SDO step of bring-up, the stop ramp, a bus-off backoff), and stop when the
process dies (its BCM socket is closed) - a SIGKILL or a crash is exactly what 0x1016 is there
to catch. A control loop that stalls while the process lives keeps the heartbeat going; that
case is for the drives' other watchdogs (RPDO timeout, SYNC timeout, 0x1007). Elsewhere (the
virtual bus) python-can runs the task in a thread. The frames bypass `FieldBus.send`, so they
are neither counted nor recorded on /can.
"""

from __future__ import annotations

import logging

import can
from can.broadcastmanager import ThreadBasedCyclicSendTask

from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.bus import FieldBus
from dedc_hil.fieldbus.cia402 import NmtState
from dedc_hil.threads import helper_thread

log = logging.getLogger("dedc_hil.daemon")


class MasterHeartbeat:
    """Sends the master's heartbeat on ``bus`` every ``period_ms`` (0 = none) while started."""

    def __init__(self, bus: FieldBus, node_id: int, period_ms: int):
        self.bus = bus
        self.node_id = node_id
        self.period_ms = period_ms
        self._task: can.broadcastmanager.CyclicSendTaskABC | None = None
        self._on: can.BusABC | None = None  # the python-can bus the task runs on (or failed on)
        self._restarting = False

    def start(self) -> None:
        if self.period_ms <= 0 or self.bus.raw is None:
            return
        msg = can.Message(
            arbitration_id=cia402.heartbeat_id(self.node_id),
            data=cia402.encode_heartbeat(NmtState.OPERATIONAL),
            is_extended_id=False,
        )
        try:
            task = self.bus.raw.send_periodic(msg, self.period_ms / 1000.0, autostart=False)
            if isinstance(task, ThreadBasedCyclicSendTask):
                # python-can's thread would end with the exception unhandled (a traceback on
                # stderr); the bus's own failure is handled where it is noticed: the cycle's
                # next frame marks it down, and ensure() restarts this task on the reopened bus.
                task.on_error = self._send_failed
            task.start()
            self._task = task
        except (can.CanError, OSError, NotImplementedError) as exc:
            # Once per bus: the next attempt is on the next reopened bus, not every cycle.
            log.error("master heartbeat 0x%03X not started: %s", msg.arbitration_id, exc)
            self._task = None
        self._on = self.bus.raw

    def _send_failed(self, exc: Exception) -> bool:
        log.warning("master heartbeat stopped: %s", exc)
        return False  # python-can ends the task's thread

    def ensure(self) -> None:
        """Restart on a reopened bus (a bus-off reopen replaces the python-can bus, and the
        old one's periodic tasks end with it). Cheap: the control loop calls it every cycle.

        The restart runs in a helper thread: off SocketCAN python-can's periodic task is a
        thread of its own, and one started from the control thread would inherit its
        SCHED_FIFO priority and CPU (`dedc_hil.threads`)."""
        if self._restarting or self._on is None:
            return
        if self.bus.raw is not self._on and self.bus.active:
            self._restarting = True
            self._task = None  # it ended with the old bus
            helper_thread(self._restart, "master-heartbeat").start()

    def _restart(self) -> None:
        try:
            self.start()
        finally:
            self._restarting = False

    def stop(self) -> None:
        task, self._task, self._on = self._task, None, None
        if task is not None:
            try:
                task.stop()
            except (can.CanError, OSError) as exc:
                log.debug("master heartbeat stop: %s", exc)
