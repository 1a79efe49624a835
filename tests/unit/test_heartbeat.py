"""The master heartbeat's restart after a bus reopen: from a helper thread, once per bus."""

from __future__ import annotations

import errno
import threading

import can
from can.interfaces.virtual import VirtualBus

from dedc_hil.runtime.heartbeat import MasterHeartbeat


class _Raw:
    """A python-can bus stand-in that records which thread started a periodic task."""

    def __init__(self, fail: bool = False):
        self.fail = fail
        self.started_in: list[str] = []
        self.started = threading.Event()

    def send_periodic(self, msg, period_s, autostart=True):
        self.started_in.append(threading.current_thread().name)
        self.started.set()
        if self.fail:
            raise can.CanError("no periodic tasks here")
        return _Task()


class _Task:
    def start(self):
        pass

    def stop(self):
        pass


class _Bus:
    def __init__(self, raw):
        self.raw = raw
        self.active = True


def _wait_idle(hb: MasterHeartbeat) -> None:
    for t in threading.enumerate():
        if t.name == "master-heartbeat":
            t.join(timeout=5.0)
    assert not hb._restarting


def test_a_reopened_bus_gets_its_heartbeat_back_from_a_helper_thread():
    first = _Raw()
    bus = _Bus(first)
    hb = MasterHeartbeat(bus, node_id=127, period_ms=50)
    hb.start()
    assert first.started_in == [threading.current_thread().name]
    hb.ensure()  # same bus: nothing to do
    assert len(first.started_in) == 1

    bus.raw = second = _Raw()  # what a bus-off reopen does
    hb.ensure()
    assert second.started.wait(5.0)
    _wait_idle(hb)
    assert second.started_in == ["master-heartbeat"]
    hb.ensure()
    assert len(second.started_in) == 1


def test_a_heartbeat_that_cannot_start_is_tried_once_per_bus_not_every_cycle():
    bus = _Bus(_Raw())
    hb = MasterHeartbeat(bus, node_id=127, period_ms=50)
    hb.start()
    bus.raw = failing = _Raw(fail=True)
    for _ in range(100):  # the control loop calls ensure every cycle
        hb.ensure()
    assert failing.started.wait(5.0)
    _wait_idle(hb)
    for _ in range(100):
        hb.ensure()
    assert failing.started_in == ["master-heartbeat"]


class _FailingVirtualBus(VirtualBus):
    """python-can's virtual bus whose link goes down: send raises ENETDOWN once ``down``."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.down = threading.Event()
        self.sent = threading.Event()

    def send(self, msg, timeout=None):
        if self.down.is_set():
            raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
        super().send(msg, timeout)
        self.sent.set()


def test_a_send_error_ends_pythoncans_heartbeat_thread_quietly(caplog, monkeypatch):
    """Off SocketCAN the task is python-can's thread, which without on_error ends with the
    exception unhandled; the daemon notices the bus itself and restarts the task on reopen."""
    unhandled = []
    monkeypatch.setattr(threading, "excepthook", lambda args: unhandled.append(args.exc_value))
    raw = _FailingVirtualBus(channel="test-heartbeat-down")
    try:
        hb = MasterHeartbeat(_Bus(raw), node_id=0x7F, period_ms=5)
        hb.start()
        assert raw.sent.wait(5.0)
        thread = hb._task.thread
        raw.down.set()
        thread.join(5.0)
        assert not thread.is_alive()
        assert unhandled == []
        assert "master heartbeat stopped: Failed to transmit: Network is down" in caplog.text
    finally:
        raw.shutdown()
