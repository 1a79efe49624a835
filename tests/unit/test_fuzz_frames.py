"""Bad frames, fuzzed (hypothesis): the CiA 402 decoders, the daemon's cyclic IO and the SDO
client against random and mutated frames, and the control core against extreme positions.

The rules: a decoder returns values in their field's range or raises FrameError, nothing else;
the cyclic IO never raises on any frame (every id, both id widths, any DLC) and turns a bad one
into a counted `bad_frame` event; whatever the drives report, a command stays a finite number
within the limit (no NaN or inf reaches an RPDO); the SDO client turns any answer into a
value or a one-line BringupError naming drive and step.
"""

from __future__ import annotations

import dataclasses
import itertools
import threading

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from dedc_hil.compose import controller_params
from dedc_hil.config import load_scenario
from dedc_hil.control import controller as ctl
from dedc_hil.control import units
from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.bringup import Bringup, BringupError, BringupSettings
from dedc_hil.fieldbus.bus import BusSettings, FieldBus
from dedc_hil.fieldbus.cia402 import FrameError
from dedc_hil.runtime.cycle import CyclicIO
from tests.integration.test_daemon_support import HIL_FIG9C, REPO

payloads = st.binary(min_size=0, max_size=64)
_channels = itertools.count()


@settings(max_examples=500)
@given(payloads)
def test_decoders_return_in_range_or_raise_frame_error(data):
    for decode, check in (
        (cia402.decode_tpdo1, lambda v: 0 <= v[0] <= 0xFFFF and -(2**31) <= v[1] < 2**31),
        (cia402.decode_rpdo1, lambda v: 0 <= v[0] <= 0xFFFF and -32768 <= v[1] <= 32767),
        (cia402.decode_emcy, lambda v: 0 <= v[0] <= 0xFFFF and len(v[2]) == 5),
        (cia402.decode_heartbeat, lambda v: 0 <= v <= 0x7F),
        (cia402.decode_nmt, lambda v: len(v) == 2),
        (cia402.decode_sync, lambda v: v is None or 1 <= v <= 240),
    ):
        try:
            value = decode(data)
        except FrameError as exc:
            assert "\n" not in str(exc)
            continue
        assert check(value), (decode.__name__, data, value)


@settings(max_examples=300)
@given(st.integers(), st.integers(), st.integers())
def test_encoders_refuse_out_of_range_instead_of_wrapping(sw, counts, torque):
    try:
        data = cia402.encode_tpdo1(sw, counts, torque)
    except FrameError:
        assert not (0 <= sw <= 0xFFFF and -(2**31) <= counts < 2**31 and -32768 <= torque < 32768)
        return
    assert cia402.decode_tpdo1(data) == (sw, counts, torque)


frames = st.builds(
    lambda ext, can_id, data: can.Message(
        arbitration_id=can_id & (0x1FFFFFFF if ext else 0x7FF),
        is_extended_id=ext,
        data=data,
    ),
    st.booleans(),
    st.integers(0, 0x1FFFFFFF),
    st.binary(max_size=8),
)


class _ListBus(can.BusABC):
    """A python-can bus that hands out a list of frames (and swallows sends)."""

    def __init__(self, frames_in, **kwargs):
        super().__init__(channel="fuzz", **kwargs)
        self._frames = list(frames_in)

    def _recv_internal(self, timeout):
        return (self._frames.pop(0) if self._frames else None), False

    def send(self, msg, timeout=None):
        pass


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frames, max_size=40), st.sampled_from([(1, 2, 3), (5,), (1, 127)]))
def test_cyclic_io_takes_any_frame_and_counts_the_bad_ones(msgs, node_ids):
    """Every id, both widths, any DLC, through FieldBus (its id check) and CyclicIO."""
    bus = FieldBus(
        BusSettings(interface="virtual", channel="fuzz", node_ids=node_ids),
        opener=lambda **kw: _ListBus(msgs),
    )
    bus.open()
    io = CyclicIO(bus, node_ids)
    io.sync()
    sample = io.collect(0.0)
    io.drain()
    ours = {cia402.tpdo1_id(n) for n in node_ids}
    tpdos = [m for m in msgs if not m.is_extended_id and m.arbitration_id in ours]
    good = [m for m in tpdos if len(m.data) == cia402.TPDO1_LEN]
    bad_events = [e for e in io.take_events() if e.kind == "bad_frame"]
    assert len(bad_events) >= len(tpdos) - len(good)  # every short/long TPDO is reported
    for t in io.tracks:
        assert t.counts is None or -(2**31) <= t.counts < 2**31
    assert sample.counts is None or all(type(c) is int for c in sample.counts)
    c = bus.counters
    assert c.rx_frames + c.rx_ignored == len(msgs)
    bus.close()


_SCENARIO = load_scenario(HIL_FIG9C)
_SCENARIO = dataclasses.replace(
    _SCENARIO, controller=dataclasses.replace(_SCENARIO.controller, current_limit_A=5.0)
)
_P = controller_params(_SCENARIO)
_CPR = _SCENARIO.drive.encoder_counts_per_rev


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.lists(st.integers(-(2**31), 2**31 - 1), min_size=3, max_size=3),
        min_size=1,
        max_size=60,
    )
)
def test_no_position_sequence_makes_a_command_non_finite_or_past_the_limit(seq):
    """Encoder readings anywhere in int32, jumping arbitrarily (wraps included), through the
    daemon's path (unwrap, counts -> rad, the core, per-mille): every command is a finite
    current within the limit and an int16-encodable per-mille target."""
    p = _P
    unwrap = units.PositionUnwrapper(3)
    state = None
    n_max = np.asarray(p.per_mille_max)
    for counts in seq:
        y = units.counts_to_rad(unwrap.update(np.array(counts, dtype=np.int64)), _CPR)
        if state is None:
            state = ctl.initial_state(p, y)
        state, out = ctl.step(p, state, y)
        assert np.all(np.isfinite(out.u))
        assert np.all(np.abs(out.u) <= np.asarray(p.current_limit_A) + 1e-9)
        tt = np.asarray(out.target_torque)
        assert np.all(np.abs(tt) <= n_max)
        for v in tt:
            cia402.encode_rpdo1(0x0F, int(v))  # raises FrameError if not int16


# -- the SDO client against a drive that answers anything ------------------------------------


sdo_answers = st.one_of(
    st.binary(min_size=0, max_size=8),
    # mutated valid answers: upload response of 4 bytes, with one byte changed
    st.tuples(st.integers(0, 7), st.integers(0, 255)).map(
        lambda ij: bytes(
            b if k != ij[0] else ij[1]
            for k, b in enumerate(bytes([0x43, 0x41, 0x60, 0x00, 0x27, 0x02, 0, 0]))
        )
    ),
)


@pytest.fixture(scope="module")
def eds():
    return str(REPO / "config" / "drive.eds")


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.lists(sdo_answers, min_size=1, max_size=3))
# Found by this test: a 1-byte expedited upload of the u16 0x6041 (canopen's ObjectDictionaryError)
@example([b"OA`\x00\x00\x00\x00\x00"])
def test_sdo_client_turns_any_answer_into_a_value_or_a_bringup_error(eds, answers):
    queue = list(answers)
    b, _, close = _pump_rig(eds, lambda: queue.pop(0) if queue else None, sdo_timeout_s=0.05)
    try:
        with b.pump():
            try:
                value = b.read(2, 0x6041, 0, "statusword 0x6041")
            except BringupError as exc:
                text = str(exc)
                assert text.startswith("drive node 2: statusword 0x6041: ") and "\n" not in text
            else:
                assert 0 <= value <= 0xFFFF
            try:
                b.write(2, 0x6040, 0, 0x0F, "controlword 0x6040")
            except BringupError as exc:
                assert str(exc).startswith("drive node 2: controlword 0x6040: write 0xf: ")
    finally:
        close()


def _frame(can_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


STATUSWORD_0250 = bytes([0x4B, 0x41, 0x60, 0x00, 0x50, 0x02, 0, 0])  # 0x6041 = 0x0250


def _pump_rig(eds: str, answer=None, sdo_timeout_s: float = 0.2):
    """A Bringup of node 2 on a fresh virtual channel, the drive's end of it, and a
    responder that answers each SDO request with ``answer()`` (None: no answer), and a
    ``close`` for all three."""
    channel = f"fuzz-pump-{next(_channels)}"
    bus = FieldBus(BusSettings(interface="virtual", channel=channel, node_ids=(2,)))
    bus.open()
    drive = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()

    def respond():
        while not stop.is_set():
            msg = drive.recv(0.01)
            data = answer() if msg is not None and msg.arbitration_id == 0x602 and answer else None
            if data is not None:
                drive.send(_frame(0x582, data))

    t = threading.Thread(target=respond, daemon=True)
    t.start()
    b = Bringup(
        bus,
        BringupSettings(node_ids=(2,), eds_path=eds, sdo_timeout_s=sdo_timeout_s, sdo_retries=0),
    )

    def close():
        stop.set()
        t.join(1.0)
        drive.shutdown()
        bus.close()

    return b, drive, close


def test_a_heartbeat_of_two_bytes_is_counted_and_the_pump_goes_on(eds, caplog):
    """A 2-byte frame on 0x702 (a padded heartbeat, an "extended boot-up") during bring-up:
    dropped, counted and warned of; the boot-up after it is seen and SDO still answers
    (before: the FrameError ended the pump thread, and every SDO step after failed as "no
    SDO answer")."""
    b, drive, close = _pump_rig(eds, lambda: STATUSWORD_0250)
    try:
        with caplog.at_level("WARNING", logger="dedc_hil.fieldbus.bringup"), b.pump() as pump:
            drive.send(_frame(0x702, b"\x00\x00"))
            drive.send(_frame(0x702, b"\x00"))  # the real boot-up
            assert pump.wait_for(2, lambda w: w.bootups == 1, 2.0)
            assert pump._thread.is_alive() and pump.error is None
            assert pump.bad_frames == 1
            assert b.read(2, 0x6041, 0, "statusword 0x6041") == 0x0250
    finally:
        close()
    assert [r.getMessage() for r in caplog.records] == [
        "bus pump: frame 0x702 of 2 bytes dropped: FrameError: heartbeat carries 1 bytes, got 2"
    ]


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    st.lists(
        st.tuples(st.sampled_from([0x082, 0x182, 0x582, 0x702]), st.binary(max_size=8)),
        min_size=1,
        max_size=6,
    )
)
@example([(0x702, b"\x00\x00")])  # the review's: decode_heartbeat's FrameError
# Found by this test: an empty EMCY went past the watch to canopen's EMCY consumer, whose
# struct.error ended the pump as well.
@example([(0x082, b"")])
def test_no_frame_of_a_drive_ends_the_bring_up_pump(eds, frames):
    """Any payload on node 2's EMCY, TPDO1, SDO response or heartbeat id: the pump (canopen's
    handlers of the node included, e.g. its EMCY consumer) takes the next frame, a boot-up."""
    b, drive, close = _pump_rig(eds)
    try:
        with b.pump() as pump:
            for can_id, data in frames:
                drive.send(_frame(can_id, data))
            # boot-ups among them: 1 byte, state 0 (bit 7, the guarding toggle, aside)
            before = sum(1 for i, d in frames if i == 0x702 and len(d) == 1 and not d[0] & 0x7F)
            drive.send(_frame(0x702, b"\x00"))
            assert pump.wait_for(2, lambda w: w.bootups > before, 2.0)
            assert pump._thread.is_alive() and pump.error is None
    finally:
        close()
