"""CiA 301 / CiA 402 on the wire, as data: the power state machine tables and the frame codecs.

Pure: no bus, no clock. The emulator (sim_device) and the daemon share these tables and codecs,
so both ends read the protocol from one place. Layouts are the ones of DESIGN.md:

    TPDO1 0x180+id  statusword 0x6041 u16 | position actual 0x6064 i32 | torque actual 0x6077 i16
    RPDO1 0x200+id  controlword 0x6040 u16 | target torque 0x6071 i16 (0.1 % of rated)
    SYNC  0x080     empty, or a 1-byte counter 1..240
    NMT   0x000     command u8 | node u8 (0 = all)
    EMCY  0x080+id  error code u16 | error register u8 | 5 vendor bytes
    HB    0x700+id  NMT state u8

All little endian. A payload of the wrong length raises `FrameError` (a ValueError), and so
does a value outside its field; nothing here truncates or wraps silently.

The state machine follows canopen's ``profiles/p402.py``: ``SW_MASK`` (state -> statusword
mask and value), ``TRANSITIONS`` ((from, to) -> controlword, what a master sends), and for the
device side ``COMMANDS`` (controlword mask and value -> command) with ``DEVICE_TRANSITIONS``
((state, command) -> next state), numbered as in CiA 402 (figure "state machine").
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import Enum, IntEnum

from dedc_hil.control.units import I16_MAX, I16_MIN, I32_MAX, I32_MIN

# -- errors ---------------------------------------------------------------------------------


class FrameError(ValueError):
    """A payload that does not fit its frame: wrong length or a field out of range."""


# -- COB-IDs (CiA 301 pre-defined connection set) ------------------------------------------

NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080
TPDO1_BASE = 0x180
RPDO1_BASE = 0x200
SDO_TX_BASE = 0x580  # server -> client (the drive answers here)
SDO_RX_BASE = 0x600  # client -> server (the master asks here)
HEARTBEAT_BASE = 0x700

NODE_ID_MIN, NODE_ID_MAX = 1, 127


def _check_node(node_id: int) -> int:
    if not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
        raise ValueError(f"node id {node_id} not in {NODE_ID_MIN}..{NODE_ID_MAX}")
    return node_id


def emcy_id(node_id: int) -> int:
    return EMCY_BASE + _check_node(node_id)


def tpdo1_id(node_id: int) -> int:
    return TPDO1_BASE + _check_node(node_id)


def rpdo1_id(node_id: int) -> int:
    return RPDO1_BASE + _check_node(node_id)


def sdo_tx_id(node_id: int) -> int:
    return SDO_TX_BASE + _check_node(node_id)


def sdo_rx_id(node_id: int) -> int:
    return SDO_RX_BASE + _check_node(node_id)


def heartbeat_id(node_id: int) -> int:
    return HEARTBEAT_BASE + _check_node(node_id)


class Function(Enum):
    """What a pre-defined-connection-set COB-ID carries."""

    NMT = "nmt"
    SYNC = "sync"
    EMCY = "emcy"
    TPDO1 = "tpdo1"
    RPDO1 = "rpdo1"
    TPDO2 = "tpdo2"
    RPDO2 = "rpdo2"
    TPDO3 = "tpdo3"
    RPDO3 = "rpdo3"
    TPDO4 = "tpdo4"
    RPDO4 = "rpdo4"
    SDO_TX = "sdo_tx"
    SDO_RX = "sdo_rx"
    HEARTBEAT = "heartbeat"


_FUNCTION_BASES = {
    0x080: Function.EMCY,
    0x180: Function.TPDO1,
    0x200: Function.RPDO1,
    0x280: Function.TPDO2,
    0x300: Function.RPDO2,
    0x380: Function.TPDO3,
    0x400: Function.RPDO3,
    0x480: Function.TPDO4,
    0x500: Function.RPDO4,
    0x580: Function.SDO_TX,
    0x600: Function.SDO_RX,
    0x700: Function.HEARTBEAT,
}


def split_cob_id(cob_id: int) -> tuple[Function, int] | None:
    """(function, node id) of an 11-bit COB-ID of the pre-defined set; None if it is none."""
    if cob_id == NMT_ID:
        return Function.NMT, 0
    if cob_id == SYNC_ID:
        return Function.SYNC, 0
    base, node = cob_id & 0x780, cob_id & 0x7F
    function = _FUNCTION_BASES.get(base)
    if function is None or node == 0:
        return None
    return function, node


# -- NMT ------------------------------------------------------------------------------------


class NmtState(IntEnum):
    """NMT states as the heartbeat reports them (CiA 301 7.2.8.3.2.1)."""

    INITIALISING = 0x00  # the boot-up message carries this
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class NmtCommand(IntEnum):
    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


# (state, command) -> state after the command. The resets pass through INITIALISING (boot-up
# message) and land in PRE-OPERATIONAL on their own; the node does that part.
NMT_TRANSITIONS: dict[tuple[NmtState, NmtCommand], NmtState] = {}
for _s in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL, NmtState.STOPPED):
    NMT_TRANSITIONS[(_s, NmtCommand.START)] = NmtState.OPERATIONAL
    NMT_TRANSITIONS[(_s, NmtCommand.STOP)] = NmtState.STOPPED
    NMT_TRANSITIONS[(_s, NmtCommand.ENTER_PRE_OPERATIONAL)] = NmtState.PRE_OPERATIONAL
    NMT_TRANSITIONS[(_s, NmtCommand.RESET_NODE)] = NmtState.INITIALISING
    NMT_TRANSITIONS[(_s, NmtCommand.RESET_COMMUNICATION)] = NmtState.INITIALISING
del _s

NMT_STRUCT = struct.Struct("<BB")


def encode_nmt(command: int, node_id: int = 0) -> bytes:
    """NMT module control; node 0 addresses every node."""
    if not 0 <= node_id <= NODE_ID_MAX:
        raise FrameError(f"NMT node {node_id} not in 0..{NODE_ID_MAX}")
    try:
        NmtCommand(command)
    except ValueError:
        raise FrameError(f"NMT command {command:#04x} is not one of CiA 301's") from None
    return NMT_STRUCT.pack(command, node_id)


def decode_nmt(data: bytes) -> tuple[int, int]:
    """(command byte, node id); the command is not checked, so a node can count bad ones."""
    _need(data, 2, "NMT")
    return NMT_STRUCT.unpack(data)


# -- heartbeat -------------------------------------------------------------------------------


def encode_heartbeat(state: int) -> bytes:
    return bytes((int(NmtState(state)),))


def decode_heartbeat(data: bytes) -> int:
    """The NMT state byte without the node-guarding toggle bit (bit 7)."""
    _need(data, 1, "heartbeat")
    return data[0] & 0x7F


# -- SDO: the one request built here (bring-up's SDO is canopen's) --------------------------

SDO_UPLOAD_STRUCT = struct.Struct("<BHB4x")  # command | index | sub | 4 bytes unused
SDO_UPLOAD_REQUEST = 2 << 5  # CiA 301 initiate upload (a read): ccs 2, no size
SDO_SCS_UPLOAD, SDO_SCS_ABORT = 2, 4  # the server's command specifiers that end an upload


def encode_sdo_upload(index: int, sub: int) -> bytes:
    return SDO_UPLOAD_STRUCT.pack(SDO_UPLOAD_REQUEST, index, sub)


def answers_sdo_upload(data: bytes, index: int, sub: int) -> bool:
    """Whether ``data`` (on 0x580+id) answers an upload of ``index``:``sub``: the initiate
    upload response or an abort, naming the object. Either proves the node is there."""
    if len(data) != 8 or data[0] >> 5 not in (SDO_SCS_UPLOAD, SDO_SCS_ABORT):
        return False
    return SDO_UPLOAD_STRUCT.unpack(data)[1:] == (index, sub)


# -- SYNC -----------------------------------------------------------------------------------

SYNC_COUNTER_MIN, SYNC_COUNTER_MAX = 1, 240


def encode_sync(counter: int | None = None) -> bytes:
    if counter is None:
        return b""
    if not SYNC_COUNTER_MIN <= counter <= SYNC_COUNTER_MAX:
        raise FrameError(f"SYNC counter {counter} not in 1..240")
    return bytes((counter,))


def decode_sync(data: bytes) -> int | None:
    """The counter, or None for a SYNC without one."""
    if len(data) == 0:
        return None
    if len(data) != 1:
        raise FrameError(f"SYNC carries 0 or 1 bytes, got {len(data)}")
    counter = data[0]
    if not SYNC_COUNTER_MIN <= counter <= SYNC_COUNTER_MAX:
        raise FrameError(f"SYNC counter {counter} not in 1..240")
    return counter


def next_sync_counter(counter: int, overflow: int = SYNC_COUNTER_MAX) -> int:
    """The counter the next SYNC should carry (it wraps from ``overflow`` back to 1)."""
    return 1 if counter >= overflow else counter + 1


# -- EMCY -----------------------------------------------------------------------------------


class EmcyCode(IntEnum):
    """Emergency error codes used here (CiA 301 table 21, CiA 402 annex)."""

    NO_ERROR = 0x0000  # error reset: every error of the node is gone
    GENERIC = 0x1000
    CONTINUOUS_OVER_CURRENT = 0x2310  # CiA 402
    INCREMENTAL_SENSOR_1 = 0x7305  # CiA 402: encoder fault
    COMMUNICATION = 0x8100  # also: SYNC lost, NMT left OPERATIONAL with the power on
    HEARTBEAT = 0x8130  # life guard or heartbeat error
    PDO_LENGTH = 0x8210  # PDO not processed due to length error
    PDO_LENGTH_EXCEEDED = 0x8220
    SYNC_LENGTH = 0x8240  # unexpected SYNC data length
    RPDO_TIMEOUT = 0x8250
    FOLLOWING_ERROR = 0x8611  # CiA 402


class ErrorRegister(IntEnum):
    """Bits of 0x1001 (CiA 301 7.5.2.2)."""

    GENERIC = 0x01
    CURRENT = 0x02
    VOLTAGE = 0x04
    TEMPERATURE = 0x08
    COMMUNICATION = 0x10
    DEVICE_PROFILE = 0x20
    MANUFACTURER = 0x80


EMCY_STRUCT = struct.Struct("<HB5s")


def encode_emcy(code: int, register: int = 0, vendor: bytes = b"") -> bytes:
    if not 0 <= code <= 0xFFFF:
        raise FrameError(f"EMCY error code {code:#x} is not a u16")
    if not 0 <= register <= 0xFF:
        raise FrameError(f"EMCY error register {register:#x} is not a u8")
    if len(vendor) > 5:
        raise FrameError(f"EMCY vendor field holds 5 bytes, got {len(vendor)}")
    return EMCY_STRUCT.pack(code, register, bytes(vendor))  # struct pads the vendor bytes


def decode_emcy(data: bytes) -> tuple[int, int, bytes]:
    _need(data, 8, "EMCY")
    return EMCY_STRUCT.unpack(data)


# -- PDOs -----------------------------------------------------------------------------------

PDO_INVALID = 1 << 31  # COB-ID bit 31 of 0x1400/0x1800 sub1: the PDO does not exist
# COB-ID bit 30 of a TPDO's 0x1800 sub1: no remote request (RTR) for it. Not every drive can
# change it (CiA 301: RTR "is not supported by all CAN implementations"), and one that does not
# take RTRs aborts a write without it (0x06090030): the bring-up keeps it as the drive holds
# it. Reserved (0) in an RPDO's 0x1400 sub1.
PDO_NO_RTR = 1 << 30


def torque_limit_per_mille(
    max_torque: int, max_current: int, rated_current_A: float, full_scale_A: float
) -> int:
    """The largest target torque (per-mille of 0x6076) within both of a drive's limits: 0x6072
    max torque (per-mille of 0x6076) and 0x6073 max current (per-mille of 0x6075), the latter
    as the torque of that current, ``0x6073 x 0x6075 / full scale`` (``full_scale_A``: the
    current of target torque 1000). The tolerance keeps a limit that is a whole number of
    per-mille in both units from flooring one below."""
    by_current = math.floor(max_current * rated_current_A / full_scale_A + 1e-6)
    return min(max_torque, by_current)


@dataclass(frozen=True)
class Mapped:
    """One object mapped into a PDO: its index, struct code and DBC signal name."""

    index: int
    fmt: str  # struct code, little endian in the frame
    signal: str  # config/drive.dbc's name for it
    subindex: int = 0

    @property
    def bits(self) -> int:
        return struct.calcsize(self.fmt) * 8

    @property
    def mapping_word(self) -> int:
        """The 0x1600/0x1A00 entry: index << 16 | subindex << 8 | bits (CiA 301)."""
        return self.index << 16 | self.subindex << 8 | self.bits


# DESIGN.md's PDO layouts, once: the bring-up mapping words, the structs, the emulator's fast
# path and the test against config/drive.dbc are all read from these.
TPDO1_LAYOUT: tuple[Mapped, ...] = (
    Mapped(0x6041, "H", "statusword"),
    Mapped(0x6064, "i", "position_actual"),
    Mapped(0x6077, "h", "torque_actual"),
)
RPDO1_LAYOUT: tuple[Mapped, ...] = (
    Mapped(0x6040, "H", "controlword"),
    Mapped(0x6071, "h", "target_torque"),
)


def layout_struct(layout: tuple[Mapped, ...]) -> struct.Struct:
    return struct.Struct("<" + "".join(m.fmt for m in layout))


def layout_keys(layout: tuple[Mapped, ...]) -> tuple[int, ...]:
    """The mapped objects' indices in frame order (what a PDO mapping's keys are)."""
    return tuple(m.index for m in layout)


TPDO1_STRUCT = layout_struct(TPDO1_LAYOUT)
RPDO1_STRUCT = layout_struct(RPDO1_LAYOUT)
TPDO1_LEN = TPDO1_STRUCT.size  # 8
RPDO1_LEN = RPDO1_STRUCT.size  # 4
TPDO1_KEYS = layout_keys(TPDO1_LAYOUT)
RPDO1_KEYS = layout_keys(RPDO1_LAYOUT)


def _range(name: str, value: int, lo: int, hi: int) -> None:
    if not lo <= value <= hi:
        raise FrameError(f"{name} {value} not in {lo}..{hi}")


def encode_tpdo1(statusword: int, position_counts: int, torque_actual: int) -> bytes:
    _range("statusword", statusword, 0, 0xFFFF)
    _range("position actual", position_counts, I32_MIN, I32_MAX)
    _range("torque actual", torque_actual, I16_MIN, I16_MAX)
    return TPDO1_STRUCT.pack(statusword, position_counts, torque_actual)


def decode_tpdo1(data: bytes) -> tuple[int, int, int]:
    """(statusword, position actual in increments, torque actual in 0.1 % of rated)."""
    _need(data, TPDO1_LEN, "TPDO1")
    return TPDO1_STRUCT.unpack(data)


def encode_rpdo1(controlword: int, target_torque: int) -> bytes:
    _range("controlword", controlword, 0, 0xFFFF)
    _range("target torque", target_torque, I16_MIN, I16_MAX)
    return RPDO1_STRUCT.pack(controlword, target_torque)


def decode_rpdo1(data: bytes) -> tuple[int, int]:
    """(controlword, target torque in 0.1 % of rated)."""
    _need(data, RPDO1_LEN, "RPDO1")
    return RPDO1_STRUCT.unpack(data)


def _need(data: bytes, n: int, what: str) -> None:
    if len(data) != n:
        raise FrameError(f"{what} carries {n} bytes, got {len(data)}")


# -- SDO abort codes (CiA 301 table 22), the ones a drive here answers with -------------------


class SdoAbort(IntEnum):
    TOGGLE_NOT_ALTERNATED = 0x05030000
    TIMEOUT = 0x05040000
    INVALID_COMMAND = 0x05040001
    UNSUPPORTED_ACCESS = 0x06010000
    WRITE_ONLY = 0x06010001  # attempt to read a write-only object
    READ_ONLY = 0x06010002  # attempt to write a read-only object
    OBJECT_MISSING = 0x06020000
    NOT_MAPPABLE = 0x06040041
    MAPPING_TOO_LONG = 0x06040042
    PARAMETER_INCOMPATIBLE = 0x06040043
    LENGTH_MISMATCH = 0x06070010
    SUBINDEX_MISSING = 0x06090011
    VALUE_INVALID = 0x06090030  # value range of parameter exceeded (write access)
    VALUE_TOO_HIGH = 0x06090031
    VALUE_TOO_LOW = 0x06090032
    GENERAL = 0x08000000
    DEVICE_STATE = 0x08000022  # cannot be transferred or stored in the present device state


# -- CiA 402 power state machine --------------------------------------------------------------


class State402(Enum):
    """Power states; the values are canopen's ``BaseNode402.state`` strings."""

    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


S = State402

# Statusword 0x6041 -> state: (mask, value), CiA 402 table "state coding".
SW_MASK: dict[State402, tuple[int, int]] = {
    S.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
    S.SWITCH_ON_DISABLED: (0x4F, 0x40),
    S.READY_TO_SWITCH_ON: (0x6F, 0x21),
    S.SWITCHED_ON: (0x6F, 0x23),
    S.OPERATION_ENABLED: (0x6F, 0x27),
    S.QUICK_STOP_ACTIVE: (0x6F, 0x07),
    S.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
    S.FAULT: (0x4F, 0x08),
}


class SW(IntEnum):
    """Statusword bits (CiA 402 6.2.2); bits 12/13 as the cyclic synchronous modes use them."""

    READY_TO_SWITCH_ON = 1 << 0
    SWITCHED_ON = 1 << 1
    OPERATION_ENABLED = 1 << 2
    FAULT = 1 << 3
    VOLTAGE_ENABLED = 1 << 4
    QUICK_STOP = 1 << 5  # active low: 1 = no quick stop in progress
    SWITCH_ON_DISABLED = 1 << 6
    WARNING = 1 << 7
    REMOTE = 1 << 9  # the controlword is in charge
    TARGET_REACHED = 1 << 10
    INTERNAL_LIMIT = 1 << 11  # here: the target torque was clipped to 0x6073
    DRIVE_FOLLOWS_COMMAND = 1 << 12  # CSx: the drive follows the target value


# What a drive reports in each state: the state bits, plus voltage-enabled where the power
# stage has its supply (every state from READY TO SWITCH ON on, as most servo drives do).
STATUSWORD: dict[State402, int] = {
    S.NOT_READY_TO_SWITCH_ON: 0x0000,
    S.SWITCH_ON_DISABLED: 0x0040,
    S.READY_TO_SWITCH_ON: 0x0021 | SW.VOLTAGE_ENABLED,
    S.SWITCHED_ON: 0x0023 | SW.VOLTAGE_ENABLED,
    S.OPERATION_ENABLED: 0x0027 | SW.VOLTAGE_ENABLED,
    S.QUICK_STOP_ACTIVE: 0x0007 | SW.VOLTAGE_ENABLED,
    S.FAULT_REACTION_ACTIVE: 0x000F | SW.VOLTAGE_ENABLED,
    S.FAULT: 0x0008,
}


def state_from_statusword(sw: int) -> State402 | None:
    """The power state a statusword reports; None if it matches no state (not a 402 word)."""
    for state, (mask, value) in SW_MASK.items():
        if sw & mask == value:
            return state
    return None


def is_operation_enabled(sw: int) -> bool:
    mask, value = SW_MASK[S.OPERATION_ENABLED]
    return sw & mask == value


def is_fault(sw: int) -> bool:
    mask, value = SW_MASK[S.FAULT]
    return sw & mask == value


def stuck_hint(sw: int) -> str:
    """What a statusword says about why a drive does not follow the controlword ("" when it
    says nothing): the two causes a lab meets first, both bits of CiA 402's statusword."""
    if not sw & SW.REMOTE:
        return "bit 9 (remote) is 0: the drive is under local control and ignores the controlword"
    state = state_from_statusword(sw)
    if state in (S.READY_TO_SWITCH_ON, S.SWITCHED_ON) and not sw & SW.VOLTAGE_ENABLED:
        return "bit 4 (voltage enabled) is 0: the power stage has no supply"
    return ""


class Controlword(IntEnum):
    """Controlword 0x6040 commands (CiA 402 table "command coding"), as a master sends them.

    DISABLE_OPERATION has the value of SWITCH_ON: the state it is sent in tells them apart.
    """

    DISABLE_VOLTAGE = 0x00
    QUICK_STOP = 0x02
    SHUTDOWN = 0x06
    SWITCH_ON = 0x07
    DISABLE_OPERATION = 0x07
    ENABLE_OPERATION = 0x0F
    FAULT_RESET = 0x80  # acts on the 0 -> 1 edge of bit 7


CONTROLWORD = Controlword  # the name the daemon's brief uses
CW_FAULT_RESET_BIT = 0x80

# (from, to) -> controlword: the direct transitions a master can ask for (CiA 402 numbers).
TRANSITIONS: dict[tuple[State402, State402], int] = {
    (S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON): Controlword.SHUTDOWN,  # 2
    (S.READY_TO_SWITCH_ON, S.SWITCHED_ON): Controlword.SWITCH_ON,  # 3
    (S.SWITCHED_ON, S.OPERATION_ENABLED): Controlword.ENABLE_OPERATION,  # 4
    (S.OPERATION_ENABLED, S.SWITCHED_ON): Controlword.DISABLE_OPERATION,  # 5
    (S.SWITCHED_ON, S.READY_TO_SWITCH_ON): Controlword.SHUTDOWN,  # 6
    (S.READY_TO_SWITCH_ON, S.SWITCH_ON_DISABLED): Controlword.DISABLE_VOLTAGE,  # 7
    (S.OPERATION_ENABLED, S.READY_TO_SWITCH_ON): Controlword.SHUTDOWN,  # 8
    (S.OPERATION_ENABLED, S.SWITCH_ON_DISABLED): Controlword.DISABLE_VOLTAGE,  # 9
    (S.SWITCHED_ON, S.SWITCH_ON_DISABLED): Controlword.DISABLE_VOLTAGE,  # 10
    (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE): Controlword.QUICK_STOP,  # 11
    (S.QUICK_STOP_ACTIVE, S.SWITCH_ON_DISABLED): Controlword.DISABLE_VOLTAGE,  # 12
    (S.FAULT, S.SWITCH_ON_DISABLED): Controlword.FAULT_RESET,  # 15
    (S.QUICK_STOP_ACTIVE, S.OPERATION_ENABLED): Controlword.ENABLE_OPERATION,  # 16
}

# Where to step next from a state when there is no direct transition to the target: toward
# OPERATION ENABLED, as canopen's NEXTSTATE2ANY does.
NEXT_TOWARD_ENABLED: dict[State402, State402] = {
    S.NOT_READY_TO_SWITCH_ON: S.SWITCH_ON_DISABLED,  # automatic (1)
    S.FAULT: S.SWITCH_ON_DISABLED,
    S.QUICK_STOP_ACTIVE: S.SWITCH_ON_DISABLED,
    S.SWITCH_ON_DISABLED: S.READY_TO_SWITCH_ON,
    S.READY_TO_SWITCH_ON: S.SWITCHED_ON,
    S.SWITCHED_ON: S.OPERATION_ENABLED,
    S.FAULT_REACTION_ACTIVE: S.FAULT,  # automatic (14)
}

AUTOMATIC: frozenset[State402] = frozenset(
    {S.NOT_READY_TO_SWITCH_ON, S.FAULT_REACTION_ACTIVE}
)  # states a master cannot leave by a controlword


def next_controlword(current: State402, target: State402) -> int | None:
    """The controlword that moves a drive one step from ``current`` toward ``target``.

    None when ``current`` is the target or only the drive itself can move on (NOT READY TO
    SWITCH ON, FAULT REACTION ACTIVE). From FAULT the word is FAULT_RESET; the master must
    have sent a word with bit 7 clear before, for the edge.
    """
    if current == target or current in AUTOMATIC:
        return None
    direct = TRANSITIONS.get((current, target))
    if direct is not None:
        return int(direct)
    step = NEXT_TOWARD_ENABLED[current]
    return int(TRANSITIONS[(current, step)])


class Command(Enum):
    """A controlword as the device decodes it (bit 7 handled as an edge, see device_step)."""

    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"  # also "disable operation" in OPERATION ENABLED
    ENABLE_OPERATION = "enable operation"  # also "switch on + enable operation"
    FAULT_RESET = "fault reset"


# Controlword -> command: (mask, value), checked in this order; bits 4-6, 8 and up are
# mode-specific or "halt" and do not change the power state. Bit 7 set is fault reset.
COMMANDS: tuple[tuple[Command, int, int], ...] = (
    (Command.FAULT_RESET, 0x80, 0x80),
    (Command.DISABLE_VOLTAGE, 0x82, 0x00),
    (Command.QUICK_STOP, 0x86, 0x02),
    (Command.SHUTDOWN, 0x87, 0x06),
    (Command.SWITCH_ON, 0x8F, 0x07),
    (Command.ENABLE_OPERATION, 0x8F, 0x0F),
)

C = Command

# (state, command) -> next state, the device's side of the state machine. Quick stop keeps
# the drive in QUICK STOP ACTIVE (quick stop option code 6: stop, then stay), from which
# ENABLE_OPERATION returns (16) and DISABLE_VOLTAGE leaves (12). ENABLE_OPERATION from READY
# TO SWITCH ON is transitions 3 + 4 in one step, as CiA 402 allows.
DEVICE_TRANSITIONS: dict[tuple[State402, Command], State402] = {
    (S.SWITCH_ON_DISABLED, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 2
    (S.READY_TO_SWITCH_ON, C.SWITCH_ON): S.SWITCHED_ON,  # 3
    (S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 3 + 4
    (S.SWITCHED_ON, C.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 4
    (S.OPERATION_ENABLED, C.SWITCH_ON): S.SWITCHED_ON,  # 5
    (S.SWITCHED_ON, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 6
    (S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 7
    (S.READY_TO_SWITCH_ON, C.QUICK_STOP): S.SWITCH_ON_DISABLED,  # 7
    (S.OPERATION_ENABLED, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 8
    (S.OPERATION_ENABLED, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 9
    (S.SWITCHED_ON, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 10
    (S.SWITCHED_ON, C.QUICK_STOP): S.SWITCH_ON_DISABLED,  # 10
    (S.OPERATION_ENABLED, C.QUICK_STOP): S.QUICK_STOP_ACTIVE,  # 11
    (S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 12
    (S.FAULT, C.FAULT_RESET): S.SWITCH_ON_DISABLED,  # 15
    (S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 16
}


def decode_command(controlword: int) -> Command:
    for command, mask, value in COMMANDS:
        if controlword & mask == value:
            return command
    raise AssertionError(f"controlword {controlword:#06x} matched no command")  # table covers all


def device_step(state: State402, controlword: int, previous_controlword: int) -> State402:
    """The state a drive moves to on receiving ``controlword``; unknown pairs keep the state.

    Fault reset acts on the rising edge of bit 7 only: a master holding 0x80 does not reset a
    fault that comes back.
    """
    command = decode_command(controlword)
    if command is Command.FAULT_RESET and previous_controlword & CW_FAULT_RESET_BIT:
        return state
    return DEVICE_TRANSITIONS.get((state, command), state)


POWERED: frozenset[State402] = frozenset({S.OPERATION_ENABLED})  # current may flow only here


# -- modes of operation (0x6060 / 0x6061 / 0x6502) --------------------------------------------


class OpMode(IntEnum):
    NO_MODE = 0
    PROFILE_POSITION = 1
    VELOCITY = 2
    PROFILE_VELOCITY = 3
    PROFILE_TORQUE = 4
    HOMING = 6
    INTERPOLATED_POSITION = 7
    CYCLIC_SYNC_POSITION = 8
    CYCLIC_SYNC_VELOCITY = 9
    CYCLIC_SYNC_TORQUE = 10


# 0x6502 supported drive modes: bit per mode (CiA 402 6.4.5).
SUPPORTED_MODE_BIT: dict[OpMode, int] = {
    OpMode.PROFILE_POSITION: 1 << 0,
    OpMode.VELOCITY: 1 << 1,
    OpMode.PROFILE_VELOCITY: 1 << 2,
    OpMode.PROFILE_TORQUE: 1 << 3,
    OpMode.HOMING: 1 << 5,
    OpMode.INTERPOLATED_POSITION: 1 << 6,
    OpMode.CYCLIC_SYNC_POSITION: 1 << 7,
    OpMode.CYCLIC_SYNC_VELOCITY: 1 << 8,
    OpMode.CYCLIC_SYNC_TORQUE: 1 << 9,
}

DEVICE_TYPE_SERVO_402 = 0x00020192  # 0x1000: profile 402, servo drive (additional info 0x0002)
# CiA 301 0x1000: bits 0-15 the device profile (0x0192: CiA 402), bits 16-31 additional
# information: the profile's (CiA 402: the drive type) or the vendor's (Kollmorgen AKD: bits
# 28-31 manufacturer specific, "may change"). Only the profile says what the device speaks.
DEVICE_PROFILE_MASK = 0xFFFF


def same_device_profile(device_type: int, expected: int) -> bool:
    return (device_type ^ expected) & DEVICE_PROFILE_MASK == 0
