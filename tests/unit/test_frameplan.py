"""The compiled frame plan (runtime.frameplan) against the cyclic IO's rules, frame by frame.

The rules, as `runtime.cycle` states them, are written out a second time below as a plain
model (`Rules`): a TPDO's kept values are held whenever it comes; outside a cycle it is
stale; in a cycle its bit is set, a bit seen twice is a duplicate, and the drive is fresh
once every TPDO of its profile is in; a cycle's end counts the drives that were not; a
payload of the wrong size is a bad frame and changes nothing; EMCYs and heartbeats are
events. Random sequences of frames and cycle steps (hypothesis) go to a real `CyclicIO` on a
real `FieldBus` over an in-memory bus and to the model, for profiles that map their objects
in other orders, keep some and not others, and use two TPDOs or two RPDOs; after every step
the tracks, the events, the Sample and the frames sent must be the same.
"""

from __future__ import annotations

import dataclasses
import struct
from collections import deque

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.bus import BusSettings, FieldBus
from dedc_hil.fieldbus.cia402 import FrameError
from dedc_hil.fieldbus.profile import (
    DEFAULT_PROFILE,
    MappedObject,
    PdoSpec,
    codecs,
    load_profile,
)
from dedc_hil.runtime.cycle import CyclicIO, tpdo_ids

NODES = (1, 2, 3)
_FIELD = {0x6041: "statusword", 0x6064: "counts", 0x6077: "torque", 0x606C: "velocity"}


def _profiles():
    base = load_profile(DEFAULT_PROFILE)
    shuffled = dataclasses.replace(  # torque first, an object nobody keeps in the middle
        base,
        tpdo=(
            PdoSpec(
                1,
                (
                    MappedObject(0x6077, "i16"),
                    MappedObject(0x6061, "i8"),
                    MappedObject(0x6064, "i32"),
                    MappedObject(0x6041, "u16"),
                ),
            ),
        ),
        rpdo=(PdoSpec(1, (MappedObject(0x6071, "i16"), MappedObject(0x6040, "u16"))),),
    )
    split = dataclasses.replace(  # two TPDOs (the second with velocity), two RPDOs
        base,
        tpdo=(
            PdoSpec(1, (MappedObject(0x6041, "u16"), MappedObject(0x6064, "i32"))),
            PdoSpec(  # an object nobody keeps at the end
                2,
                (
                    MappedObject(0x606C, "i32"),
                    MappedObject(0x6077, "i16"),
                    MappedObject(0x6061, "i8"),
                ),
            ),
        ),
        rpdo=(
            PdoSpec(1, (MappedObject(0x6040, "u16"),)),
            PdoSpec(2, (MappedObject(0x6071, "i16"),)),
        ),
    )
    return {
        "default": (base,) * 3,
        "mixed": (base, shuffled, split),
        "split": (split,) * 3,
    }


PROFILES = _profiles()


class ListBus:
    """python-can bus stand-in: frames queued by the test, frames sent kept."""

    def __init__(self):
        self.rx: deque[can.Message] = deque()
        self.sent: list[tuple[int, bytes]] = []

    def recv(self, timeout=None):
        return self.rx.popleft() if self.rx else None

    def send(self, msg, timeout=None):
        self.sent.append((msg.arbitration_id, bytes(msg.data)))

    def shutdown(self):
        pass


class Rules:
    """The cyclic IO's rules, plainly (see the module docstring)."""

    def __init__(self, profiles, clock):
        self.clock = clock
        self.tracks = [
            dict(
                statusword=None,
                counts=None,
                torque=0,
                velocity=0,
                fresh=False,
                got=0,
                missed_run=0,
                missed_total=0,
                stale_tpdo=0,
                duplicates=0,
                nmt_state=None,
                last_heartbeat_s=None,
                emcy_total=0,
            )
            for _ in NODES
        ]
        self.tpdo = {}
        self.rpdo = []
        self.n_tpdos = []
        for j, (n, prof) in enumerate(zip(NODES, profiles, strict=True)):
            tx = codecs(prof, "tx", n)
            self.n_tpdos.append(len(tx))
            for bit, c in enumerate(tx):
                self.tpdo[c.cob_id] = (j, bit, c)
            self.rpdo.append(codecs(prof, "rx", n))
        self.velocity = any(c.keys.count(0x606C) for _, _, c in self.tpdo.values())
        self.in_cycle = False
        self.events = []

    def frame(self, msg):
        can_id, data = msg.arbitration_id, bytes(msg.data)
        if can_id in self.tpdo:
            j, bit, c = self.tpdo[can_id]
            t = self.tracks[j]
            if len(data) != c.struct.size:
                self.events.append((NODES[j], "bad_frame"))
                return
            for key, value in zip(c.keys, c.struct.unpack(data), strict=True):
                if key in _FIELD:
                    t[_FIELD[key]] = value
            if not self.in_cycle:
                t["stale_tpdo"] += 1
                return
            if t["got"] & (1 << bit):
                t["duplicates"] += 1
            t["got"] |= 1 << bit
            if t["got"] == (1 << self.n_tpdos[j]) - 1:
                t["fresh"] = True
            return
        for j, n in enumerate(NODES):
            t = self.tracks[j]
            if can_id == cia402.emcy_id(n):
                try:
                    code, reg, _ = cia402.decode_emcy(data)
                except FrameError:
                    self.events.append((n, "bad_frame"))
                    return
                t["emcy_total"] += 1
                self.events.append((n, "emcy", code, reg))
                return
            if can_id == cia402.heartbeat_id(n):
                try:
                    state = cia402.decode_heartbeat(data)
                except FrameError:
                    self.events.append((n, "bad_frame"))
                    return
                t["last_heartbeat_s"] = self.clock.now
                if state != t["nmt_state"]:
                    if t["nmt_state"] is not None or state != cia402.NmtState.OPERATIONAL:
                        self.events.append((n, "nmt", state))
                    t["nmt_state"] = state
                return

    def sync(self):
        for t in self.tracks:
            t["fresh"], t["got"] = False, 0
        self.in_cycle = True

    def collect(self, queue: deque, want):
        def outstanding():
            return sum(w and not t["fresh"] for t, w in zip(self.tracks, want, strict=True))

        while outstanding() and queue:
            self.frame(queue.popleft())
        self.in_cycle = False
        for t in self.tracks:
            if t["fresh"]:
                t["missed_run"] = 0
            else:
                t["missed_run"] += 1
                t["missed_total"] += 1
        held = [t["counts"] for t in self.tracks]
        return (
            tuple(t["statusword"] for t in self.tracks),
            None if None in held else held,
            tuple(t["torque"] for t in self.tracks),
            tuple(t["fresh"] for t in self.tracks),
            [t["velocity"] for t in self.tracks] if self.velocity else None,
        )

    def command(self, words, torques):
        """Frames sent, then the error (None) - one drive's RPDOs after another."""
        sent = []
        for rpdos, w, q in zip(self.rpdo, words, torques, strict=True):
            values = {0x6040: int(w), 0x6071: int(q)}
            for c in rpdos:
                try:
                    sent.append((c.cob_id, c.struct.pack(*[values[k] for k in c.keys])))
                except struct.error:
                    return sent, FrameError
        return sent, None


class Clock:
    now = 100.0

    def __call__(self):
        return self.now


def _ids(profiles):
    tx = list(tpdo_ids(NODES, profiles))
    other = [cia402.emcy_id(n) for n in NODES] + [cia402.heartbeat_id(n) for n in NODES]
    return tx, other + [0x581, 0x7F0, cia402.SYNC_ID]  # an SDO response, a stranger, SYNC


def _frame_strategy(profiles):
    tx, other = _ids(profiles)
    size = {
        c.cob_id: c.size for p, n in zip(profiles, NODES, strict=True) for c in codecs(p, "tx", n)
    }
    good_tpdo = st.sampled_from(tx).flatmap(
        lambda cob: st.binary(min_size=size[cob], max_size=size[cob]).map(lambda d: (cob, d))
    )
    any_frame = st.tuples(st.sampled_from(tx + other), st.binary(max_size=8))
    heartbeat = st.tuples(
        st.sampled_from([cia402.heartbeat_id(n) for n in NODES]),
        st.sampled_from([b"\x05", b"\x7f", b"\x04"]),
    )
    return st.one_of(good_tpdo, good_tpdo, good_tpdo, any_frame, heartbeat)


def _steps(profiles):
    frames = st.lists(_frame_strategy(profiles), max_size=8)
    want = st.one_of(st.none(), st.tuples(st.booleans(), st.booleans(), st.booleans()))
    torque = st.integers(-40000, 40000)
    word = st.sampled_from([0x0F, 0x06, 0x1_0000])
    return st.lists(
        st.one_of(
            st.tuples(st.just("frames"), frames),
            st.tuples(st.just("drain"), st.none()),
            st.tuples(st.just("sync"), st.none()),
            st.tuples(st.just("collect"), want),
            st.tuples(
                st.just("command"),
                st.tuples(st.tuples(word, word, word), st.tuples(torque, torque, torque)),
            ),
        ),
        max_size=30,
    )


def _track_state(t) -> dict:
    return {
        f.name: getattr(t, f.name)
        for f in dataclasses.fields(t)
        if f.name not in ("node_id", "all_tpdos")
    }


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_frame_plan_follows_the_rules(name):
    profiles = PROFILES[name]

    size = {
        c.cob_id: c.size for p, n in zip(profiles, NODES, strict=True) for c in codecs(p, "tx", n)
    }
    twice = [(0x181, bytes(size[0x181]))] * 2  # a duplicate in the cycle, before the others
    rest = [(cob, bytes(size[cob])) for cob in size if cob != 0x181]

    @settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(_steps(profiles))
    @example([("sync", None), ("frames", twice + rest), ("collect", None)])
    def run(steps):
        stub, clock = ListBus(), Clock()
        settings_ = BusSettings(
            interface="virtual", channel="plan", node_ids=NODES, tpdo_ids=tpdo_ids(NODES, profiles)
        )
        bus = FieldBus(settings_, opener=lambda **_: stub)
        bus.open()
        io = CyclicIO(bus, NODES, clock=clock, profiles=profiles)
        rules = Rules(profiles, clock)
        for k, (op, arg) in enumerate(steps):
            clock.now += 0.001
            if op == "frames":
                for cob, data in arg:
                    stub.rx.append(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
                continue
            if op == "drain":
                queued = list(stub.rx)
                io.drain()
                rules.in_cycle = False
                for msg in queued:
                    rules.frame(msg)
            elif op == "sync":
                io.sync()
                rules.sync()
                assert stub.sent.pop() == (cia402.SYNC_ID, b"")
            elif op == "collect":
                model_queue = deque(stub.rx)
                sample = io.collect(0.0, arg)  # a deadline past: only what is queued
                want = arg if arg is not None else (True,) * 3
                expected = rules.collect(model_queue, want)
                assert len(stub.rx) == len(model_queue), k
                got = (
                    sample.statusword,
                    None if sample.counts is None else list(sample.counts),
                    sample.torque,
                    sample.fresh,
                    None if sample.velocity is None else list(sample.velocity),
                )
                assert got == expected, k
            else:
                words, torques = arg
                sent, error = rules.command(words, torques)
                before = len(stub.sent)
                if error is None:
                    assert io.command(list(words), np.array(torques)) == len(sent)
                else:
                    with pytest.raises(FrameError):
                        io.command(list(words), np.array(torques))
                assert stub.sent[before:] == sent, k
                del stub.sent[before:]
            for j, t in enumerate(io.tracks):
                assert _track_state(t) == rules.tracks[j], (k, op, j)
            events = [
                (e.node_id, e.kind)
                + ((e.code, e.register) if e.kind == "emcy" else ())
                + ((e.code,) if e.kind == "nmt" else ())
                for e in io.take_events()
            ]
            assert events == rules.events, k
            rules.events = []

    run()


def test_a_bad_tpdo_names_the_pdo_and_its_size():
    stub = ListBus()
    bus = FieldBus(
        BusSettings(interface="virtual", channel="plan", node_ids=NODES), opener=lambda **_: stub
    )
    bus.open()
    io = CyclicIO(bus, NODES)
    stub.rx.append(can.Message(arbitration_id=0x182, data=b"\x00\x01", is_extended_id=False))
    io.drain()
    (event,) = io.take_events()
    assert (event.node_id, event.kind) == (2, "bad_frame")
    assert event.detail == "PDO 0x182 carries 8 bytes, got 2"
