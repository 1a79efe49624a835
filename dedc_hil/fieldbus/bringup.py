"""CANopen bring-up of the CiA 402 drives: NMT reset and boot-up, SDO configuration with the
`canopen` package, NMT start, and the CiA 402 walk to OPERATION ENABLED.

Every step has a timeout, and every failure is a `BringupError` whose text names the drive
and the step (``drive node 2: mode of operation 0x6061: reads 0, expected 10 after 1.0 s``),
so the journal says what to look at. A drive that answers but disagrees with the config (the
device type) is a `DriveMismatch`, a ConfigError: the daemon exits 2 as for a bad file.

Why a pump thread instead of `Network.connect()`: canopen's Notifier would own the bus for
the whole run, but after bring-up the control thread must read the bus itself (no thread hop
between a TPDO and the control step). The pump reads through `FieldBus.recv` (counters, /can
hook, bus-off) and feeds `network.notify` during bring-up and the safe stop only; it is
stopped before the first SYNC.

The CiA 402 walk is done by SDO (0x6040 written, 0x6041 read), not by PDO: no SYNC is sent
before the drives are enabled, so in lockstep the emulator's first SYNC in OPERATION ENABLED
is the daemon's cycle 0.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import can
import canopen
from canopen.objectdictionary import ObjectDictionaryError
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from dedc_hil.config import ConfigError
from dedc_hil.control.units import I16_MAX
from dedc_hil.fieldbus import cia402, interpolation
from dedc_hil.fieldbus import eds as eds_mod
from dedc_hil.fieldbus import profile as profile_mod
from dedc_hil.fieldbus.bus import FieldBus
from dedc_hil.fieldbus.cia402 import NmtCommand, NmtState, OpMode, State402
from dedc_hil.fieldbus.profile import DriveProfile, UnitObjects
from dedc_hil.fieldbus.profile_check import load_eds
from dedc_hil.threads import helper_thread

log = logging.getLogger(__name__)

SDO_TX_FIRST, SDO_TX_LAST = cia402.SDO_TX_BASE + 1, cia402.SDO_TX_BASE + 127
# What canopen's SDO client raises on an answer it cannot parse (it has no error of its own).
# canopen decodes an answer of the wrong size for its object with ObjectDictionaryError (e.g. a
# 1-byte expedited upload of a u16): malformed too, not a crash of the bring-up.
MALFORMED = (struct.error, ValueError, IndexError, KeyError, TypeError, ObjectDictionaryError)


class BringupError(RuntimeError):
    """A step of bring-up failed; str is ``drive node N: STEP: PROBLEM``."""

    def __init__(self, node_id: int, step: str, problem: str):
        self.node_id = node_id
        self.step = step
        super().__init__(f"drive node {node_id}: {step}: {problem}")


class DriveMismatch(ConfigError):
    """A drive answers, but is not the device the config describes."""


@dataclass(frozen=True)
class BringupSettings:
    node_ids: tuple[int, ...]
    eds_path: str | None = None  # None: each node's profile's EDS; a path: every node's
    profiles: tuple[DriveProfile, ...] = ()  # per node; () = the default profile for all
    device_type: int = cia402.DEVICE_TYPE_SERVO_402
    heartbeat_ms: int = 100
    rpdo_transmission_type: int = 1
    sync_window_us: int = 0  # 0x1007 written where the EDS has it; 0 = no window
    period_s: float | None = None  # the cycle: 0x60C2 interpolation time where the EDS has it
    boot_timeout_s: float = 3.0
    sdo_timeout_s: float = 0.5
    sdo_retries: int = 2
    nmt_timeout_s: float = 1.0
    state_timeout_s: float = 1.0
    config_where: str = "config"  # file name for DriveMismatch messages
    # The master's heartbeat as each drive consumes it (0x1016 sub 1), and the drive's
    # reaction to its loss (0x6007); written where the EDS has them. 0 = not written.
    master_node_id: int = 127
    consumer_time_ms: int = 0
    abort_connection_option: int = 3  # CiA 402: 1 fault, 2 disable voltage, 3 quick stop


@dataclass(frozen=True)
class DriveInfo:
    """What a drive told us at bring-up: its units, limits and state."""

    node_id: int
    device_type: int
    rated_current_mA: int  # 0x6075
    rated_torque_mNm: int | None  # 0x6076 (None: the profile states it)
    encoder_increments: int | None  # 0x608F:01 (None: the profile states counts per rev)
    motor_revolutions: int | None  # 0x608F:02
    max_current_per_mille: int | None  # 0x6073, None if the drive has none
    mode_display: int
    gear_motor_revs: int | None = None  # 0x6091:01, where the profile reads it
    gear_shaft_revs: int | None = None  # 0x6091:02
    max_torque_per_mille: int | None = None  # 0x6072 as the drive holds it, where it has one

    @property
    def unit_objects(self) -> UnitObjects:
        return UnitObjects(
            self.rated_current_mA,
            self.rated_torque_mNm,
            self.encoder_increments,
            self.motor_revolutions,
            self.gear_motor_revs,
            self.gear_shaft_revs,
        )

    @property
    def counts_per_rev(self) -> float | None:
        if not self.encoder_increments or not self.motor_revolutions:
            return None
        return self.encoder_increments / self.motor_revolutions

    @property
    def rated_current_A(self) -> float:
        return self.rated_current_mA / 1000.0

    @property
    def rated_torque_Nm(self) -> float | None:
        return None if self.rated_torque_mNm is None else self.rated_torque_mNm / 1000.0

    def limit_per_mille(self, full_scale_A: float) -> int | None:
        """The largest target torque (per-mille) the drive applies within its 0x6072 and
        0x6073 (``full_scale_A``: the current of target torque 1000), or None without
        either: what it clips a command to."""
        if self.max_current_per_mille is None and self.max_torque_per_mille is None:
            return None
        return cia402.torque_limit_per_mille(
            I16_MAX if self.max_torque_per_mille is None else self.max_torque_per_mille,
            I16_MAX if self.max_current_per_mille is None else self.max_current_per_mille,
            self.rated_current_A,
            full_scale_A,
        )


# -- the pump: bus -> canopen during bring-up ------------------------------------------------


@dataclass
class NodeWatch:
    """What the pump saw of one node: heartbeats (NMT state) and EMCYs."""

    nmt_state: int | None = None
    heartbeats: int = 0
    bootups: int = 0
    emcy: list[tuple[int, int, bytes]] = field(default_factory=list)
    changed: threading.Condition = field(default_factory=threading.Condition)


class BusPump:
    """A thread that reads the bus and hands every frame to canopen (SDO responses) and to
    the per-node watches (boot-up, heartbeat, EMCY). A context manager; stop() joins it."""

    def __init__(self, bus: FieldBus, network: canopen.Network, node_ids: tuple[int, ...]):
        self.bus = bus
        self.network = network
        self.watch = {n: NodeWatch() for n in node_ids}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.bad_sdo_frames = 0  # SDO responses of the wrong length, dropped
        self.bad_frames = 0  # other frames that could not be taken (`_take`), dropped

    def start(self) -> BusPump:
        self._stop.clear()
        self._thread = helper_thread(self._run, "dedc-hil-bus-pump")
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def __enter__(self) -> BusPump:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                msg = self.bus.recv(0.02)
                if msg is not None:
                    self._take(msg)
        except Exception as exc:  # noqa: BLE001 - reported by the step that times out
            self.error = exc
            log.exception("bus pump stopped")

    def _take(self, msg: can.Message) -> None:
        """One frame to the watches and to canopen. A frame that cannot be taken (a heartbeat
        or EMCY of the wrong length, anything canopen's handlers raise on) is counted and
        warned of, and dropped: one frame from a drive must not end the pump, or every SDO
        step after it fails as "no SDO answer"."""
        try:
            self._watch(msg)
            if SDO_TX_FIRST <= msg.arbitration_id <= SDO_TX_LAST and len(msg.data) != 8:
                # CiA 301: every SDO frame has 8 bytes; canopen's client would index past
                # a short one (struct.error) instead of timing out.
                self.bad_sdo_frames += 1
                return
            self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)
        except Exception as exc:  # noqa: BLE001 - this frame only; the next is read
            self.bad_frames += 1
            log.warning(
                "bus pump: frame 0x%03X of %d bytes dropped: %s: %s",
                msg.arbitration_id,
                len(msg.data),
                type(exc).__name__,
                exc,
                exc_info=not isinstance(exc, cia402.FrameError),  # a bug's traceback only
            )

    def _watch(self, msg: can.Message) -> None:
        split = cia402.split_cob_id(msg.arbitration_id)
        if split is None or split[1] not in self.watch:
            return
        function, node = split
        w = self.watch[node]
        if function is cia402.Function.HEARTBEAT:
            state = cia402.decode_heartbeat(bytes(msg.data))  # FrameError: not 1 byte
            with w.changed:
                w.nmt_state = state
                w.heartbeats += 1
                if w.nmt_state == NmtState.INITIALISING:
                    w.bootups += 1
                w.changed.notify_all()
        elif function is cia402.Function.EMCY:
            w.emcy.append(cia402.decode_emcy(bytes(msg.data)))  # FrameError: not 8 bytes

    def wait_for(self, node: int, predicate: Callable[[NodeWatch], bool], timeout_s: float) -> bool:
        w = self.watch[node]
        with w.changed:
            return w.changed.wait_for(lambda: predicate(w), timeout_s)


class _SendThroughFieldBus:
    """What canopen's Network needs of a bus (``send``), routed through FieldBus so SDO
    frames are counted and recorded like every other frame."""

    def __init__(self, bus: FieldBus):
        self._bus = bus

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._bus.send(msg):
            raise can.CanOperationError("frame not sent (transmit queue full or bus off)")

    @property
    def channel_info(self) -> str:
        return f"dedc-hil FieldBus {self._bus.settings.channel}"


# -- the bring-up itself ----------------------------------------------------------------------


class Bringup:
    """Configures and enables the drives over one FieldBus. Use `configure()` then
    `activate()`; `enable()` alone re-walks drives to OPERATION ENABLED (after a bus-off);
    `pre_operational()` ends. SDO steps need the pump running (`with bringup.pump():`)."""

    def __init__(self, bus: FieldBus, settings: BringupSettings):
        self.bus = bus
        self.settings = settings
        self.network = canopen.Network(_SendThroughFieldBus(bus))
        self.nodes: dict[int, canopen.RemoteNode] = {}
        default = profile_mod.load_profile(profile_mod.DEFAULT_PROFILE)
        self.profiles = dict(
            zip(
                settings.node_ids,
                settings.profiles or (default,) * len(settings.node_ids),
                strict=True,
            )
        )
        for node_id in settings.node_ids:
            prof = self.profiles[node_id]
            eds_path = settings.eds_path or prof.eds
            node = canopen.RemoteNode(node_id, load_eds(eds_path, node_id, prof))
            node.sdo.RESPONSE_TIMEOUT = settings.sdo_timeout_s
            node.sdo.MAX_RETRIES = settings.sdo_retries + 1  # canopen counts the first try
            node.sdo.RETRY_DELAY = 0.01
            self.network.add_node(node)
            self.nodes[node_id] = node
        self._pump: BusPump | None = None
        self.info: dict[int, DriveInfo] = {}

    def pump(self) -> BusPump:
        self._pump = BusPump(self.bus, self.network, self.settings.node_ids)
        return self._pump

    @property
    def watch(self) -> dict[int, NodeWatch]:
        assert self._pump is not None, "bring-up steps run inside `with bringup.pump():`"
        return self._pump.watch

    # NMT

    def nmt(self, command: NmtCommand, node_id: int) -> None:
        msg = can.Message(
            arbitration_id=cia402.NMT_ID,
            data=cia402.encode_nmt(int(command), node_id),
            is_extended_id=False,
        )
        if not self.bus.send(msg):
            raise BringupError(node_id, f"NMT {command.name.lower()}", "frame not sent")

    def reset_and_wait_for_bootup(self) -> None:
        seen = {n: self.watch[n].bootups for n in self.settings.node_ids}
        for n in self.settings.node_ids:
            self.nmt(NmtCommand.RESET_NODE, n)
        for n in self.settings.node_ids:
            ok = self._pump.wait_for(
                n, lambda w, n=n: w.bootups > seen[n], self.settings.boot_timeout_s
            )
            if not ok:
                raise BringupError(
                    n,
                    "NMT reset -> boot-up",
                    f"no boot-up message (0x{cia402.HEARTBEAT_BASE + n:03X}) within "
                    f"{self.settings.boot_timeout_s} s",
                )

    def start_and_wait_operational(self) -> None:
        # The node answers a state change with an immediate heartbeat: count from before.
        base = {n: self.watch[n].heartbeats for n in self.settings.node_ids}
        for n in self.settings.node_ids:
            self.nmt(NmtCommand.START, n)
        if self.settings.heartbeat_ms == 0:
            log.warning("heartbeat off: NMT start is not confirmed")
            return
        for n in self.settings.node_ids:
            ok = self._pump.wait_for(
                n,
                lambda w, n=n: w.heartbeats > base[n] and w.nmt_state == NmtState.OPERATIONAL,
                self.settings.nmt_timeout_s + 2 * self.settings.heartbeat_ms / 1000,
            )
            if not ok:
                state = self.watch[n].nmt_state
                raise BringupError(
                    n,
                    "NMT start",
                    f"heartbeat reports {_nmt_name(state)}, not OPERATIONAL, after "
                    f"{self.settings.nmt_timeout_s} s",
                )

    def pre_operational(self) -> None:
        """NMT enter pre-operational for every drive (PDOs stop, SDO still answers)."""
        for n in self.settings.node_ids:
            try:
                self.nmt(NmtCommand.ENTER_PRE_OPERATIONAL, n)
            except BringupError as exc:
                log.error("%s", exc)

    # SDO helpers: every call names its step

    def read(self, node_id: int, index: int, sub: int, step: str) -> int:
        var = self.nodes[node_id].sdo[index]
        if sub or not isinstance(var, canopen.sdo.SdoVariable):
            var = var[sub]
        try:
            return int(var.raw)
        except SdoAbortedError as exc:
            raise BringupError(node_id, step, f"SDO abort {exc.code:#010x} ({exc})") from None
        except can.CanError as exc:  # the request never went out: queue full or bus gone
            raise BringupError(node_id, step, f"SDO request not sent ({exc})") from None
        except MALFORMED as exc:
            raise BringupError(
                node_id, step, f"malformed SDO answer ({type(exc).__name__}: {exc})"
            ) from None
        except SdoCommunicationError as exc:
            raise BringupError(
                node_id,
                step,
                f"no SDO answer within {self.settings.sdo_timeout_s} s x "
                f"{self.settings.sdo_retries + 1} tries ({exc})",
            ) from None

    def write(self, node_id: int, index: int, sub: int, value: int, step: str) -> None:
        var = self.nodes[node_id].sdo[index]
        if sub or not isinstance(var, canopen.sdo.SdoVariable):
            var = var[sub]
        try:
            var.raw = value
        except SdoAbortedError as exc:
            raise BringupError(
                node_id, step, f"write {value:#x}: SDO abort {exc.code:#010x} ({exc})"
            ) from None
        except can.CanError as exc:
            raise BringupError(
                node_id, step, f"write {value:#x}: SDO request not sent ({exc})"
            ) from None
        except MALFORMED as exc:
            raise BringupError(
                node_id,
                step,
                f"write {value:#x}: malformed SDO answer ({type(exc).__name__}: {exc})",
            ) from None
        except SdoCommunicationError as exc:
            raise BringupError(
                node_id,
                step,
                f"write {value:#x}: no SDO answer within {self.settings.sdo_timeout_s} s x "
                f"{self.settings.sdo_retries + 1} tries ({exc})",
            ) from None

    # the configuration of one drive

    def configure_drive(self, n: int) -> DriveInfo:
        s = self.settings
        od = self.nodes[n].object_dictionary
        device_type = self.read(n, 0x1000, 0, "device type 0x1000")
        if not cia402.same_device_profile(device_type, s.device_type):
            raise DriveMismatch(
                f"{s.config_where}: drives.device_type: expects {s.device_type:#010x}, "
                f"drive node {n} reports 0x1000 = {device_type:#010x} (another device "
                "profile, bits 0-15)"
            )
        if device_type != s.device_type:  # bits 16-31: the drive type or the vendor's
            log.warning(
                "drive node %d: 0x1000 = %#010x, drives.device_type %#010x: the same device "
                "profile (bits 0-15), other additional information (bits 16-31); taken",
                n,
                device_type,
                s.device_type,
            )
        prof = self.profiles[n]
        units_read = set(prof.unit_objects())
        rated_current = self.read(n, 0x6075, 0, "motor rated current 0x6075")
        rated_torque = increments = revolutions = gear_motor = gear_shaft = None
        if 0x6076 in units_read:
            rated_torque = self.read(n, 0x6076, 0, "motor rated torque 0x6076")
        if 0x608F in units_read:
            increments = self.read(n, 0x608F, 1, "encoder resolution 0x608F:01")
            revolutions = self.read(n, 0x608F, 2, "encoder resolution 0x608F:02")
        if 0x6091 in units_read:
            gear_motor = self.read(n, 0x6091, 1, "gear ratio 0x6091:01")
            gear_shaft = self.read(n, 0x6091, 2, "gear ratio 0x6091:02")
        read = (rated_current, increments, revolutions, gear_motor, gear_shaft)
        if any(v is not None and v <= 0 for v in read):
            raise BringupError(
                n,
                "drive units",
                f"0x6075 = {rated_current} mA, 0x608F = {increments}/{revolutions}, "
                f"0x6091 = {gear_motor}:{gear_shaft}: must be positive",
            )
        max_current = None
        if prof.limits.read_max_current and 0x6073 in od:
            max_current = self.read(n, 0x6073, 0, "max current 0x6073")

        self.write(n, 0x6060, 0, int(OpMode.CYCLIC_SYNC_TORQUE), "mode of operation 0x6060")
        mode = self._poll(
            n, 0x6061, lambda v: v == OpMode.CYCLIC_SYNC_TORQUE, "mode of operation 0x6061"
        )

        tpdo_cob_ids = {}  # as the drive holds them: bit 30 (no RTR) is the drive's
        for spec in prof.tpdo:
            comm = profile_mod.comm_index(spec, "tx")
            tpdo_cob_ids[comm] = self.read(n, comm, 1, f"TPDO{spec.number} COB-ID {comm:#06x}:01")
        mapping = profile_mod.mapping_writes(prof, n, s.rpdo_transmission_type, tpdo_cob_ids)
        known = {(comm, 1): raw for comm, raw in tpdo_cob_ids.items()}
        for step, writes in mapping:
            self._map_pdo(n, step, writes, known)
        self._disable_other_pdos(n, prof)
        for w in prof.startup_sdo:
            self.write(n, w.index, w.sub, w.value, f"startup SDO {w.index:#06x}:{w.sub:02X}")
        if prof.limits.max_torque_per_mille is not None:
            self.write(n, 0x6072, 0, prof.limits.max_torque_per_mille, "max torque 0x6072")
        max_torque = None
        if 0x6072 in od:
            max_torque = self.read(n, 0x6072, 0, "max torque 0x6072")

        if s.period_s is not None and 0x60C2 in od and prof.startup_value(0x60C2, 1) is None:
            interpolation.write_cycle(self, n, od, s.period_s, prof.startup_value(0x60C2, 2))
        self.write(n, 0x1017, 0, s.heartbeat_ms, "producer heartbeat 0x1017")
        if s.consumer_time_ms:
            self._master_watch(n)
        if 0x1007 in od:
            # TPDO1 carries no sample number: a drive that answers after the cycle stopped
            # waiting would have its sample taken as the next cycle's. In the window it is not
            # sent at all (CiA 301), and the cycle holds the last value and counts a miss.
            self.write(n, 0x1007, 0, s.sync_window_us, "synchronous window 0x1007")
        elif s.sync_window_us:
            log.warning(
                "drive node %d: no 0x1007 in its EDS: a TPDO1 later than the cycle's wait "
                "is taken as the next cycle's sample",
                n,
            )
        return DriveInfo(
            node_id=n,
            device_type=device_type,
            rated_current_mA=rated_current,
            rated_torque_mNm=rated_torque,
            encoder_increments=increments,
            motor_revolutions=revolutions,
            max_current_per_mille=max_current,
            mode_display=mode,
            gear_motor_revs=gear_motor,
            gear_shaft_revs=gear_shaft,
            max_torque_per_mille=max_torque,
        )

    def _map_pdo(
        self,
        n: int,
        step: str,
        writes: tuple[tuple[int, int, int], ...],
        known: Mapping[tuple[int, int], int],
    ) -> None:
        """One PDO's mapping writes, where the drive does not hold their result already.

        Read first: a drive mapped before (stored, 0x1010) needs no write, and neither does one
        whose firmware fixes a mapping its EDS calls rw. Objects the EDS makes read-only are
        never written (as canopen's ``PdoMap.save``); where one of them holds another value,
        or locks a mapping that differs (a read-only COB-ID or count: CiA 301 changes a
        mapping only while the PDO is invalid and its count 0), bring-up stops, naming it.
        ``known``: objects read already (the TPDO COB-IDs), not read again."""
        wanted = profile_mod.final_values(writes)
        held = {key: known[key] if key in known else self.read(n, *key, step) for key in wanted}
        if held == wanted:
            return
        fixed = eds_mod.read_only_targets(self.nodes[n].object_dictionary, wanted)
        for key in fixed:
            if held[key] != wanted[key]:
                raise BringupError(n, step, eds_mod.fixed_mismatch(*key, held[key], wanted[key]))
        comm, mapping = writes[0][0], writes[2][0]  # mapping_writes: comm :01 first, count third
        locks = [key for key in ((comm, 1), (mapping, 0)) if key in fixed]
        differs = [key for key in wanted if held[key] != wanted[key] and key[0] == mapping]
        if locks and differs:
            index, sub = differs[0]
            raise BringupError(
                n,
                step,
                f"{index:#06x}:{sub:02X} holds {held[differs[0]]:#x}, the profile needs "
                f"{wanted[differs[0]]:#x}, and {locks[0][0]:#06x}:{locks[0][1]:02X} is "
                "read-only: the mapping cannot change (a fixed mapping: write the profile's "
                "PDO as the drive has it)",
            )
        for index, sub, value in writes:
            if (index, sub) not in fixed:
                self.write(n, index, sub, value, step)

    def _disable_other_pdos(self, n: int, prof: DriveProfile) -> None:
        """Every PDO of the drive's EDS that the profile does not name, made invalid (COB-ID bit
        31; the rest as the drive holds it): drives ship some valid, and at 1 kHz each costs
        bus time the cycle's own frames need."""
        od = self.nodes[n].object_dictionary
        for name, comm in profile_mod.unnamed_pdos(prof, od):
            step = f"{name} 0x{comm:04X} disabled (not in the profile)"
            raw = self.read(n, comm, 1, step)
            if raw & cia402.PDO_INVALID:
                continue
            if eds_mod.variable(od, comm, 1).writable:
                self.write(n, comm, 1, raw | cia402.PDO_INVALID, step)
            else:
                log.warning("drive node %d: %s stays valid: COB-ID read-only", n, name)

    def _master_watch(self, n: int) -> None:
        """The drive's watch on the master: 0x1016 consumer, 0x6007 what it does on a loss."""
        s = self.settings
        od = self.nodes[n].object_dictionary
        if 0x1016 in od:
            word = s.master_node_id << 16 | s.consumer_time_ms
            self.write(n, 0x1016, 1, word, "heartbeat consumer 0x1016:01")
        else:
            log.warning(
                "drive node %d: no 0x1016 in its EDS: it will not notice a dead master "
                "(only its own watchdogs, if any, stop it)",
                n,
            )
        if 0x6007 in od:
            self.write(n, 0x6007, 0, s.abort_connection_option, "abort connection 0x6007")
        else:
            log.warning(
                "drive node %d: no 0x6007 in its EDS: its reaction to a lost master is the "
                "vendor's default",
                n,
            )

    def _poll(self, n: int, index: int, ok: Callable[[int], bool], step: str) -> int:
        deadline = time.monotonic() + self.settings.state_timeout_s
        while True:
            value = self.read(n, index, 0, step)
            if ok(value):
                return value
            if time.monotonic() >= deadline:
                raise BringupError(
                    n, step, f"reads {value} after {self.settings.state_timeout_s} s"
                )
            time.sleep(0.002)

    # the lifecycle steps

    def configure(self) -> dict[int, DriveInfo]:
        """NMT reset, boot-up, SDO configuration of every drive; they stay pre-operational."""
        self.reset_and_wait_for_bootup()
        self.info = {n: self.configure_drive(n) for n in self.settings.node_ids}
        return self.info

    def activate(self) -> dict[int, int]:
        """NMT start, then every drive to OPERATION ENABLED; returns the statuswords."""
        self.start_and_wait_operational()
        return self.enable()

    def statusword(self, n: int, step: str = "statusword 0x6041") -> int:
        return self.read(n, 0x6041, 0, step)

    def enable(self, node_ids: tuple[int, ...] | None = None) -> dict[int, int]:
        """Walk the drives through the CiA 402 table to OPERATION ENABLED, one transition at a
        time for all of them together (so they become enabled within a few SDO round trips of
        each other, well inside the emulator's SYNC timeout)."""
        target = State402.OPERATION_ENABLED
        pending = list(node_ids or self.settings.node_ids)
        words = {n: self.statusword(n) for n in pending}
        for _ in range(2 * len(cia402.NEXT_TOWARD_ENABLED) + 2):
            pending = [n for n in pending if not cia402.is_operation_enabled(words[n])]
            if not pending:
                return words
            before = {}
            for n in pending:
                state = cia402.state_from_statusword(words[n])
                before[n] = state
                if state is None:
                    raise BringupError(
                        n, "CiA 402 walk", f"statusword {words[n]:#06x} is no CiA 402 state"
                    )
                cw = cia402.next_controlword(state, target)
                if cw is None:
                    continue  # the drive moves on by itself (NOT READY, FAULT REACTION)
                step = f"CiA 402 {state.value} -> {target.value}"
                if cw & cia402.CW_FAULT_RESET_BIT:
                    self.write(n, 0x6040, 0, 0, step)  # bit 7 low first: reset acts on an edge
                self.write(n, 0x6040, 0, cw, step)
            for n in pending:
                words[n] = self._wait_state_change(n, before[n], target)
        pending = [n for n in pending if not cia402.is_operation_enabled(words[n])]
        if pending:
            n = pending[0]
            raise BringupError(
                n, "CiA 402 walk", f"not OPERATION ENABLED: statusword {words[n]:#06x}"
            )
        return words

    def _wait_state_change(self, n: int, before: State402, target: State402) -> int:
        deadline = time.monotonic() + self.settings.state_timeout_s
        step = f"CiA 402 {before.value} -> {target.value}"
        while True:
            sw = self.statusword(n, step)
            state = cia402.state_from_statusword(sw)
            if state is not before:
                return sw
            if time.monotonic() >= deadline:
                emcy = self.watch[n].emcy[-1:] if self._pump else []
                why = f"; last EMCY {emcy[0][0]:#06x}" if emcy else ""
                hint = cia402.stuck_hint(sw)
                why += f"; {hint}" if hint else ""
                raise BringupError(
                    n,
                    step,
                    f"still {before.value} (statusword {sw:#06x}) after "
                    f"{self.settings.state_timeout_s} s{why}",
                )
            time.sleep(0.002)


def _nmt_name(state: int | None) -> str:
    if state is None:
        return "nothing (no heartbeat)"
    try:
        return NmtState(state).name
    except ValueError:
        return f"state {state:#04x}"
