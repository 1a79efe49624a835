"""All emulated drives of one bus, their shared physics (LinkBank) and the two timing modes.

One thread owns everything: it receives every frame (``bus.recv``, or on SocketCAN one
``recvmsg`` on the bus's socket, see `SocketcanReceiver`) and dispatches it by
COB-ID from a table (no canopen objects on the SYNC -> TPDO path: precompiled structs, one
reused `can.Message` per TPDO, one ``bus.send`` per frame), and between frames it runs the
housekeeping (heartbeats, timeouts, delayed frames, floods, control requests).

Timing (DESIGN.md "Timing"):

- lockstep: the physics advances exactly one period per SYNC. On SYNC k (k > 0) the command
  held since TPDO k-1 is applied over [t_{k-1}, t_k) (``bank.apply``), then the links are
  sampled (``bank.measure``) and the TPDOs of sample k go out. The command that counts for
  period k is the last RPDO received after TPDO k and before SYNC k+1. The physics clock k
  counts every SYNC since start; a master that wants a run to match offline ``simulate``
  brings the drives up before it sends its first SYNC (statusword and all are readable by SDO).
- realtime: the physics follows CLOCK_MONOTONIC from the first SYNC that finds a drive
  OPERATION ENABLED (before it the links are held, as by a brake): whenever something happens
  (a SYNC, an RPDO, a housekeeping tick) it first advances as many whole periods as have
  elapsed, holding the current it had; a command applies from the period in which it arrives.
"""

from __future__ import annotations

import contextlib
import errno
import heapq
import itertools
import logging
import math
import socket
import struct
import threading
import time
from abc import ABC, abstractmethod
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

import can
import numpy as np

from dedc_hil.config import ConfigError, Scenario, from_mapping
from dedc_hil.control import units
from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.cia402 import NmtCommand, NmtState
from dedc_hil.plant.links import LinkBank
from sim_device.config import FaultSpec, SimConfig
from sim_device.faults import FaultInjector, TpdoAction
from sim_device.node import DriveNode, NodeSettings
from sim_device.truth import NullTruth, TruthSink

log = logging.getLogger("sim_device")

TICK_S = 0.01  # housekeeping at least this often (heartbeats, timeouts, control requests)
MAX_CATCH_UP_S = 10.0  # realtime: a stall longer than this skips physics time (logged)
FLOOD_BURST_MAX = 64  # foreign frames per housekeeping pass, so a flood never starves receive
SEND_TIMEOUT_S = 0.005  # socketcan: wait this long for room in the tx queue, then count a drop
WALL_CLOCK_STAMPS = frozenset({"SocketcanBus", "VirtualBus"})  # msg.timestamp is time.time()
CLOCK_EVERY = 64  # frames between real clock reads when frame stamps stand in for the clock


class EmulatorState(Enum):
    NEW = "new"
    RUNNING = "running"
    STOPPED = "stopped"
    FAILED = "failed"


# -- timing modes ---------------------------------------------------------------------------------


class Timing(ABC):
    """How the physics clock follows the bus; the emulator calls these at the right moments."""

    name = ""

    def __init__(self, emu: Emulator):
        self.emu = emu

    def start(self, now: float) -> None:  # noqa: B027
        pass

    @abstractmethod
    def on_sync(self, now: float) -> None:
        """Before the sample of this SYNC is taken."""

    def before_command(self, now: float) -> None:  # noqa: B027
        """Before an RPDO (or an SDO write) changes what the drive applies."""

    def on_tick(self, now: float) -> None:  # noqa: B027
        pass


class Lockstep(Timing):
    name = "lockstep"

    def __init__(self, emu: Emulator):
        super().__init__(emu)
        self._sampled = False

    def on_sync(self, now: float) -> None:
        if self._sampled:
            self.emu.advance_one()
        self._sampled = True


class Realtime(Timing):
    """Physics on CLOCK_MONOTONIC from the first SYNC that finds a drive OPERATION ENABLED.

    Until then the links stand still, as if held by their brakes (a CiA 402 drive releases its
    holding brake when it enables): a loaded link cannot run away while the master brings the
    drives up, and physics time 0 is the master's first cycle, as in lockstep.
    """

    name = "realtime"

    def start(self, now: float) -> None:
        self.t0: float | None = None
        self.t0_realtime_ns = 0

    def on_sync(self, now: float) -> None:
        if self.t0 is None:
            if not any(node.powered for node in self.emu.nodes):
                return
            self.t0 = now
            self.t0_realtime_ns = time.time_ns() - round((self.emu.clock() - now) * 1e9)
            log.info("realtime physics started at the first SYNC in OPERATION ENABLED")
        self.catch_up(now)

    def catch_up(self, now: float) -> None:
        if self.t0 is None:
            return
        emu = self.emu
        due = int((now - self.t0) / emu.period_s)
        n = due - emu.bank.k
        limit = int(MAX_CATCH_UP_S / emu.period_s)
        if n > limit:
            skipped = n - limit
            self.t0 += skipped * emu.period_s
            emu.count("realtime_stall", f"stalled: skipped {skipped} periods of physics")
            n = limit
        for _ in range(n):
            emu.advance_one()

    before_command = catch_up
    on_tick = catch_up


TIMINGS = {"lockstep": Lockstep, "realtime": Realtime}


@dataclass
class _Delayed:
    due: float
    seq: int
    node_id: int
    can_id: int
    data: bytes

    def __lt__(self, other: _Delayed) -> bool:
        return (self.due, self.seq) < (other.due, other.seq)


# -- receiving -----------------------------------------------------------------------------------


class Receiver:
    """``recv(timeout)`` for the bus loop: python-can's own, the portable default."""

    def __init__(self, bus: can.BusABC):
        self.recv = bus.recv

    def close(self) -> None:  # noqa: B027 - nothing to undo by default
        pass


class SocketcanReceiver(Receiver):
    """One ``recvmsg`` per frame on the bus's own SocketCAN socket, instead of three calls.

    python-can's ``recv`` reads the clock, ``select``s, then ``recvmsg``s; inside a VM each
    syscall can cost as much as the frame. Here the socket's SO_RCVTIMEO does the waiting,
    so a frame that is there costs one syscall; the timeout is only set again when the loop
    wants a clearly different one. Sending stays python-can's ``bus.send``. Frames are
    parsed by python-can's own ``capture_message``, so nothing about them changes.
    """

    def __init__(self, bus: can.BusABC):
        from can.interfaces.socketcan.socketcan import capture_message

        self._capture = capture_message
        self._sock = bus.socket
        self._timeout: float | None = None
        self._saved = self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, 16)
        self.recv = self._recv

    def _recv(self, timeout: float | None) -> can.Message | None:
        want = TICK_S if timeout is None else max(min(timeout, TICK_S), 1e-4)
        current = self._timeout
        if current is None or abs(want - current) > 0.25 * current:
            sec, usec = divmod(round(want * 1e6), 1_000_000)
            self._sock.setsockopt(
                socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", sec, usec)
            )
            self._timeout = want
        try:
            return self._capture(self._sock)
        except can.CanOperationError as exc:
            if exc.error_code in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR):
                return None
            raise

    def close(self) -> None:
        # The bus belongs to the caller: leave its socket as python-can expects it.
        with contextlib.suppress(OSError):
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, self._saved)


def _is_socketcan(bus: can.BusABC) -> bool:
    return type(bus).__name__ == "SocketcanBus" and isinstance(
        getattr(bus, "socket", None), socket.socket
    )


def make_receiver(bus: can.BusABC) -> Receiver:
    if _is_socketcan(bus):
        return SocketcanReceiver(bus)
    return Receiver(bus)


# -- the emulator ---------------------------------------------------------------------------------


class Emulator:
    """The drives of ``cfg.node_ids`` on ``bus``, link j of the scenario behind node j.

    Use as a context manager (a background thread, for tests and the demo) or call
    `run()` in the calling thread (the CLI). The bus belongs to the caller.
    """

    def __init__(
        self,
        cfg: SimConfig,
        scenario: Scenario,
        bus: can.BusABC,
        *,
        mode: str | None = None,
        truth: TruthSink | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        if scenario.drive is None:
            raise ConfigError(
                "scenario: drive: the emulator needs drive units (see build_scenario)"
            )
        if scenario.n_links != len(cfg.node_ids):
            raise ConfigError(
                f"scenario: plant.links: {scenario.n_links} links for {len(cfg.node_ids)} nodes"
            )
        self.cfg = cfg
        self.scenario = scenario
        self.bus = bus
        self.mode = mode or cfg.mode
        self.period_s = scenario.period_s
        self._period_ns = round(scenario.period_s * 1e9)
        self.clock = clock
        self.truth = truth or NullTruth()
        self.counters: Counter = Counter()
        self.bank = LinkBank(scenario)
        drive = scenario.drive
        self.rated_current_A = drive.rated_current_A
        links = scenario.plant.links
        rated_torque = [drive.rated_torque_Nm or link.K * drive.rated_current_A for link in links]
        self._torque_scale = [
            1000.0 * link.K / t for link, t in zip(links, rated_torque, strict=True)
        ]
        self.nodes: list[DriveNode] = []
        for link, torque_Nm, node_id in zip(links, rated_torque, cfg.node_ids, strict=True):
            if link.current_limit_A is None:
                max_pm = cia402.I16_MAX
            else:
                max_pm = min(
                    cia402.I16_MAX, math.ceil(1000 * link.current_limit_A / drive.rated_current_A)
                )
            settings = NodeSettings(
                node_id=node_id,
                eds=cfg.eds,
                heartbeat_ms=cfg.heartbeat_ms,
                watchdog=cfg.watchdog,
                checks=cfg.checks,
                rated_current_A=drive.rated_current_A,
                rated_torque_Nm=torque_Nm,
                counts_per_rev=drive.encoder_counts_per_rev,
                max_current_per_mille=max_pm,
                period_s=scenario.period_s,
            )
            self.nodes.append(DriveNode(settings, self, self.counters))
        self.by_id = {n.node_id: n for n in self.nodes}
        self._column = {n.node_id: j for j, n in enumerate(self.nodes)}
        self._tpdo_msgs = [
            can.Message(arbitration_id=n.tpdo.cob_id, is_extended_id=False, data=bytes(8))
            for n in self.nodes
        ]
        self.faults = FaultInjector(cfg.node_ids, scenario.period_s, cfg.faults.seed)
        for spec in cfg.faults.plan:
            self.faults.add(spec, now_cycle=0)
        self.timing: Timing = TIMINGS[self.mode](self)
        n = len(self.nodes)
        self._torque_pm = [0] * n
        self._applied = [0.0] * n
        self._counts = self.bank.measure().counts
        self._check_encoder = cfg.checks.encoder_max_step_counts > 0
        self.sync_count = 0  # SYNCs received
        self._sync_counter: int | None = None
        self._sync_overflow = cia402.SYNC_COUNTER_MAX
        self._dispatch: dict[int, Callable[[can.Message, float], None]] = {}
        self._dispatch_dirty = True
        self._kernel_ids: list[int] | None = None
        self._down_since: float | None = None  # monotonic time the bus went down
        self._delayed: list[_Delayed] = []
        self._seq = itertools.count()
        self._flood_next: dict[int, float] = {}
        self._faults_were_active = self.faults.active
        self._wake = 0.0
        self._requests: deque = deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop_thread_id: int | None = None
        self.state = EmulatorState.NEW
        self.failure: BaseException | None = None
        self._now = clock()

    # -- lifecycle ----------------------------------------------------------------------------

    def __enter__(self) -> Emulator:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def start(self) -> None:
        """Run the bus loop on a background thread (boot-up messages go out before return)."""
        booted = threading.Event()
        self._thread = threading.Thread(
            target=self.run, kwargs={"booted": booted}, name="dedc-sim", daemon=True
        )
        self._thread.start()
        booted.wait(5.0)

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    def request_stop(self) -> None:
        """Async-signal-safe: the loop ends within one housekeeping tick."""
        self._stop.set()

    def run(self, booted: threading.Event | None = None) -> None:
        """The bus loop; returns on stop(), raises nothing (a bus failure sets `failure`)."""
        self._loop_thread_id = threading.get_ident()
        self.state = EmulatorState.RUNNING
        log.info(
            "emulating nodes %s (%s, period %g s, %d links) on %s",
            list(self.cfg.node_ids),
            self.mode,
            self.period_s,
            self.bank.n_links,
            getattr(self.bus, "channel_info", "bus"),
        )
        try:
            self.truth.start()
            now = self._now = self.clock()
            self.timing.start(now)
            self._apply_silence(self.bank.k)  # a node silent from cycle 0 has no boot-up either
            for node in self.nodes:
                node.boot(now)
            self._rebuild_dispatch()
            if booted is not None:
                booted.set()
            self._loop()
            self.state = EmulatorState.STOPPED
        except can.CanError as exc:
            self.failure = exc
            self.state = EmulatorState.FAILED
            log.error("bus failure: %s", exc)
        except Exception as exc:  # a bug: record it, stop cleanly, let the caller report it
            self.failure = exc
            self.state = EmulatorState.FAILED
            log.exception("emulator stopped by an internal error")
        finally:
            if booted is not None:
                booted.set()
            try:
                self.truth.finish()
            finally:
                self._fail_pending_requests()
                self._log_summary()

    def _loop(self) -> None:
        receiver = make_receiver(self.bus)
        try:
            self._loop_with(receiver.recv)
        finally:
            receiver.close()

    def _loop_with(self, recv: Callable[[float], can.Message | None]) -> None:
        clock = self.clock
        stop = self._stop
        now = self._now = clock()
        self._wake = now
        # A frame's time is its receive timestamp (the kernel's CLOCK_REALTIME on socketcan),
        # mapped onto our monotonic clock: no clock read per frame, which is a syscall inside
        # some VMs and would cost as much as the frame. The mapping is renewed at every
        # housekeeping pass, so a slewing wall clock cannot drift it.
        # Only where the stamps are wall-clock time (other interfaces stamp with a device
        # clock), and with a real clock read every CLOCK_EVERY frames whatever the stamps say.
        use_stamps = clock is time.monotonic and type(self.bus).__name__ in WALL_CLOCK_STAMPS
        offset = now - time.time()
        frames = 0
        while not stop.is_set():
            timeout = self._wake - now
            try:
                msg = recv(timeout if timeout > 0 else 0.0)
            except can.CanOperationError as exc:
                if exc.error_code != errno.ENETDOWN:
                    raise
                self._bus_down(exc)
                stop.wait(TICK_S)
                msg = None
            if msg is None:
                now = clock()
            else:
                frames += 1
                stamp = msg.timestamp
                if use_stamps and stamp and frames % CLOCK_EVERY:
                    now = stamp + offset
                    if now < self._now:
                        now = self._now  # a frame that waited in the queue: no going back
                else:
                    now = clock()
                self._now = now
                if self._down_since is not None:
                    self._bus_back()
                self._on_message(msg, now)
            self._now = now
            if now >= self._wake:
                now = self._now = clock()
                offset = now - time.time()
                self._wake = self._housekeeping(now)

    # -- frames in ------------------------------------------------------------------------------

    def _on_message(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame:
            self.count("error_frame", "CAN error frame received")
            return
        if msg.is_remote_frame:
            self.count("remote_frame", f"remote frame {msg.arbitration_id:#x} (not served)")
            return
        if msg.is_extended_id:
            self.count("extended_id", f"29-bit frame {msg.arbitration_id:#x}")
            return
        if self._dispatch_dirty:
            self._rebuild_dispatch()
        handler = self._dispatch.get(msg.arbitration_id)
        if handler is None:
            self.count("unknown_id", f"frame with unknown id {msg.arbitration_id:#05x}")
            return
        handler(msg, now)

    def _rebuild_dispatch(self) -> None:
        table: dict[int, Callable[[can.Message, float], None]] = {cia402.NMT_ID: self._on_nmt}
        for node in self.nodes:
            table[node.sync_cob_id] = self._on_sync
            table[cia402.sdo_rx_id(node.node_id)] = self._sdo_handler(node)
            if node.rpdo.valid:
                table[node.rpdo.cob_id] = self._rpdo_handler(node)
            if node.master_id and node.master_id not in self.by_id:
                table[cia402.heartbeat_id(node.master_id)] = self._on_master_heartbeat
        self._dispatch = table
        self._dispatch_dirty = False
        self._filter_in_kernel(table)
        self._sync_overflow = self.nodes[0].sync_overflow  # 0x1019: where the counter wraps

    def _filter_in_kernel(self, ids) -> None:
        """Let only the frames of the dispatch table through the socket, like the acceptance
        filter of a real drive's CAN controller: a babbling node at full rate then costs the
        kernel, not this Python loop (which would fall behind and fault on the SYNC timeout).
        Error frames have their own filter and still arrive. Elsewhere (the virtual bus) the
        table lookup is the filter, and foreign frames are counted."""
        if not _is_socketcan(self.bus):  # CAN_RAW_FILTER
            return
        wanted = sorted(ids)
        if wanted == self._kernel_ids:
            return
        self.bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in wanted])
        self._kernel_ids = wanted
        log.debug("kernel receive filter: %s", ", ".join(f"{i:#05x}" for i in wanted))

    def dispatch_changed(self) -> None:
        self._dispatch_dirty = True
        for node, msg in zip(self.nodes, self._tpdo_msgs, strict=True):
            msg.arbitration_id = node.tpdo.cob_id

    def _on_nmt(self, msg: can.Message, now: float) -> None:
        data = msg.data
        if len(data) != 2:
            self.count("nmt_wrong_dlc", f"NMT frame of {len(data)} bytes")
            return
        command, target = data[0], data[1]
        if target == 0:
            for node in self.nodes:
                node.on_nmt(command, now)
            return
        node = self.by_id.get(target)
        if node is None:
            self.count("nmt_other_node", f"NMT for node {target} (not emulated here)", warn=False)
            return
        node.on_nmt(command, now)

    def _sdo_handler(self, node: DriveNode) -> Callable[[can.Message, float], None]:
        def on_sdo(msg: can.Message, now: float) -> None:
            self.timing.before_command(now)
            node.on_sdo(bytes(msg.data), msg.timestamp)

        return on_sdo

    def _rpdo_handler(self, node: DriveNode) -> Callable[[can.Message, float], None]:
        if isinstance(self.timing, Lockstep):  # nothing to do before a command in lockstep
            return lambda msg, now: node.on_rpdo(msg.data, now)
        before = self.timing.before_command

        def on_rpdo(msg: can.Message, now: float) -> None:
            before(now)
            node.on_rpdo(msg.data, now)

        return on_rpdo

    def _on_master_heartbeat(self, msg: can.Message, now: float) -> None:
        if len(msg.data) < 1:
            self.count("heartbeat_wrong_dlc", "master heartbeat without a state byte")
            return
        source = msg.arbitration_id - cia402.HEARTBEAT_BASE
        for node in self.nodes:
            if node.master_id == source:
                node.on_master_heartbeat(now)

    def _on_sync(self, msg: can.Message, now: float) -> None:
        data = msg.data
        if len(data) > 1:
            self.count("sync_wrong_dlc", f"SYNC of {len(data)} bytes (not processed)")
            for node in self.nodes:
                node.on_sync_length_error(len(data))
            return
        if data:
            counter = data[0]
            if not cia402.SYNC_COUNTER_MIN <= counter <= cia402.SYNC_COUNTER_MAX:
                self.count("sync_bad_counter", f"SYNC counter {counter} outside 1..240")
                return
            last = self._sync_counter
            if last is not None and counter != cia402.next_sync_counter(last, self._sync_overflow):
                self.count("sync_counter_jump", f"SYNC counter {last} -> {counter}")
            self._sync_counter = counter
        self.sync_count += 1
        for node in self.nodes:
            node.on_sync(now)  # watchdog first: a node that faults here applies 0 from now on
        self.timing.on_sync(now)
        self._sample_and_send(now)

    # -- physics --------------------------------------------------------------------------------

    def advance_one(self) -> None:
        """Apply every drive's current over the present period and advance the bank by one."""
        targets = [node.applied_per_mille() for node in self.nodes]
        i_cmd = units.per_mille_to_current(np.array(targets, dtype=np.int64), self.rated_current_A)
        record = self.bank.apply(i_cmd)
        # Plain Python for a handful of links: numpy's per-call overhead is the larger cost.
        # round() and np.rint both round half to even.
        self._applied = applied = record.i.tolist()
        self._torque_pm = [
            max(-32768, min(32767, round(i * s)))
            for i, s in zip(applied, self._torque_scale, strict=True)
        ]
        if self.mode == "realtime":
            log_time_ns = self.timing.t0_realtime_ns + record.k * self._period_ns
        else:
            log_time_ns = record.k * self._period_ns
        self.truth.write(record, log_time_ns)

    def _sample_and_send(self, now: float) -> None:
        bank = self.bank
        k = bank.k
        faults = self.faults
        if faults.active:
            faults.expire(k)
            bank.encoder_offset_counts = faults.encoder_offsets(k, bank.n_links)
            self._apply_silence(k)
            for node_id, spec in faults.events_due(k):
                if spec.kind == "reset":  # reboots by itself: a power glitch, a watchdog
                    self.by_id[node_id].on_nmt(NmtCommand.RESET_NODE, now)
                else:
                    self.by_id[node_id].raise_named_fault(spec.fault)
        elif self._faults_were_active:
            bank.encoder_offset_counts = np.zeros(bank.n_links, dtype=np.int64)
            self._apply_silence(k)
        self._faults_were_active = faults.active
        counts = bank.measure().counts
        if faults.active:
            counts = faults.freeze(k, counts)
        self._counts = counts
        counts_list = counts.tolist()
        sync_count = self.sync_count
        for j, node in enumerate(self.nodes):
            c = counts_list[j]
            if self._check_encoder:
                node.check_encoder(c)
            if not node.tpdo_due(sync_count):
                continue
            payload = node.tpdo_payload(c, self._torque_pm[j])
            if faults.active:
                action, arg = faults.tpdo_action(node.node_id, k)
                if action is TpdoAction.DROP:
                    self.counters["tpdo_dropped"] += 1
                    continue
                if action is TpdoAction.DELAY:
                    window = node.sync_window_s
                    if window is not None and arg > window:
                        # 0x1007: a synchronous TPDO that cannot go out inside the window
                        # is not sent, so a late sample can never pass as the next one's.
                        self.counters["tpdo_outside_window"] += 1
                        continue
                    self.counters["tpdo_delayed"] += 1
                    item = _Delayed(
                        now + arg, next(self._seq), node.node_id, node.tpdo.cob_id, payload
                    )
                    heapq.heappush(self._delayed, item)
                    self._wake = min(self._wake, item.due)
                    continue
                if action is TpdoAction.WRONG_DLC:
                    self.counters["tpdo_wrong_dlc_sent"] += 1
                    payload = (payload + bytes(8))[:arg]
            if node.silent:
                self.counters["tx_suppressed_silent"] += 1
                continue
            msg = self._tpdo_msgs[j]
            msg.data = payload
            msg.dlc = len(payload)
            self._send_msg(msg)

    def _apply_silence(self, k: int) -> None:
        active = self.faults.active
        for node in self.nodes:
            node.silent = active and self.faults.silent(node.node_id, k)

    # -- NodeHost -------------------------------------------------------------------------------

    def now(self) -> float:
        return self._now

    def send(self, node_id: int, can_id: int, data: bytes) -> None:
        self._send_msg(can.Message(arbitration_id=can_id, is_extended_id=False, data=data))

    def _send_msg(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, SEND_TIMEOUT_S)
        except can.CanError as exc:
            if getattr(exc, "error_code", None) == errno.ENETDOWN:
                self._bus_down(exc)
            self.count("tx_failed", f"send of {msg.arbitration_id:#05x} failed: {exc}")
            return
        if self._down_since is not None:
            self._bus_back()

    def _bus_down(self, exc: can.CanError) -> None:
        """The interface went down (``ip link set vcan0 down``, a USB adapter pulled). A real
        drive stays powered: its SYNC watchdog zeroes the current, and it answers again once
        the link is back. So does this one. The kernel reports it once, to a receive or to a
        send, whichever comes first; later sends fail with ENETDOWN until the link is up."""
        if self._down_since is None:
            self._down_since = time.monotonic()
            self.counters["bus_down"] += 1
            log.warning("bus down (%s): the drives stay powered, waiting for it", exc)

    def _bus_back(self) -> None:
        log.warning("bus back after %.2f s", time.monotonic() - self._down_since)
        self._down_since = None

    def position_counts(self, node_id: int) -> int:
        return int(self._counts[self._column[node_id]])

    def actual_per_mille(self, node_id: int) -> tuple[int, int]:
        j = self._column[node_id]
        return self._torque_pm[j], self._current_per_mille(j)

    def _current_per_mille(self, j: int) -> int:
        """0x6078, current actual in 0.1 % of rated (computed when asked: rarely mapped)."""
        return max(-32768, min(32767, round(self._applied[j] * 1000.0 / self.rated_current_A)))

    # -- housekeeping ---------------------------------------------------------------------------

    def _housekeeping(self, now: float) -> float:
        self.timing.on_tick(now)
        if self.faults.active or self._faults_were_active:
            self._apply_silence(self.bank.k)  # windows open and close between SYNCs too
            self._faults_were_active = self.faults.active
        next_due = now + TICK_S
        for node in self.nodes:
            wake = node.tick(now)
            if wake is not None and wake < next_due:
                next_due = wake
        while self._delayed and self._delayed[0].due <= now:
            item = heapq.heappop(self._delayed)
            node = self.by_id[item.node_id]
            if not node.silent:
                self._send_msg(
                    can.Message(arbitration_id=item.can_id, is_extended_id=False, data=item.data)
                )
        if self._delayed and self._delayed[0].due < next_due:
            next_due = self._delayed[0].due
        if self.faults.active:
            wake = self._flood(now)
            if wake is not None and wake < next_due:
                next_due = wake
        while self._requests:
            self._serve_request(self._requests.popleft())
        return max(next_due, now + 1e-4)

    def _flood(self, now: float) -> float | None:
        floods = self.faults.floods(self.bank.k)
        active_ids = {f.id for f in floods}
        for fid in [fid for fid in self._flood_next if fid not in active_ids]:
            del self._flood_next[fid]
        wake = None
        for f in floods:
            due = self._flood_next.setdefault(f.id, now)
            gap = 1.0 / f.spec.rate_hz
            sent = 0
            while due <= now and sent < FLOOD_BURST_MAX:
                msg = can.Message(
                    arbitration_id=f.spec.can_id, is_extended_id=False, data=b"\xa5" * 8
                )
                self._send_msg(msg)
                self.counters["flood_sent"] += 1
                due += gap
                sent += 1
            if due < now - 1.0:
                due = now  # cannot keep up: do not build a backlog
            self._flood_next[f.id] = due
            wake = due if wake is None else min(wake, due)
        return wake

    # -- control requests (socket, signals, tests) -----------------------------------------------

    def submit(self, request: dict, timeout_s: float = 5.0) -> dict:
        """Run a control request on the emulator thread and wait for the reply."""
        if self.state is not EmulatorState.RUNNING:
            return self._handle_request(request)
        if threading.get_ident() == self._loop_thread_id:
            return self._handle_request(request)
        done = threading.Event()
        holder: dict = {}
        self._requests.append((request, done, holder))
        if not done.wait(timeout_s):
            return {"ok": False, "error": "emulator did not answer in time"}
        return holder["reply"]

    def submit_nowait(self, request: dict) -> None:
        """From a signal handler: queue and return."""
        self._requests.append((request, None, None))

    def _serve_request(self, item) -> None:
        request, done, holder = item
        reply = self._handle_request(request)
        if holder is not None:
            holder["reply"] = reply
        if done is not None:
            done.set()

    def _fail_pending_requests(self) -> None:
        while self._requests:
            _, done, holder = self._requests.popleft()
            if holder is not None:
                holder["reply"] = {"ok": False, "error": "emulator stopped"}
            if done is not None:
                done.set()

    def _handle_request(self, request: dict) -> dict:
        op = request.get("op")
        try:
            if op == "inject":
                spec = from_mapping(FaultSpec, request.get("fault"), "fault")
                fault = self.faults.add(spec, now_cycle=self.bank.k)
                return {"ok": True, "id": fault.id, "from_cycle": fault.start}
            if op == "inject_many":  # SIGUSR1: the config's specs, already validated
                ids = []
                for spec in request.get("faults", ()):
                    if not isinstance(spec, FaultSpec):
                        spec = from_mapping(FaultSpec, spec, "fault")
                    ids.append(self.faults.add(spec, now_cycle=self.bank.k).id)
                return {"ok": True, "ids": ids}
            if op == "clear":
                return {"ok": True, "removed": self.faults.clear(request.get("id"))}
            if op == "list":
                return {"ok": True, "faults": self.faults.listing()}
            if op == "status":
                return {"ok": True, **self.status()}
            if op == "stop":
                self._stop.set()
                return {"ok": True}
        except (ConfigError, ValueError) as exc:
            return {"ok": False, "error": str(exc)}
        return {"ok": False, "error": f"unknown op {op!r} (inject, clear, list, status, stop)"}

    def status(self) -> dict:
        return {
            "mode": self.mode,
            "k": self.bank.k,
            "syncs": self.sync_count,
            "nodes": {
                str(n.node_id): {
                    "nmt": NmtState(n.nmt).name,
                    "state": n.state.value,
                    "statusword": n.statusword,
                    "error_code": int(n.error_code),
                    "applied_per_mille": n.applied_per_mille(),
                    "silent": n.silent,
                }
                for n in self.nodes
            },
            "counters": dict(self.counters),
            "kernel_filter": self._kernel_ids,  # None: every frame reaches the loop
        }

    # -- bookkeeping ----------------------------------------------------------------------------

    def count(self, kind: str, detail: str, *, warn: bool = True) -> None:
        """Count an odd event; log the first of each kind only (a flood must not flood the log)."""
        self.counters[kind] += 1
        if self.counters[kind] == 1:
            log.log(
                logging.WARNING if warn else logging.INFO,
                "%s (counted as %r; logged once)",
                detail,
                kind,
            )

    def _log_summary(self) -> None:
        odd = {k: v for k, v in sorted(self.counters.items())}
        log.info(
            "stopped after %d SYNCs, physics at k=%d%s",
            self.sync_count,
            self.bank.k,
            f"; counters {odd}" if odd else "",
        )
