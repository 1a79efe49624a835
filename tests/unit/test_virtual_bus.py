"""The demo's virtual-bus endpoints: frames handled in the sender's thread (InlineVirtualBus),
and the emulator on one answering a SYNC before the master's send returns."""

from __future__ import annotations

import threading

import can
import pytest

from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.virtual import InlineVirtualBus, QuickVirtualBus
from dedc_hil.runtime.demo import DEMO_DRIVE_UNITS, embedded_scenario


def frame(can_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


@pytest.fixture
def channel(request) -> str:
    return f"test-inline-{request.node.name}"


def test_a_frame_is_handled_in_the_senders_thread_before_send_returns(channel):
    inline = InlineVirtualBus(channel=channel)
    plain = can.Bus(interface="virtual", channel=channel)  # python-can's own endpoint sends too
    seen = []
    inline.attach(lambda msg: seen.append((msg.arbitration_id, threading.get_ident())))
    try:
        plain.send(frame(0x80))
        assert seen == [(0x80, threading.get_ident())]
    finally:
        inline.shutdown()
        plain.shutdown()


def test_frames_before_attach_wait_and_recv_works_detached(channel):
    inline = InlineVirtualBus(channel=channel)
    sender = QuickVirtualBus(channel=channel)
    try:
        sender.send(frame(0x701, b"\x00"))  # a boot-up before anyone handles frames
        seen = []
        inline.attach(lambda msg: seen.append(msg.arbitration_id))
        assert seen == [0x701]
        inline.detach()
        sender.send(frame(0x181))
        assert inline.recv(1.0).arbitration_id == 0x181
        assert seen == [0x701]
    finally:
        inline.shutdown()
        sender.shutdown()


def test_two_inline_endpoints_answering_each_other_share_one_lock(channel):
    """A handler's own send reaches the other inline endpoint in the same thread: with a lock
    per endpoint, two threads could each hold one and wait for the other."""
    a, b = InlineVirtualBus(channel=channel), InlineVirtualBus(channel=channel)
    master = QuickVirtualBus(channel=channel)
    got_a, got_b = [], []

    def on_a(msg):
        got_a.append(msg.arbitration_id)
        if msg.arbitration_id == 0x80:
            a.send(frame(0x181))

    def on_b(msg):
        got_b.append(msg.arbitration_id)

    a.attach(on_a)
    b.attach(on_b)
    try:
        assert a.lock is b.lock
        stop = threading.Event()

        def housekeeping():  # b's own thread sending while the master's SYNCs go through a
            while not stop.is_set():
                with b.lock:
                    b.send(frame(0x702, b"\x05"))

        t = threading.Thread(target=housekeeping)
        t.start()
        for _ in range(200):
            master.send(frame(0x80))
        stop.set()
        t.join(5.0)
        assert not t.is_alive()
        assert got_b.count(0x181) == 200 and got_b.count(0x80) == 200
        assert master.recv(1.0) is not None  # the master's own queue got the answers
    finally:
        for bus in (a, b, master):
            bus.shutdown()


def test_emulator_on_an_inline_endpoint_answers_a_sync_before_send_returns(channel):
    from dataclasses import replace

    from sim_device.config import default_config
    from sim_device.emulator import Emulator

    scenario = replace(embedded_scenario(), drive=DEMO_DRIVE_UNITS)
    node_ids = (1, 2, 3)
    master = QuickVirtualBus(channel=channel)
    emulator_bus = InlineVirtualBus(channel=channel)
    cfg = replace(default_config(), node_ids=node_ids, channel=channel, mode="lockstep")
    try:
        with Emulator(cfg, scenario, emulator_bus, mode="lockstep") as emu:
            master.send(frame(0x000, bytes([0x01, 0])))  # NMT: every node OPERATIONAL
            while master.recv(0.0) is not None:  # boot-ups, heartbeats
                pass
            master.send(frame(cia402.SYNC_ID))
            tpdos = []
            while (msg := master.recv(0.0)) is not None:  # nothing waited for: already queued
                if 0x180 <= msg.arbitration_id < 0x200:  # not a heartbeat meanwhile
                    tpdos.append(msg.arbitration_id)
            assert sorted(tpdos) == [cia402.tpdo1_id(n) for n in node_ids]
            assert emu.sync_count == 1
    finally:
        emulator_bus.shutdown()
        master.shutdown()


def test_an_emulator_bug_in_a_handler_stops_the_emulator_not_the_sender(channel, monkeypatch):
    from dataclasses import replace

    from sim_device.config import default_config
    from sim_device.emulator import Emulator, EmulatorState

    scenario = replace(embedded_scenario(), drive=DEMO_DRIVE_UNITS)
    master = QuickVirtualBus(channel=channel)
    emulator_bus = InlineVirtualBus(channel=channel)
    cfg = replace(default_config(), node_ids=(1, 2, 3), channel=channel, mode="lockstep")
    try:
        emu = Emulator(cfg, scenario, emulator_bus, mode="lockstep")

        def broken(msg, now):
            raise ZeroDivisionError("a bug")

        monkeypatch.setattr(emu.frames_in, "on_message", broken)
        emu.start()
        master.send(frame(cia402.SYNC_ID))  # must not raise here
        emu._thread.join(5.0)
        assert emu.state is EmulatorState.FAILED
        assert isinstance(emu.failure, ZeroDivisionError)
    finally:
        emulator_bus.shutdown()
        master.shutdown()


def test_the_quick_endpoint_receives_through_a_simple_queue_in_order(channel):
    """Its receive queue is a queue.SimpleQueue (unbounded, as python-can's default); frames
    from python-can's own endpoint and from another quick one arrive once each, in order;
    an empty receive times out as python-can's does. A bounded queue stays python-can's."""
    import queue

    quick = QuickVirtualBus(channel=channel)
    other = QuickVirtualBus(channel=channel)
    plain = can.Bus(interface="virtual", channel=channel)
    bounded = QuickVirtualBus(channel=channel, rx_queue_size=4)
    assert type(bounded.queue) is queue.Queue
    bounded.shutdown()  # a sender waits while a bounded queue is full
    try:
        assert type(quick.queue) is queue.SimpleQueue and quick.queue in quick.channel
        for i in range(50):
            (plain if i % 2 else other).send(frame(0x180 + i, bytes([i])))
        got = [quick.recv(1.0) for _ in range(50)]
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
            (0x180 + i, bytes([i])) for i in range(50)
        ]
        assert quick.recv(0.01) is None
    finally:
        for bus in (quick, other, plain):
            bus.shutdown()
