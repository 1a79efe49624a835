"""One emulated CiA 402 servo drive as a CANopen node.

Everything a drive does on the bus except the physics and the clock, which belong to the
emulator (sim_device.emulator) that owns all nodes of one bus:

- NMT slave: boot-up, PRE-OPERATIONAL / OPERATIONAL / STOPPED, reset node and reset
  communication (back to the EDS defaults of the application or communication objects);
  heartbeat producer at 0x1017 and a heartbeat consumer of the master at 0x1016, whose loss
  is a communication error: 0x1029:01 (CiA 301's default 0) takes it to PRE-OPERATIONAL.
- SDO server over the object dictionary of the EDS: canopen's `LocalNode`, whose read and
  write hooks here serve the live objects (statusword, position, ...) and check writes
  (modes, PDO mapping) so a master gets the CiA 301 abort code it expects.
- CiA 402 power state machine, driven by the controlword (RPDO or SDO) through the tables of
  `dedc_hil.fieldbus.cia402`; modes of operation 0x6060 with CST (10).
- The TPDOs and RPDOs its EDS has (0x1800.. / 0x1400..), each with the mapping the master
  configured (the profile's at boot); EMCY for its faults.
- The command watchdog: while powered, no valid RPDO for N SYNCs, a missed master heartbeat,
  or no SYNC for a while -> quick stop, current 0, FAULT, EMCY.

The node never reads a clock or touches the bus: the emulator passes ``now`` (monotonic
seconds) in and sends what the node hands to its `NodeHost`.
"""

from __future__ import annotations

import contextlib
import logging
from collections import Counter
from typing import Protocol

from canopen.sdo import SdoAbortedError

from dedc_hil.control.units import I16_MAX, I32_MIN, I32_SPAN
from dedc_hil.fieldbus import cia402, pdo
from dedc_hil.fieldbus import profile as profile_mod
from dedc_hil.fieldbus.cia402 import (
    EmcyCode,
    ErrorRegister,
    NmtCommand,
    NmtState,
    OpMode,
    SdoAbort,
    State402,
)
from dedc_hil.fieldbus.interpolation import interpolation_time
from sim_device.config import NodeSettings
from sim_device.dictionary import DriveDictionary, PdoChannel, compile_pdo
from sim_device.emcy import DRIVE_FAULTS, Reason, reason_name

log = logging.getLogger("sim_device")

MAX_PDOS = 4  # the pre-defined connection set's TPDO1-4 / RPDO1-4, where the EDS has them
SUPPORTED_MODES = frozenset({OpMode.NO_MODE, OpMode.CYCLIC_SYNC_TORQUE})
ERROR_HISTORY_LEN = 4  # 0x1003 sub1..4
# What an SDO read of these objects gets: the drive's own state (index -> attribute)
_LIVE_OBJECTS = {
    0x6041: "statusword",
    0x6061: "mode_display",
    0x6060: "mode",
    0x6040: "controlword",
    0x6071: "target",
    0x6073: "max_current",
    0x6072: "max_torque",
    0x1001: "error_register",
    0x603F: "error_code",
}


class NodeHost(Protocol):
    """The emulator as a node sees it."""

    def now(self) -> float: ...  # the emulator's monotonic time of the frame being handled
    def send(self, node_id: int, can_id: int, data: bytes) -> None: ...
    def position_counts(self, node_id: int) -> int: ...
    def actual_per_mille(self, node_id: int) -> tuple[int, int]: ...  # (torque, current)
    def velocity_counts(self, node_id: int) -> int: ...  # 0x606C, counts/s
    def dispatch_changed(self) -> None: ...  # COB-IDs changed: rebuild the receive table


class DriveNode:
    def __init__(self, settings: NodeSettings, host: NodeHost, counters: Counter | None = None):
        self.settings = settings
        self.node_id = settings.node_id
        self.host = host
        self.counters = counters if counters is not None else Counter()
        self.od = DriveDictionary(self, settings.eds)
        self.od.add_read_callback(self._on_od_read)
        self.od.add_write_callback(self._on_od_write)
        self.nmt = NmtState.INITIALISING
        self.state = State402.NOT_READY_TO_SWITCH_ON
        self.silent = False  # fault injection: transmit nothing
        self._init_application()
        self._init_communication()

    # -- state the emulator reads on the hot path -------------------------------------------

    @property
    def state(self) -> State402:
        return self._state

    @state.setter
    def state(self, new: State402) -> None:
        # Cached: the statusword goes out on every SYNC, the state changes a few times a run.
        self._state = new
        self.powered = new is State402.OPERATION_ENABLED
        self._sw_base = int(cia402.STATUSWORD[new] | cia402.SW.REMOTE)

    @property
    def statusword(self) -> int:
        sw = self._sw_base
        if self.powered:
            if self.mode == OpMode.CYCLIC_SYNC_TORQUE:
                sw |= cia402.SW.DRIVE_FOLLOWS_COMMAND
            if abs(self.target) > self.torque_limit:
                sw |= cia402.SW.INTERNAL_LIMIT
        return sw

    def applied_per_mille(self) -> int:
        """The target torque the power stage applies now: 0 unless enabled in CST."""
        if not self.powered or self.mode != OpMode.CYCLIC_SYNC_TORQUE:
            return 0
        limit = self.torque_limit
        return max(-limit, min(limit, self.target))

    def _update_torque_limit(self) -> None:
        s = self.settings
        self.torque_limit = cia402.torque_limit_per_mille(
            self.max_torque, self.max_current, s.rated_current_A, s.full_scale_A
        )

    def tpdos_due(self, sync_index: int) -> tuple[int, ...]:
        """The TPDOs (positions in ``tpdos``) that go out on this SYNC (``sync_index``: SYNCs
        received so far, from 1): transmission type n sends on every n-th SYNC."""
        if self.nmt is not NmtState.OPERATIONAL:
            return ()
        if self._tx_every_sync:
            return self._tx_valid
        return tuple(i for i in self._tx_valid if sync_index % self.tpdos[i].every == 0)

    def tpdo_payload(
        self, i: int, position_counts: int, torque: int, velocity: int | None = None
    ) -> bytes:
        """TPDO ``i``'s data from this sample (``velocity``: 0x606C where the emulator
        samples it; else asked of the host)."""
        channel = self.tpdos[i]
        if channel.fast:
            return cia402.TPDO1_STRUCT.pack(self.statusword, position_counts, torque)
        if velocity is None and 0x606C in channel.keys:
            velocity = self.host.velocity_counts(self.node_id)
        values = {
            0x6041: self.statusword,
            0x6064: position_counts,
            0x606C: velocity,
            0x6077: torque,
            0x6078: self.host.actual_per_mille(self.node_id)[1],
            0x6061: self.mode_display,
            0x6060: self.mode,
            0x603F: self.error_code,
            0x1001: self.error_register,
            0x6040: self.controlword,
            0x6071: self.target,
        }
        return channel.struct.pack(*(values[k] for k in channel.keys))

    @property
    def mode_display(self) -> int:
        return self.mode

    # -- boot and resets ----------------------------------------------------------------------

    def _init_application(self) -> None:
        """Power-on / reset node values of the device profile objects (0x6000 on)."""
        s = self.settings
        self.od.reset_range(0x2000, 0xFFFF)
        self.od.store(0x6075, 0, round(s.rated_current_A * 1000))
        self.od.store_present(0x6076, 0, round(s.rated_torque_Nm * 1000))
        if 0x608F in self.od.object_dictionary:
            self.od.store(0x608F, 1, s.counts_per_rev)
            self.od.store(0x608F, 2, 1)
        if s.gear_ratio is not None and 0x6091 in self.od.object_dictionary:
            self.od.store(0x6091, 1, s.gear_ratio[0])
            self.od.store(0x6091, 2, s.gear_ratio[1])
        if self.od.has(0x60C2, 2):  # its cycle, as it reports 0x1006 too; without the index
            with contextlib.suppress(ValueError):  # (or a whole period) the EDS default
                value, index = interpolation_time(s.period_s, s.interpolation_time_index)
                self.od.store(0x60C2, 1, value)
                self.od.store(0x60C2, 2, index)
        self.od.store_present(0x6073, 0, s.max_current_per_mille)
        has_max_torque = 0x6072 in self.od.object_dictionary
        self.state = State402.NOT_READY_TO_SWITCH_ON
        self._decided: State402 | None = None
        self.controlword = 0
        self.target = 0
        self.mode = int(self.od.held(0x6060, absent=0))  # an SDO read gets self.mode
        self.max_current = int(self.od.held(0x6073, absent=s.max_current_per_mille))
        self.max_torque = int(self.od.stored(0x6072)) if has_max_torque else I16_MAX
        self._update_torque_limit()
        self.error_code = 0
        self.error_register = 0
        self.error_history: list[int] = []
        self._overcurrent_syncs = 0
        self._last_counts: int | None = None
        self._rpdo_length_error = False
        self._sync_length_error = False
        self._reset_watchdog(None)

    def _init_communication(self) -> None:
        """Power-on / reset communication values of 0x1000-0x1FFF."""
        s = self.settings
        self.od.reset_range(0x1000, 0x1FFF)
        self.od.store(0x1017, 0, s.heartbeat_ms)
        self.od.store_present(0x1006, 0, round(s.period_s * 1e6))
        wd = s.watchdog
        self.od.store_present(0x1016, 1, wd.master_node_id << 16 | wd.master_heartbeat_timeout_ms)
        self.od.fill_communication(self.node_id, MAX_PDOS)
        if s.profile is not None:
            # the EDS's bit 30 of each TPDO COB-ID: whether this drive takes RTRs, fixed
            no_rtr = {
                comm: self.od.held(comm, 1, 0)
                for comm in range(pdo.COMM_INDEX["tx"], pdo.COMM_INDEX["tx"] + MAX_PDOS)
                if comm in self.od.object_dictionary
            }
            mapped = profile_mod.default_mapping(s.profile, self.node_id, no_rtr)
            for index, sub, value in mapped:
                if self.od.writable(index, sub):  # a fixed (read-only) mapping is the EDS's
                    self.od.store(index, sub, value)
        self._pdo_at: dict[int, tuple[pdo.Direction, int]] = {}
        self.tpdos: list[PdoChannel] = []
        self.rpdos: list[PdoChannel] = []
        for direction, channels in (("tx", self.tpdos), ("rx", self.rpdos)):
            for number in range(MAX_PDOS):
                comm = pdo.COMM_INDEX[direction] + number
                mapping = pdo.MAP_INDEX[direction] + number
                if comm not in self.od.object_dictionary:
                    continue
                self._pdo_at[comm] = self._pdo_at[mapping] = (direction, len(channels))
                channels.append(self._compile(self._read_pdo(direction, number)))
        self._pdos_changed()
        self._heartbeat_s = s.heartbeat_ms / 1000.0
        self._next_heartbeat: float | None = None
        self._set_consumer(self.od.held(0x1016, 1, 0))
        self.sync_cob_id = self.od.held(0x1005, absent=cia402.SYNC_ID) & 0x7FF
        self.sync_overflow = self.od.held(0x1019, absent=0) or cia402.SYNC_COUNTER_MAX
        self.sync_window_s = self._sync_window(self.od.held(0x1007, absent=0))

    def _sync_window(self, us: int) -> float | None:
        return us / 1e6 if us else None

    def _read_pdo(self, direction: pdo.Direction, number: int) -> pdo.PdoConfig:
        comm = pdo.COMM_INDEX[direction] + number
        mapping = pdo.MAP_INDEX[direction] + number
        return pdo.PdoConfig(
            direction=direction,
            cob_raw=self.od.held(comm, 1, cia402.PDO_INVALID),
            trans_type=self.od.held(comm, 2, 1),
            count=self.od.held(mapping, 0, 0),
            # vendors' records stop at the entries they have (Festo: 4, Trinamic: 3)
            raw_entries=tuple(self.od.held(mapping, i, 0) for i in range(1, pdo.MAX_ENTRIES + 1)),
        )

    def _compile(self, cfg: pdo.PdoConfig) -> PdoChannel:
        return compile_pdo(self.od.object_dictionary, cfg)

    def _pdos_changed(self) -> None:
        """What the SYNC path reads of the TPDOs, after a mapping or COB-ID change."""
        self._tx_valid = tuple(i for i, c in enumerate(self.tpdos) if c.valid)
        self._tx_every_sync = all(self.tpdos[i].every == 1 for i in self._tx_valid)

    def _set_consumer(self, raw: int) -> None:
        self.master_id = (raw >> 16) & 0x7F
        timeout_ms = raw & 0xFFFF
        self._master_timeout_s = timeout_ms / 1000.0 if self.master_id and timeout_ms else 0.0
        self._master_last: float | None = None  # monitoring starts with the first heartbeat
        self._master_last_seen = 0.0  # for the log: the last heartbeat, even once timed out

    def boot(self, now: float) -> None:
        """INITIALISING -> boot-up message -> PRE-OPERATIONAL; the drive initialises itself."""
        self.nmt = NmtState.INITIALISING
        self.send(cia402.heartbeat_id(self.node_id), cia402.encode_heartbeat(NmtState.INITIALISING))
        self.nmt = NmtState.PRE_OPERATIONAL
        if self.state is State402.NOT_READY_TO_SWITCH_ON:
            self.state = State402.SWITCH_ON_DISABLED  # transition 1
        self._next_heartbeat = now + self._heartbeat_s if self._heartbeat_s else None
        log.info("node %d: boot-up, PRE-OPERATIONAL, %s", self.node_id, self.state.value)

    # -- frames in ------------------------------------------------------------------------------

    def on_nmt(self, command: int, now: float) -> None:
        try:
            cmd = NmtCommand(command)
        except ValueError:
            self._bad("nmt_bad_command", f"NMT command {command:#04x}")
            return
        new = cia402.NMT_TRANSITIONS.get((self.nmt, cmd))
        if new is None:
            return
        old = self.nmt
        if old is NmtState.OPERATIONAL and new is not NmtState.OPERATIONAL:
            if cmd is not NmtCommand.RESET_NODE:  # a reset application opens the stage anyway
                self._left_operational(now)
        if cmd is NmtCommand.RESET_NODE:
            log.info("node %d: NMT reset node", self.node_id)
            self._init_application()
            self._init_communication()
            self.host.dispatch_changed()
            self.boot(now)
            return
        if cmd is NmtCommand.RESET_COMMUNICATION:
            log.info("node %d: NMT reset communication", self.node_id)
            self._init_communication()  # the drive application keeps its state
            self.host.dispatch_changed()
            self.boot(now)
            return
        self.nmt = new
        if new is not old:
            log.info("node %d: NMT %s -> %s", self.node_id, old.name, new.name)
            self._send_heartbeat_now(now)

    def _left_operational(self, now: float) -> None:
        """CiA 402 abort connection (0x6007): the power may not stay on without PDOs."""
        if not self.powered:
            return
        self._abort_connection(EmcyCode.COMMUNICATION, Reason.NMT_LEFT_OPERATIONAL, emcy=False)
        log.warning(
            "node %d: NMT left OPERATIONAL while enabled -> %s", self.node_id, self.state.value
        )

    def _abort_connection(self, code: int, reason: int, emcy: bool) -> None:
        """The reaction 0x6007 configures to a lost connection (CiA 402: 1 fault signal,
        2 disable voltage command, 3 quick stop command): in every case the current is 0 at
        once. A quick stop ends as 0x605A says: 5..8 stay in QUICK STOP ACTIVE, 1..4 go on to
        SWITCH ON DISABLED (the ramp itself takes no time here: the stage opens).
        ``emcy``: announce the cause (a fault announces itself)."""
        option = self.od.held(0x6007, absent=1)  # CiA 402's default: fault signal
        if option == 2:
            self.state = State402.SWITCH_ON_DISABLED
        elif option == 3:
            stays = self._quick_stop_stays()
            self.state = State402.QUICK_STOP_ACTIVE if stays else State402.SWITCH_ON_DISABLED
        else:
            self.raise_fault(code, ErrorRegister.COMMUNICATION, reason)
            return
        if emcy:
            self._emcy(code, self.error_register | ErrorRegister.COMMUNICATION, reason)

    def _quick_stop_stays(self) -> bool:
        """0x605A 5..8 stay in QUICK STOP ACTIVE; 1..4 (2, CiA 402's default) do not."""
        return self.od.held(0x605A, absent=2) in (5, 6, 7, 8)

    def on_sdo(self, data: bytes, timestamp: float) -> None:
        if self.nmt is NmtState.STOPPED:
            self._bad("sdo_while_stopped", "SDO request in STOPPED")
            return
        if len(data) != 8:
            self._bad("sdo_wrong_dlc", f"SDO request of {len(data)} bytes")
            return
        server = self.od.sdo
        ccs = data[0] & 0xE0
        # canopen's SdoServer assumes a segment belongs to a transfer in progress; a stray one
        # would fail inside it with a general error. CiA 301 answers it as an invalid command.
        if ccs in (0x00, 0x60) and server._buffer is None:
            server._index, server._subindex = int.from_bytes(data[1:3], "little"), data[3]
            server.abort(SdoAbort.INVALID_COMMAND)
            self._bad("sdo_stray_segment", "SDO segment without a transfer in progress")
            return
        try:
            server.on_request(cia402.sdo_rx_id(self.node_id), bytearray(data), timestamp)
        except Exception as exc:  # a stack bug must not take the bus loop down
            self._bad("sdo_error", f"SDO server raised {type(exc).__name__}: {exc}")

    def on_rpdo(self, data: bytes, now: float, i: int = 0) -> bool:
        """Receive PDO ``i`` (position in ``rpdos``); True if it was valid (feeds the
        watchdog)."""
        channel = self.rpdos[i]
        if self.nmt is not NmtState.OPERATIONAL or not channel.valid:
            return False
        size = channel.struct.size
        if len(data) != size:
            code = EmcyCode.PDO_LENGTH if len(data) < size else EmcyCode.PDO_LENGTH_EXCEEDED
            self._bad("rpdo_wrong_dlc", f"RPDO of {len(data)} bytes, mapping has {size}")
            if not self._rpdo_length_error:
                self._rpdo_length_error = True
                self._emcy(code, ErrorRegister.COMMUNICATION, Reason.PDO_LENGTH)
            return False
        if self._rpdo_length_error:
            self._rpdo_length_error = False
            self._emcy_clear_if_ok()
        if channel.fast:
            controlword, self.target = cia402.RPDO1_STRUCT.unpack(data)
            if controlword == self.controlword and self._state is self._decided:
                self._rpdo_since_sync = True  # the steady state: same word, nothing to decide
                return True
        else:
            controlword = None
            for key, value in zip(channel.keys, channel.struct.unpack(data), strict=True):
                if key == 0x6040:
                    controlword = value
                elif key == 0x6071:
                    self.target = value
                elif key == 0x6060 and value in SUPPORTED_MODES:
                    self.mode = value
        if controlword is not None:
            self.on_controlword(controlword, now)
        self._rpdo_since_sync = True
        return True

    def on_controlword(self, controlword: int, now: float) -> None:
        previous, self.controlword = self.controlword, controlword
        old = self._state
        if controlword == previous and old is self._decided:
            return  # a cyclic RPDO repeating itself: device_step would give the same answer
        new = cia402.device_step(old, controlword, previous)
        if new is State402.QUICK_STOP_ACTIVE and not self._quick_stop_stays():
            # 0x605A 1..4: the drive stops and goes on to SWITCH ON DISABLED by itself (CiA
            # 402 transition 12; the stop takes no time here), as the abort connection does
            new = State402.SWITCH_ON_DISABLED
        self._decided = new
        if new is old:
            return
        self.state = new
        if old is State402.FAULT:
            self._fault_reset(now)
        if new is State402.OPERATION_ENABLED:
            self._reset_watchdog(now)
        log.info(
            "node %d: %s -> %s (controlword %#06x)", self.node_id, old.value, new.value, controlword
        )

    def on_master_heartbeat(self, now: float) -> None:
        if self._master_timeout_s:
            self._master_last = self._master_last_seen = now

    def on_sync(self, now: float) -> None:
        """Watchdog bookkeeping at a SYNC, before the emulator advances the physics."""
        self._last_sync = now
        if not self.powered:
            return
        limit = self.settings.watchdog.max_syncs_without_rpdo
        if self._rpdo_since_sync:
            self._rpdo_since_sync = False
            self._syncs_without_rpdo = 0
        else:
            self._syncs_without_rpdo += 1  # the period that ends here had no command
        if limit and self._syncs_without_rpdo >= limit:
            self.raise_fault(
                EmcyCode.RPDO_TIMEOUT, ErrorRegister.COMMUNICATION, Reason.RPDO_TIMEOUT
            )
            return
        trip = self.settings.checks.overcurrent_trip_syncs
        if trip:
            if abs(self.target) > self.torque_limit:
                self._overcurrent_syncs += 1
                if self._overcurrent_syncs >= trip:
                    self.raise_fault(
                        EmcyCode.CONTINUOUS_OVER_CURRENT, ErrorRegister.CURRENT, Reason.OVERCURRENT
                    )
            else:
                self._overcurrent_syncs = 0

    def check_encoder(self, counts: int) -> None:
        """Plausibility of a new encoder sample: a jump no link can make is a sensor fault."""
        limit = self.settings.checks.encoder_max_step_counts
        last, self._last_counts = self._last_counts, counts
        if not limit or last is None:
            return
        step = (counts - last - I32_MIN) % I32_SPAN + I32_MIN  # wrapped, as the register
        if abs(step) > limit and self.state is not State402.FAULT:
            self.raise_fault(
                EmcyCode.INCREMENTAL_SENSOR_1, ErrorRegister.MANUFACTURER, Reason.ENCODER
            )

    def on_sync_length_error(self, length: int) -> None:
        if not self._sync_length_error:
            self._sync_length_error = True
            self._emcy(EmcyCode.SYNC_LENGTH, ErrorRegister.COMMUNICATION, Reason.SYNC_LENGTH)

    # -- time -----------------------------------------------------------------------------------

    def tick(self, now: float, heard: float | None = None) -> float | None:
        """Heartbeat and timeouts; returns when it wants to be called again (or None).

        ``heard``: the time up to which the bus has been read. A master's heartbeat that is
        still queued in the socket (the emulator stalled, as a one-CPU guest does for tens of
        ms) has not stopped: the consumer judges at that time, not at ``now``.
        """
        seen = now if heard is None else min(now, heard)
        if self._next_heartbeat is not None and now >= self._next_heartbeat:
            self._send_heartbeat_now(now)
        if self.powered:
            if not self.check_sync_watchdog(now) and self._master_lost(seen):
                log.warning(
                    "node %d: master heartbeat lost (%.1f ms > %.0f ms): 0x6007 = %d",
                    self.node_id,
                    (seen - self._master_last_seen) * 1000.0,
                    self._master_timeout_s * 1000.0,
                    self.od.held(0x6007, absent=1),
                )
                self._abort_connection(EmcyCode.HEARTBEAT, Reason.MASTER_HEARTBEAT, emcy=True)
                self._communication_error(now)
        elif self._master_lost(seen):
            self._bad("master_heartbeat_lost", "master heartbeat lost (drive not enabled)")
            self._communication_error(now)
        if self._master_timeout_s and self._master_last is not None:
            # Woken at the consumer's deadline, not only at the housekeeping tick: the loss
            # is acted on within a fraction of a millisecond of the consumer time.
            due = self._master_last + self._master_timeout_s + 1e-4
            if self._next_heartbeat is None or due < self._next_heartbeat:
                return due
        return self._next_heartbeat

    def _communication_error(self, now: float) -> None:
        """CiA 301 0x1029:01, what a communication error (here: the master's heartbeat lost)
        does to the NMT state: 0 (its default) PRE-OPERATIONAL if OPERATIONAL, 1 no change,
        2 STOPPED. No PDOs in either: a master must send NMT start again."""
        od = self.od
        behaviour = od.stored(0x1029, 1) if 0x1029 in od.object_dictionary else 1  # no change
        if behaviour == 0 and self.nmt is NmtState.OPERATIONAL:
            self.on_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, now)
        elif behaviour == 2:
            self.on_nmt(NmtCommand.STOP, now)

    def _master_lost(self, seen: float) -> bool:
        """The master's heartbeat overdue at ``seen``: disarmed until its next heartbeat."""
        timeout_s, last = self._master_timeout_s, self._master_last
        if not (timeout_s and last is not None and seen - last > timeout_s):
            return False
        self._master_last = None
        return True

    def sync_watchdog_due(self) -> float | None:
        """When the SYNC watchdog fires unless a SYNC comes first (None: not armed)."""
        timeout_s = self.settings.watchdog.sync_timeout_s
        if not (timeout_s and self.powered):
            return None
        return self._last_sync + timeout_s

    def check_sync_watchdog(self, now: float) -> bool:
        """Fault the drive if no SYNC came for ``sync_timeout_s`` up to ``now``."""
        due = self.sync_watchdog_due()
        if due is None or now < due:
            return False
        self.raise_fault(EmcyCode.COMMUNICATION, ErrorRegister.COMMUNICATION, Reason.SYNC_TIMEOUT)
        return True

    def _send_heartbeat_now(self, now: float) -> None:
        if not self._heartbeat_s:
            return
        self.send(cia402.heartbeat_id(self.node_id), cia402.encode_heartbeat(self.nmt))
        nxt = (self._next_heartbeat or now) + self._heartbeat_s
        self._next_heartbeat = nxt if nxt > now else now + self._heartbeat_s

    def _reset_watchdog(self, now: float | None) -> None:
        """Arm the watchdog afresh: on entering OPERATION ENABLED (and at boot, disarmed)."""
        self._syncs_without_rpdo = 0
        self._rpdo_since_sync = True  # the command that enabled counts as this period's
        # The SYNC timeout counts from the enable at the latest: a master may enable first
        # and start its SYNCs right after. Before any enable there is nothing to time out.
        self._last_sync = now if now is not None else float("inf")

    # -- faults ---------------------------------------------------------------------------------

    def raise_fault(self, code: int, register: int, reason: int) -> None:
        """Fault reaction: current 0 at once (the power stage opens), FAULT, EMCY."""
        if self.state is State402.FAULT and code == self.error_code:
            return
        old = self.state
        self.state = State402.FAULT  # through FAULT REACTION ACTIVE within this call
        self.error_code = code
        self.error_register |= ErrorRegister.GENERIC | register
        self.error_history.insert(0, code)
        del self.error_history[ERROR_HISTORY_LEN:]
        log.warning(
            "node %d: FAULT %#06x (%s) from %s", self.node_id, code, reason_name(reason), old.value
        )
        self._emcy(code, self.error_register, reason)

    def raise_named_fault(self, name: str) -> None:
        code, register = DRIVE_FAULTS[name]
        self.raise_fault(code, register, Reason.INJECTED)

    def _fault_reset(self, now: float) -> None:
        log.info("node %d: fault reset (was %#06x)", self.node_id, self.error_code)
        self.error_code = 0
        self.error_register = 0
        self._overcurrent_syncs = 0
        self._emcy(EmcyCode.NO_ERROR, 0, Reason.NONE)

    def _emcy(self, code: int, register: int, reason: int) -> None:
        if self.nmt not in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL):
            return  # CiA 301: no EMCY in STOPPED
        self.send(
            cia402.emcy_id(self.node_id), cia402.encode_emcy(code, register, bytes((reason,)))
        )

    def _emcy_clear_if_ok(self) -> None:
        if self.state is not State402.FAULT:
            self._emcy(EmcyCode.NO_ERROR, self.error_register, Reason.NONE)

    # -- object dictionary hooks (SDO) ----------------------------------------------------------

    def _on_od_read(self, index: int, subindex: int, od) -> int | None:
        live = _LIVE_OBJECTS.get(index)
        if live is not None:
            return getattr(self, live)
        if index == 0x6064:
            return self.host.position_counts(self.node_id)
        if index == 0x606C:
            return self.host.velocity_counts(self.node_id)
        if index in (0x6077, 0x6078):
            torque, current = self.host.actual_per_mille(self.node_id)
            return torque if index == 0x6077 else current
        if index == 0x1003:
            if subindex == 0:
                return len(self.error_history)
            return self.error_history[subindex - 1] if subindex <= len(self.error_history) else 0
        return None

    def _on_od_write(self, index: int, subindex: int, od, data: bytes) -> None:
        """Check and act on an SDO write; raising SdoAbortedError rejects it unstored."""
        value = od.decode_raw(data)
        if index == 0x6040:
            self.on_controlword(value, self.host.now())
        elif index == 0x6060:
            if value not in SUPPORTED_MODES:
                raise SdoAbortedError(SdoAbort.VALUE_INVALID)
            self.mode = value
        elif index == 0x6071:
            self.target = value
        elif index == 0x6073:
            self.max_current = value
            self._update_torque_limit()
        elif index == 0x6072:
            self.max_torque = value
            self._update_torque_limit()
        elif index == 0x6007:
            if value not in (1, 2, 3):  # 0 (no reaction) would leave the current on
                raise SdoAbortedError(SdoAbort.VALUE_INVALID)
        elif index == 0x1029:
            if value not in (0, 1, 2):  # CiA 301's; the rest is the manufacturer's
                raise SdoAbortedError(SdoAbort.VALUE_INVALID)
        elif index == 0x60C2 and subindex == 2:
            fixed = self.settings.interpolation_time_index
            if fixed is not None and value != fixed:  # the drive's one index (Nanotec: -3)
                raise SdoAbortedError(SdoAbort.VALUE_INVALID)
            # The index comes last (value x 10^index s): the pair must be this drive's cycle,
            # or the master runs another period than the physics here.
            period_s = self.od.stored(0x60C2, 1) * 10.0**value
            if abs(period_s - self.settings.period_s) > 1e-9:
                raise SdoAbortedError(SdoAbort.VALUE_INVALID)
        elif index == 0x1017:
            self._heartbeat_s = value / 1000.0
            self._next_heartbeat = None
            if value:
                self._next_heartbeat = self.host.now() + self._heartbeat_s
        elif index == 0x1016:
            self._set_consumer(value)
            self.host.dispatch_changed()
        elif index == 0x1005:
            if value & (1 << 30) or value & (1 << 29):
                raise SdoAbortedError(SdoAbort.VALUE_INVALID)  # not a SYNC producer; 11-bit
            self.sync_cob_id = value & 0x7FF
            self.host.dispatch_changed()
        elif index == 0x1019:
            if value == 1 or value > cia402.SYNC_COUNTER_MAX:
                raise SdoAbortedError(SdoAbort.VALUE_INVALID)
            self.sync_overflow = value or cia402.SYNC_COUNTER_MAX
            self.host.dispatch_changed()
        elif index == 0x1007:
            self.sync_window_s = self._sync_window(value)
        elif index == 0x1003:
            if value != 0:
                raise SdoAbortedError(SdoAbort.VALUE_INVALID)
            self.error_history.clear()
        elif index in self._pdo_at:
            direction, i = self._pdo_at[index]
            channels = self.tpdos if direction == "tx" else self.rpdos
            old = channels[i].cfg
            cfg = pdo.apply_write(self.od.object_dictionary, old, index, subindex, value)
            channels[i] = self._compile(cfg)
            self._pdos_changed()
            self.host.dispatch_changed()

    # -- out --------------------------------------------------------------------------------------

    def send(self, can_id: int, data: bytes) -> None:
        if self.silent:
            self.counters["tx_suppressed_silent"] += 1
            return
        self.host.send(self.node_id, can_id, data)

    def _bad(self, kind: str, detail: str) -> None:
        self.counters[kind] += 1
        if self.counters[kind] == 1:
            log.warning("node %d: %s (counted as %r; logged once)", self.node_id, detail, kind)
