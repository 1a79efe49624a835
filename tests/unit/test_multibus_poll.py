"""MultiIO.collect over buses with a descriptor: one poll over their sockets, each frame taken
when it comes whichever bus it is on; the same frames and numbers as bus after bus.

The buses here are python-can buses whose descriptor is readable while a frame is queued (a
socketpair), as a SocketCAN socket is; tests/vcan/test_multibus.py runs the real sockets."""

from __future__ import annotations

import collections
import select
import socket
import threading
import time
from types import SimpleNamespace

import can

from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.bus import BusSettings, FieldBus
from dedc_hil.runtime.buses import MultiIO
from dedc_hil.runtime.cycle import CyclicIO
from tests.integration.test_daemon_support import wait_for

NODES = (1, 2)


class PolledBus(can.BusABC):
    """Frames put by the test; ``fileno`` is readable while one is queued."""

    def __init__(self, channel: str, pollable: bool = True, **kwargs) -> None:
        super().__init__(channel=channel, **kwargs)
        self._r, self._w = socket.socketpair()
        self._r.setblocking(False)
        self._frames: collections.deque[can.Message] = collections.deque()
        self._lock = threading.Lock()
        self._pollable = pollable

    def put(self, msg: can.Message) -> None:
        with self._lock:
            self._frames.append(msg)
            self._w.send(b"\0")

    def fileno(self) -> int:
        return self._r.fileno() if self._pollable else -1

    def _recv_internal(self, timeout):
        if not self._frames:
            select.select([self._r], [], [], timeout)
        with self._lock:
            if not self._frames:
                return None, False
            self._r.recv(1)
            return self._frames.popleft(), False

    def send(self, msg, timeout=None) -> None:
        pass

    def shutdown(self) -> None:
        self._r.close()
        self._w.close()
        super().shutdown()


def _machine(pollable: bool = True):
    units, raws = [], []
    for i, channel in enumerate(("bus-a", "bus-b")):
        raw = PolledBus(channel, pollable)
        bus = FieldBus(
            BusSettings(interface="virtual", channel=channel, node_ids=NODES),
            opener=lambda raw=raw, **kw: raw,
        )
        bus.open()
        cfg = SimpleNamespace(bus=SimpleNamespace(channel=channel))
        io = CyclicIO(bus, NODES)
        units.append(SimpleNamespace(io=io, bus=bus, first=2 * i, node_ids=NODES, cfg=cfg))
        raws.append(raw)
    return MultiIO(units), raws


def _tpdo1(node: int, counts: int) -> can.Message:
    return can.Message(
        arbitration_id=cia402.tpdo1_id(node),
        data=cia402.encode_tpdo1(0x0237, counts, 10 * node),
        is_extended_id=False,
    )


def _emcy(node: int) -> can.Message:
    return can.Message(
        arbitration_id=cia402.emcy_id(node), data=cia402.encode_emcy(0x2310), is_extended_id=False
    )


def test_a_frame_on_bus_b_is_taken_while_bus_a_still_misses_one():
    io, (a, b) = _machine()
    try:
        io.sync()
        a.put(_tpdo1(1, 100))
        b.put(_tpdo1(1, 300))
        b.put(_tpdo1(2, 400))

        def last_of_a() -> None:
            # Bus a's last TPDO comes only once bus b's are taken: waiting on bus a alone
            # (bus after bus) would leave b's queued until the deadline and miss a's.
            if wait_for(lambda: all(t.fresh for t in io.tracks[2:])):
                a.put(_tpdo1(2, 200))

        helper = threading.Thread(target=last_of_a, daemon=True)
        helper.start()
        sample = io.collect(time.monotonic() + 10.0)
        helper.join(10.0)
        assert sample.fresh == (True, True, True, True)
        assert sample.counts == (100, 200, 300, 400)
    finally:
        for r in (a, b):
            r.shutdown()


def test_polled_and_bus_after_bus_give_the_same_sample_and_events():
    results = []
    for pollable in (True, False):
        io, (a, b) = _machine(pollable)
        try:
            io.sync()
            # Bus b: an EMCY, then both TPDOs; bus a: node 2 never answers (held).
            b.put(_emcy(2))
            b.put(_tpdo1(2, 400))
            b.put(_tpdo1(1, 300))
            a.put(_tpdo1(1, 100))
            sample = io.collect(time.monotonic() + 0.05)
            results.append((sample.fresh, sample.torque, io.take_events(), io.tracks))
        finally:
            for r in (a, b):
                r.shutdown()
    (fresh_p, torque_p, events_p, tracks_p), (fresh_t, torque_t, events_t, tracks_t) = results
    assert fresh_p == fresh_t == (True, False, True, True)
    assert torque_p == torque_t
    assert events_p == events_t and [e.kind for e in events_p] == ["emcy"]
    assert [(t.counts, t.missed_total) for t in tracks_p] == [
        (t.counts, t.missed_total) for t in tracks_t
    ]
