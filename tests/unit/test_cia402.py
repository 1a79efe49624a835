"""The CiA 402 tables and the frame codecs against the standard (and canopen's p402 tables)."""

from __future__ import annotations

import struct
from pathlib import Path

import cantools
import pytest
from canopen.emcy import EMCY_STRUCT as CANOPEN_EMCY_STRUCT
from canopen.profiles.p402 import OperationMode
from canopen.profiles.p402 import State402 as CanopenState402
from hypothesis import given, settings
from hypothesis import strategies as st

from dedc_hil.fieldbus import cia402, profile
from dedc_hil.fieldbus.cia402 import (
    COMMANDS,
    DEVICE_TRANSITIONS,
    STATUSWORD,
    SW_MASK,
    TRANSITIONS,
    Command,
    Controlword,
    FrameError,
    Function,
    NmtCommand,
    NmtState,
    State402,
    decode_command,
    device_step,
    state_from_statusword,
)

S = State402
u16 = st.integers(0, 0xFFFF)
i16 = st.integers(-(1 << 15), (1 << 15) - 1)
i32 = st.integers(-(1 << 31), (1 << 31) - 1)


# -- statusword ------------------------------------------------------------------------------


def test_sw_mask_is_canopens_table():
    assert {s.value: mv for s, mv in SW_MASK.items()} == CanopenState402.SW_MASK


# CiA 402 table "state coding", bits 6..0 as the standard prints them (x = don't care).
STATE_CODING = {
    S.NOT_READY_TO_SWITCH_ON: "0xx0000",
    S.SWITCH_ON_DISABLED: "1xx0000",
    S.READY_TO_SWITCH_ON: "01x0001",
    S.SWITCHED_ON: "01x0011",
    S.OPERATION_ENABLED: "01x0111",
    S.QUICK_STOP_ACTIVE: "00x0111",
    S.FAULT_REACTION_ACTIVE: "0xx1111",
    S.FAULT: "0xx1000",
}


def _mask_value(pattern: str) -> tuple[int, int]:
    bits = pattern[::-1]  # bit 0 first
    mask = sum(1 << i for i, b in enumerate(bits) if b != "x")
    value = sum(1 << i for i, b in enumerate(bits) if b == "1")
    return mask, value


def test_sw_mask_is_cia402_state_coding():
    assert {s: _mask_value(p) for s, p in STATE_CODING.items()} == SW_MASK


def test_statusword_values_of_cia402_state_coding():
    for state, pattern in STATE_CODING.items():
        mask, value = _mask_value(pattern)
        assert STATUSWORD[state] & mask == value, state


@pytest.mark.parametrize("state", list(S))
def test_each_reported_statusword_decodes_to_its_state(state):
    sw = STATUSWORD[state]
    assert state_from_statusword(sw) is state
    # remote, warning, internal limit, target reached, mode bits never change the state
    extra = 0x0200 | 0x0080 | 0x0800 | 0x0400 | 0x1000 | 0x2000 | 0x0010
    assert state_from_statusword(sw | extra) is state


def test_state_masks_never_overlap():
    for sw in range(0x80):  # the masks cover bits 0-6 only
        matches = [s for s, (m, v) in SW_MASK.items() if sw & m == v]
        assert len(matches) <= 1, (hex(sw), matches)


def test_design_md_masks():
    assert cia402.is_operation_enabled(0x0027) and cia402.is_operation_enabled(0x1237)
    assert not cia402.is_operation_enabled(0x0023)
    assert cia402.is_fault(0x0008) and cia402.is_fault(0x0218)
    assert not cia402.is_fault(0x000F)  # fault reaction active is not (yet) fault


def test_unknown_statusword():
    assert state_from_statusword(0x0001) is None


# -- controlword -----------------------------------------------------------------------------


def test_controlword_values_of_design_md():
    assert Controlword.SHUTDOWN == 0x06
    assert Controlword.SWITCH_ON == 0x07
    assert Controlword.ENABLE_OPERATION == 0x0F
    assert Controlword.QUICK_STOP == 0x02
    assert Controlword.FAULT_RESET == 0x80
    assert Controlword.DISABLE_VOLTAGE == 0x00


def test_master_transitions_are_canopens_table():
    ours = {(a.value, b.value): int(cw) for (a, b), cw in TRANSITIONS.items()}
    automatic = {
        ("NOT READY TO SWITCH ON", "SWITCH ON DISABLED"),
        ("START", "NOT READY TO SWITCH ON"),
        ("FAULT REACTION ACTIVE", "FAULT"),
    }
    theirs = {k: v for k, v in CanopenState402.TRANSITIONTABLE.items() if k not in automatic}
    assert ours == theirs


@pytest.mark.parametrize("pair", list(TRANSITIONS))
def test_device_obeys_every_master_transition(pair):
    current, target = pair
    previous = 0x00  # a fault reset needs bit 7 clear before it
    assert device_step(current, TRANSITIONS[pair], previous) is target


def test_command_coding_of_cia402():
    # CiA 402 table "command coding": bits 7, 3, 2, 1, 0 (x = don't care)
    cases = {
        Command.SHUTDOWN: ["0xxx x110"],
        Command.SWITCH_ON: ["0xxx 0111"],
        Command.ENABLE_OPERATION: ["0xxx 1111"],
        Command.DISABLE_VOLTAGE: ["0xxx xx0x"],
        Command.QUICK_STOP: ["0xxx x01x"],
        Command.FAULT_RESET: ["1xxx xxxx"],
    }
    for command, patterns in cases.items():
        for pattern in patterns:
            bits = pattern.replace(" ", "")
            for value in range(256):
                if all(b == "x" or int(b) == (value >> (7 - i)) & 1 for i, b in enumerate(bits)):
                    assert decode_command(value) is command, (hex(value), command)


@given(u16)
def test_every_controlword_decodes_and_upper_bits_do_not_matter(cw):
    # bits 4-6 (mode specific) and 8-15 (halt, mode, vendor) do not change the power command
    assert decode_command(cw) is decode_command(cw & 0x8F)


def test_commands_table_is_exhaustive_and_disjoint():
    for value in range(256):
        hits = [c for c, m, v in COMMANDS if value & m == v]
        assert len(hits) == 1, (hex(value), hits)


def test_fault_reset_acts_on_the_rising_edge_only():
    assert device_step(S.FAULT, 0x80, 0x00) is S.SWITCH_ON_DISABLED
    assert device_step(S.FAULT, 0x80, 0x80) is S.FAULT  # held high: no second reset
    assert device_step(S.FAULT, 0x0F, 0x00) is S.FAULT  # only a reset leaves FAULT
    assert device_step(S.OPERATION_ENABLED, 0x80, 0x0F) is S.OPERATION_ENABLED


def test_enable_from_ready_to_switch_on_in_one_word():
    assert device_step(S.READY_TO_SWITCH_ON, 0x0F, 0x06) is S.OPERATION_ENABLED


def test_quick_stop_stays_and_returns():
    assert device_step(S.OPERATION_ENABLED, 0x02, 0x0F) is S.QUICK_STOP_ACTIVE
    assert device_step(S.QUICK_STOP_ACTIVE, 0x02, 0x02) is S.QUICK_STOP_ACTIVE
    assert device_step(S.QUICK_STOP_ACTIVE, 0x0F, 0x02) is S.OPERATION_ENABLED  # 16
    assert device_step(S.QUICK_STOP_ACTIVE, 0x00, 0x02) is S.SWITCH_ON_DISABLED  # 12


def test_automatic_states_ignore_the_controlword():
    for cw in range(256):
        assert device_step(S.NOT_READY_TO_SWITCH_ON, cw, 0) is S.NOT_READY_TO_SWITCH_ON
        assert device_step(S.FAULT_REACTION_ACTIVE, cw, 0) is S.FAULT_REACTION_ACTIVE


def test_device_transitions_target_states_only_the_standard_allows():
    for (state, _), new in DEVICE_TRANSITIONS.items():
        assert new is not S.FAULT and new is not S.NOT_READY_TO_SWITCH_ON
        assert state not in cia402.AUTOMATIC


@pytest.mark.parametrize(
    "start",
    [S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.QUICK_STOP_ACTIVE, S.FAULT],
)
def test_canopen_path_finding_brings_our_device_to_operation_enabled(start):
    """canopen's BaseNode402.state setter, step by step, against our device table."""
    state, previous = start, 0x00
    for _ in range(6):
        if state is S.OPERATION_ENABLED:
            break
        target = "OPERATION ENABLED"
        if (state.value, target) not in CanopenState402.TRANSITIONTABLE:
            target = CanopenState402.next_state_indirect(state.value)
        cw = CanopenState402.TRANSITIONTABLE[(state.value, target)]
        state, previous = device_step(state, cw, previous), cw
        assert state.value == target
    assert state is S.OPERATION_ENABLED


def test_next_controlword_walks_to_operation_enabled():
    walk = []
    state = S.SWITCH_ON_DISABLED
    while (cw := cia402.next_controlword(state, S.OPERATION_ENABLED)) is not None:
        walk.append(cw)
        state = device_step(state, cw, walk[-2] if len(walk) > 1 else 0)
    assert walk == [0x06, 0x07, 0x0F]
    assert cia402.next_controlword(S.FAULT, S.OPERATION_ENABLED) == 0x80
    assert cia402.next_controlword(S.FAULT_REACTION_ACTIVE, S.OPERATION_ENABLED) is None


def test_modes_match_canopen():
    assert cia402.OpMode.CYCLIC_SYNC_TORQUE == OperationMode.CYCLIC_SYNCHRONOUS_TORQUE == 10
    bit = cia402.SUPPORTED_MODE_BIT[cia402.OpMode.CYCLIC_SYNC_TORQUE]
    assert bit == OperationMode.SUPPORTED["CYCLIC SYNCHRONOUS TORQUE"] == 0x200
    assert cia402.DEVICE_TYPE_SERVO_402 & 0xFFFF == 402


# -- PDO codecs ------------------------------------------------------------------------------


@given(u16, i32, i16)
def test_tpdo1_roundtrip_and_layout(sw, pos, torque):
    data = cia402.encode_tpdo1(sw, pos, torque)
    assert len(data) == 8
    assert cia402.decode_tpdo1(data) == (sw, pos, torque)
    assert data[0:2] == sw.to_bytes(2, "little")
    assert data[2:6] == pos.to_bytes(4, "little", signed=True)
    assert data[6:8] == torque.to_bytes(2, "little", signed=True)


@given(u16, i16)
def test_rpdo1_roundtrip_and_layout(cw, torque):
    data = cia402.encode_rpdo1(cw, torque)
    assert data == cw.to_bytes(2, "little") + torque.to_bytes(2, "little", signed=True)
    assert cia402.decode_rpdo1(data) == (cw, torque)


@pytest.mark.parametrize("n", [0, 1, 3, 5, 7, 9])
def test_tpdo1_wrong_length(n):
    with pytest.raises(FrameError, match="TPDO1 carries 8 bytes"):
        cia402.decode_tpdo1(bytes(n))


@pytest.mark.parametrize("n", [0, 2, 3, 5, 8])
def test_rpdo1_wrong_length(n):
    with pytest.raises(FrameError, match="RPDO1 carries 4 bytes"):
        cia402.decode_rpdo1(bytes(n))


@pytest.mark.parametrize(
    "args",
    [(0x10000, 0, 0), (-1, 0, 0), (0, 1 << 31, 0), (0, 0, 1 << 15), (0, 0, -(1 << 15) - 1)],
)
def test_tpdo1_out_of_range(args):
    with pytest.raises(FrameError):
        cia402.encode_tpdo1(*args)


def test_rpdo1_out_of_range():
    with pytest.raises(FrameError, match="target torque"):
        cia402.encode_rpdo1(0x0F, 40000)
    assert issubclass(FrameError, ValueError)


# -- SYNC, NMT, EMCY, heartbeat ----------------------------------------------------------------


def test_sync():
    assert cia402.encode_sync() == b""
    assert cia402.encode_sync(17) == b"\x11"
    assert cia402.decode_sync(b"") is None
    assert cia402.decode_sync(b"\xf0") == 240
    for bad in (b"\x00", b"\xf1", b"\x01\x02"):
        with pytest.raises(FrameError):
            cia402.decode_sync(bad)
    with pytest.raises(FrameError):
        cia402.encode_sync(0)
    assert cia402.next_sync_counter(240) == 1
    assert cia402.next_sync_counter(5) == 6
    assert cia402.next_sync_counter(10, overflow=10) == 1


def test_nmt():
    assert cia402.encode_nmt(NmtCommand.START, 2) == b"\x01\x02"
    assert cia402.encode_nmt(0x81) == b"\x81\x00"
    assert cia402.decode_nmt(b"\x82\x03") == (0x82, 3)
    with pytest.raises(FrameError):
        cia402.encode_nmt(0x03, 1)
    with pytest.raises(FrameError):
        cia402.encode_nmt(0x01, 128)
    with pytest.raises(FrameError):
        cia402.decode_nmt(b"\x01")


def test_nmt_state_machine_table():
    t = cia402.NMT_TRANSITIONS
    assert t[(NmtState.PRE_OPERATIONAL, NmtCommand.START)] is NmtState.OPERATIONAL
    assert t[(NmtState.OPERATIONAL, NmtCommand.STOP)] is NmtState.STOPPED
    assert t[(NmtState.STOPPED, NmtCommand.ENTER_PRE_OPERATIONAL)] is NmtState.PRE_OPERATIONAL
    assert t[(NmtState.STOPPED, NmtCommand.RESET_NODE)] is NmtState.INITIALISING
    assert t[(NmtState.OPERATIONAL, NmtCommand.RESET_COMMUNICATION)] is NmtState.INITIALISING
    assert [s.value for s in NmtState] == [0x00, 0x04, 0x05, 0x7F]


def test_heartbeat():
    assert cia402.encode_heartbeat(NmtState.OPERATIONAL) == b"\x05"
    assert cia402.encode_heartbeat(0) == b"\x00"  # boot-up
    assert cia402.decode_heartbeat(b"\x85") == 0x05  # toggle bit of node guarding masked
    with pytest.raises(FrameError):
        cia402.decode_heartbeat(b"")
    with pytest.raises(ValueError):
        cia402.encode_heartbeat(3)


@given(u16, st.integers(0, 255), st.binary(max_size=5))
def test_emcy_roundtrip_and_canopens_layout(code, register, vendor):
    data = cia402.encode_emcy(code, register, vendor)
    assert len(data) == 8
    padded = vendor.ljust(5, b"\x00")
    assert cia402.decode_emcy(data) == (code, register, padded)
    assert CANOPEN_EMCY_STRUCT.unpack(data) == (code, register, padded)


def test_emcy_errors():
    with pytest.raises(FrameError):
        cia402.encode_emcy(0x10000)
    with pytest.raises(FrameError):
        cia402.encode_emcy(0x1000, 0, b"123456")
    with pytest.raises(FrameError):
        cia402.decode_emcy(bytes(7))


def test_emcy_codes_of_cia301_and_cia402():
    E = cia402.EmcyCode
    assert (E.CONTINUOUS_OVER_CURRENT, E.INCREMENTAL_SENSOR_1, E.FOLLOWING_ERROR) == (
        0x2310,
        0x7305,
        0x8611,
    )
    assert (E.HEARTBEAT, E.PDO_LENGTH, E.SYNC_LENGTH, E.RPDO_TIMEOUT) == (
        0x8130,
        0x8210,
        0x8240,
        0x8250,
    )


def test_sdo_abort_codes_of_cia301():
    A = cia402.SdoAbort
    assert A.OBJECT_MISSING == 0x06020000
    assert A.SUBINDEX_MISSING == 0x06090011
    assert A.READ_ONLY == 0x06010002
    assert A.WRITE_ONLY == 0x06010001
    assert A.LENGTH_MISMATCH == 0x06070010
    assert A.VALUE_INVALID == 0x06090030


# -- COB-IDs ---------------------------------------------------------------------------------


def test_cob_ids():
    assert cia402.tpdo1_id(1) == 0x181
    assert cia402.rpdo1_id(3) == 0x203
    assert cia402.emcy_id(2) == 0x082
    assert cia402.sdo_rx_id(1) == 0x601
    assert cia402.sdo_tx_id(1) == 0x581
    assert cia402.heartbeat_id(127) == 0x77F
    for bad in (0, 128):
        with pytest.raises(ValueError):
            cia402.tpdo1_id(bad)


def test_split_cob_id():
    assert cia402.split_cob_id(0x000) == (Function.NMT, 0)
    assert cia402.split_cob_id(0x080) == (Function.SYNC, 0)
    assert cia402.split_cob_id(0x081) == (Function.EMCY, 1)
    assert cia402.split_cob_id(0x182) == (Function.TPDO1, 2)
    assert cia402.split_cob_id(0x203) == (Function.RPDO1, 3)
    assert cia402.split_cob_id(0x5FF) == (Function.SDO_TX, 0x7F)
    assert cia402.split_cob_id(0x601) == (Function.SDO_RX, 1)
    assert cia402.split_cob_id(0x701) == (Function.HEARTBEAT, 1)
    assert cia402.split_cob_id(0x7E5) is None  # LSS
    assert cia402.split_cob_id(0x100) is None  # TIME


def test_cob_id_bases_of_cia301_predefined_connection_set():
    assert (cia402.NMT_ID, cia402.SYNC_ID, cia402.EMCY_BASE) == (0x000, 0x080, 0x080)
    assert (cia402.TPDO1_BASE, cia402.RPDO1_BASE) == (0x180, 0x200)
    assert (cia402.SDO_TX_BASE, cia402.SDO_RX_BASE, cia402.HEARTBEAT_BASE) == (0x580, 0x600, 0x700)
    assert cia402.PDO_INVALID == 0x8000_0000  # CiA 301: COB-ID bit 31, "PDO does not exist"


def test_integer_ranges_of_the_mapped_objects():
    # 0x6064 INTEGER32, 0x6071 / 0x6077 INTEGER16 (CiA 402)
    assert (cia402.I32_MIN, cia402.I32_MAX) == (-2147483648, 2147483647)
    assert (cia402.I16_MIN, cia402.I16_MAX) == (-32768, 32767)


def test_pdo_layouts_are_design_mds_mapping():
    # DESIGN.md's TPDO1 and RPDO1 as CiA 301 mapping entries (index, subindex 0, bits)
    assert tuple(m.mapping_word for m in cia402.TPDO1_LAYOUT) == (
        0x60410010,
        0x60640020,
        0x60770010,
    )
    assert tuple(m.mapping_word for m in cia402.RPDO1_LAYOUT) == (0x60400010, 0x60710010)
    # ... and the default drive profile (config/drives/cst_default.yaml) maps exactly these
    default = profile.load_profile(profile.DEFAULT_PROFILE)
    assert tuple(m.entry.to_u32() for m in default.tpdo[0].map) == (
        0x60410010,
        0x60640020,
        0x60770010,
    )
    assert tuple(m.entry.to_u32() for m in default.rpdo[0].map) == (0x60400010, 0x60710010)
    assert profile.codecs(default, "tx", 1)[0].struct.format == cia402.TPDO1_STRUCT.format


def test_structs_are_little_endian():
    assert cia402.TPDO1_STRUCT.format == "<Hih"
    assert cia402.RPDO1_STRUCT.format == "<Hh"
    assert struct.calcsize(cia402.TPDO1_STRUCT.format) == 8


# -- the DBC (config/drive.dbc) agrees with the codecs -----------------------------------------

DBC_PATH = Path(__file__).resolve().parents[2] / "config" / "drive.dbc"
NODES = (1, 2, 3)


@pytest.fixture(scope="module")
def dbc():
    return cantools.database.load_file(str(DBC_PATH))


@pytest.mark.parametrize(
    "layout, cob_id",
    [(cia402.TPDO1_LAYOUT, cia402.tpdo1_id), (cia402.RPDO1_LAYOUT, cia402.rpdo1_id)],
)
def test_dbc_pdo_signals_are_the_layout(dbc, layout, cob_id):
    want, start = [], 0
    for m in layout:
        want.append((m.signal, start, m.bits, m.fmt.islower(), "little_endian"))
        start += m.bits
    for n in NODES:
        msg = dbc.get_message_by_frame_id(cob_id(n))
        got = [(s.name, s.start, s.length, s.is_signed, s.byte_order) for s in msg.signals]
        assert got == want
        assert msg.length == start // 8


def test_dbc_frame_ids(dbc):
    ids = {m.frame_id for m in dbc.messages}
    for n in NODES:
        assert {
            cia402.tpdo1_id(n),
            cia402.rpdo1_id(n),
            cia402.emcy_id(n),
            cia402.heartbeat_id(n),
            cia402.sdo_tx_id(n),
            cia402.sdo_rx_id(n),
        } <= ids
    assert {cia402.NMT_ID, cia402.SYNC_ID} <= ids


@settings(max_examples=60)
@given(st.sampled_from(NODES), u16, i32, i16)
def test_dbc_tpdo1_is_the_struct_codec(dbc, node, sw, pos, torque):
    msg = dbc.get_message_by_frame_id(cia402.tpdo1_id(node))
    data = cia402.encode_tpdo1(sw, pos, torque)
    raw = dict(zip((m.signal for m in cia402.TPDO1_LAYOUT), (sw, pos, torque), strict=True))
    assert msg.encode(raw, scaling=False) == data
    assert msg.decode(data, scaling=False) == raw
    decoded = msg.decode(data)
    assert decoded["torque_actual"] == pytest.approx(torque * 0.1)  # 0.1 % of rated
    assert msg.get_signal_by_name("torque_actual").unit == "%"


@settings(max_examples=60)
@given(st.sampled_from(NODES), u16, i16)
def test_dbc_rpdo1_is_the_struct_codec(dbc, node, cw, torque):
    msg = dbc.get_message_by_frame_id(cia402.rpdo1_id(node))
    data = cia402.encode_rpdo1(cw, torque)
    raw = dict(zip((m.signal for m in cia402.RPDO1_LAYOUT), (cw, torque), strict=True))
    assert msg.encode(raw, scaling=False) == data
    assert msg.decode(data, scaling=False) == raw
    assert msg.length == cia402.RPDO1_LEN


@settings(max_examples=60)
@given(st.sampled_from(NODES), u16, st.integers(0, 255), st.integers(0, 255))
def test_dbc_emcy_is_the_struct_codec(dbc, node, code, register, reason):
    msg = dbc.get_message_by_frame_id(cia402.emcy_id(node))
    data = cia402.encode_emcy(code, register, bytes((reason,)))
    decoded = msg.decode(data, scaling=False, decode_choices=False)
    assert (decoded["emcy_error_code"], decoded["emcy_error_register"]) == (code, register)
    assert decoded["emcy_reason"] == reason and decoded["emcy_vendor"] == 0


def test_dbc_nmt_sync_heartbeat(dbc):
    nmt = dbc.get_message_by_name("NMT")
    assert nmt.decode(cia402.encode_nmt(NmtCommand.START, 2)) == {
        "nmt_command": "start",
        "nmt_node": 2,
    }
    sync = dbc.get_message_by_name("SYNC")
    assert sync.decode(cia402.encode_sync(9)) == {"sync_counter": 9}
    assert sync.decode(cia402.encode_sync(), allow_truncated=True) == {}
    for n in NODES:
        hb = dbc.get_message_by_frame_id(cia402.heartbeat_id(n))
        for state in NmtState:
            decoded = hb.decode(cia402.encode_heartbeat(state), decode_choices=False)
            assert decoded == {"nmt_state": int(state), "toggle": 0}


@pytest.mark.parametrize(
    ("statusword", "hint"),
    [
        (0x0040, "bit 9 (remote) is 0"),  # SWITCH ON DISABLED, local control
        (0x0027 | cia402.SW.VOLTAGE_ENABLED, "bit 9 (remote) is 0"),  # enabled, but not remote
        (0x0221, "bit 4 (voltage enabled) is 0"),  # READY TO SWITCH ON, no DC bus
        (0x0223, "bit 4 (voltage enabled) is 0"),  # SWITCHED ON, no DC bus
        (0x0240, ""),  # SWITCH ON DISABLED, remote: nothing the word says
        (0x0231, ""),
        (0x0208, ""),  # FAULT: the EMCY says why
    ],
)
def test_a_stuck_walk_is_explained_by_the_statusword_bits(statusword, hint):
    assert cia402.stuck_hint(statusword).startswith(hint)
    assert bool(cia402.stuck_hint(statusword)) == bool(hint)


@pytest.mark.parametrize("state", list(State402))
def test_the_emulated_drives_words_give_no_hint(state):
    assert cia402.stuck_hint(cia402.STATUSWORD[state] | cia402.SW.REMOTE) == ""
