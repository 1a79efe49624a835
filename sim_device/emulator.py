"""All emulated drives of one bus, their shared physics (LinkBank) and the bus loop.

One thread owns everything: it receives every frame (`sim_device.receiver`) and dispatches it
by COB-ID from a table (`sim_device.frames_in`; no canopen objects on the SYNC -> TPDO path:
precompiled structs, one reused `can.Message` per TPDO, one ``bus.send`` per frame), and
between frames it runs the housekeeping (heartbeats, timeouts, the effects of active faults
in `sim_device.fault_effects`, control requests in `sim_device.requests`).

Timing (DESIGN.md "Timing"; `sim_device.timing`):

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

import errno
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from enum import Enum

import can
import numpy as np

from dedc_hil.config import ConfigError, Scenario
from dedc_hil.control import units
from dedc_hil.fieldbus.cia402 import I16_MAX, I16_MIN
from dedc_hil.fieldbus.profile import (
    DEFAULT_EDS,
    gear_fraction,
    load_profile,
    resolve_scenario,
)
from dedc_hil.fieldbus.virtual import InlineVirtualBus
from dedc_hil.plant.links import LinkBank
from sim_device import requests
from sim_device.config import NodeSettings, SimConfig
from sim_device.fault_effects import FaultEffects
from sim_device.faults import FaultInjector
from sim_device.frames_in import FramesIn
from sim_device.node import DriveNode
from sim_device.receiver import make_receiver
from sim_device.timing import TICK_S, TIMINGS, Timing
from sim_device.truth import NullTruth, TruthSink

log = logging.getLogger("sim_device")

SEND_TIMEOUT_S = 0.005  # socketcan: wait this long for room in the tx queue, then count a drop
WALL_CLOCK_STAMPS = frozenset({"SocketcanBus", "VirtualBus"})  # msg.timestamp is time.time()
CLOCK_EVERY = 64  # frames between real clock reads when frame stamps stand in for the clock


class EmulatorState(Enum):
    NEW = "new"
    RUNNING = "running"
    STOPPED = "stopped"
    FAILED = "failed"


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
        scenario = resolve_scenario(scenario)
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
        drives = scenario.drive_units()
        links = scenario.plant.links
        self.rated_current_A = [d.rated_current_A for d in drives]  # 0x6075, per link
        # The drive turns target torque (per-mille of 0x6076) into current through its own
        # torque constant; without one it derives 0x6076 from 0x6075 (K of its link).
        self.full_scale_A = np.array([d.full_scale_A for d in drives])
        rated_torque = [
            d.rated_torque_Nm or link.K * d.rated_current_A
            for d, link in zip(drives, links, strict=True)
        ]
        self._torque_scale = [1000.0 / a for a in self.full_scale_A.tolist()]
        self.nodes: list[DriveNode] = []
        for link, d, torque_Nm, node_id in zip(
            links, drives, rated_torque, cfg.node_ids, strict=True
        ):
            if link.current_limit_A is None:
                max_pm = I16_MAX
            else:
                max_pm = min(I16_MAX, math.ceil(1000 * link.current_limit_A / d.rated_current_A))
            prof = load_profile(d.profile) if d.profile is not None else None
            settings = NodeSettings(
                node_id=node_id,
                eds=cfg.eds or (prof.eds if prof is not None else DEFAULT_EDS),
                heartbeat_ms=0 if node_id in cfg.heartbeat_off_nodes else cfg.heartbeat_ms,
                watchdog=cfg.watchdog,
                checks=cfg.checks,
                rated_current_A=d.rated_current_A,
                rated_torque_Nm=torque_Nm,
                full_scale_A=d.full_scale_A,
                counts_per_rev=d.encoder_counts_per_rev,
                max_current_per_mille=max_pm,
                period_s=scenario.period_s,
                profile=prof if cfg.boot_mapping == "profile" else None,
                gear_ratio=gear_fraction(d.gear_ratio),
                interpolation_time_index=cfg.interpolation_time_index,
            )
            self.nodes.append(DriveNode(settings, self, self.counters))
        self.by_id = {n.node_id: n for n in self.nodes}
        self._column = {n.node_id: j for j, n in enumerate(self.nodes)}
        # One reused frame per TPDO of each node (its COB-ID follows the mapping).
        self._tpdo_msgs = [
            [
                can.Message(arbitration_id=t.cob_id, is_extended_id=False, data=bytes(8))
                for t in n.tpdos
            ]
            for n in self.nodes
        ]
        self.faults = FaultInjector(cfg.node_ids, scenario.period_s, cfg.faults.seed)
        for spec in cfg.faults.plan:
            self.faults.add(spec, now_cycle=0)
        self.effects = FaultEffects(self)
        self.timing: Timing = TIMINGS[self.mode](self)
        self.frames_in = FramesIn(self)
        n = len(self.nodes)
        self._torque_pm = [0] * n
        self._applied = [0.0] * n
        first = self.bank.measure()
        self._counts = first.counts
        self._velocity = first.velocity_counts
        self._check_encoder = cfg.checks.encoder_max_step_counts > 0
        self.sync_count = 0  # SYNCs received
        self._down_since: float | None = None  # monotonic time the bus went down
        self._wake = 0.0
        self.requests = requests.ControlRequests(self)
        self._stop = threading.Event()
        self._kick: threading.Event | None = None  # wakes the inline loop's thread early
        self._thread: threading.Thread | None = None
        self.loop_thread_id: int | None = None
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
        self.request_stop()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    def request_stop(self) -> None:
        """Async-signal-safe: the loop ends within one housekeeping tick."""
        self._stop.set()
        if self._kick is not None:
            self._kick.set()

    def run(self, booted: threading.Event | None = None) -> None:
        """The bus loop; returns on stop(), raises nothing (a bus failure sets `failure`)."""
        self.loop_thread_id = threading.get_ident()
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
            self.effects.apply_silence(self.bank.k)  # silent from cycle 0: no boot-up either
            for node in self.nodes:
                node.boot(now)
            self.frames_in.rebuild()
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
                self.requests.fail_pending()
                self._log_summary()

    def _loop(self) -> None:
        if isinstance(self.bus, InlineVirtualBus):
            self._loop_inline(self.bus)
            return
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
        heard = now  # the time up to which the bus has been read (see node.tick)
        # A frame's time is its receive timestamp (the kernel's CLOCK_REALTIME on socketcan),
        # mapped onto our monotonic clock: no clock read per frame, which is a syscall inside
        # some VMs and would cost as much as the frame. The mapping is renewed at every
        # housekeeping pass, so a slewing wall clock cannot drift it.
        # Only where the stamps are wall-clock time (other interfaces stamp with a device
        # clock), and with a real clock read every CLOCK_EVERY frames whatever the stamps say.
        use_stamps = clock is time.monotonic and type(self.bus).__name__ in WALL_CLOCK_STAMPS
        offset = now - time.time()
        frames = 0
        on_message = self.frames_in.on_message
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
                now = heard = clock()  # the socket is empty: every frame so far is in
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
                on_message(msg, now)
                # Read up to this frame's own time (not the clock: more may be queued behind)
                heard = min(now, stamp + offset) if use_stamps and stamp else now
            self._now = now
            if now >= self._wake:
                now = self._now = clock()
                offset = now - time.time()
                self._wake = self._housekeeping(now, heard)

    def _loop_inline(self, bus: InlineVirtualBus) -> None:
        """Frames are handled in the sender's thread (`_on_frame_inline`, under the channel's
        lock); this thread only keeps time: housekeeping when due, and control requests."""
        kick = self._kick = threading.Event()
        stop, clock = self._stop, self.clock
        with bus.lock:
            self._wake = self._now = clock()
            bus.attach(self._on_frame_inline)
        try:
            while not stop.is_set():
                with bus.lock:
                    now = max(clock(), self._now)
                    self._now = now
                    if now >= self._wake:
                        self._wake = self._housekeeping(now, now)
                    kick.clear()
                    timeout = self._wake - now
                kick.wait(timeout)
        finally:
            bus.detach()
            self._kick = None
        if self.failure is not None:
            raise self.failure

    def _on_frame_inline(self, msg: can.Message) -> None:
        """A frame, in the sending thread: what `_loop_with` does per frame. Every frame sent
        so far has been handled, so the bus is heard up to now."""
        if self.failure is not None:
            return
        try:
            now = self._now = max(self.clock(), self._now)
            self.frames_in.on_message(msg, now)
        except Exception as exc:  # the emulator's bug, not the sender's: run() reports it
            self.failure = exc
            self.request_stop()

    # -- frames in: sim_device.frames_in -------------------------------------------------------

    def dispatch_changed(self) -> None:
        self.frames_in.changed()
        for node, msgs in zip(self.nodes, self._tpdo_msgs, strict=True):
            for t, msg in zip(node.tpdos, msgs, strict=True):
                msg.arbitration_id = t.cob_id

    def on_sync(self, now: float) -> None:
        """A SYNC that decoded: the watchdogs, the physics clock, then this sample's TPDOs."""
        self.sync_count += 1
        self.timing.before_sync(now)  # a late SYNC: a watchdog that fell due before it acts
        for node in self.nodes:
            node.on_sync(now)  # watchdog first: a node that faults here applies 0 from now on
        self.timing.on_sync(now)
        self._sample_and_send(now)

    # -- physics --------------------------------------------------------------------------------

    def advance_one(self) -> None:
        """Apply every drive's current over the present period and advance the bank by one."""
        targets = [node.applied_per_mille() for node in self.nodes]
        i_cmd = units.per_mille_to_current(np.array(targets, dtype=np.int64), self.full_scale_A)
        record = self.bank.apply(i_cmd)
        # Plain Python for a handful of links: numpy's per-call overhead is the larger cost.
        # round() and np.rint both round half to even.
        self._applied = applied = record.i.tolist()
        self._torque_pm = [
            max(I16_MIN, min(I16_MAX, round(i * s)))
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
        effects = self.effects
        if faults.active or effects.were_active:
            effects.before_sample(k, now)
        m = bank.measure()
        counts = m.counts
        if faults.active:
            counts = faults.freeze(k, counts)
        self._counts = counts
        self._velocity = m.velocity_counts
        counts_list = counts.tolist()
        velocity_list = None if m.velocity_counts is None else m.velocity_counts.tolist()
        sync_count = self.sync_count
        for j, node in enumerate(self.nodes):
            c = counts_list[j]
            if self._check_encoder:
                node.check_encoder(c)
            v = None if velocity_list is None else velocity_list[j]
            msgs = self._tpdo_msgs[j]
            for i in node.tpdos_due(sync_count):
                payload = node.tpdo_payload(i, c, self._torque_pm[j], v)
                msg = msgs[i]
                if faults.active:
                    payload = effects.tpdo(node, msg.arbitration_id, payload, k, now)
                    if payload is None:
                        continue
                if node.silent:
                    self.counters["tx_suppressed_silent"] += 1
                    continue
                msg.data = payload
                msg.dlc = len(payload)
                self.send_frame(msg)

    # -- NodeHost -------------------------------------------------------------------------------

    def now(self) -> float:
        return self._now

    def send(self, node_id: int, can_id: int, data: bytes) -> None:
        self.send_frame(can.Message(arbitration_id=can_id, is_extended_id=False, data=data))

    def send_frame(self, msg: can.Message) -> None:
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
            # The physics cycle too: what the drives applied during the outage is judged in
            # the emulator's own time (the truth's seq), not from a wall clock outside it.
            log.warning(
                "bus down at cycle %d (%s): the drives stay powered, waiting for it",
                self.bank.k,
                exc,
            )

    def _bus_back(self) -> None:
        log.warning(
            "bus back at cycle %d after %.2f s",
            self.bank.k,
            time.monotonic() - self._down_since,
        )
        self._down_since = None

    def position_counts(self, node_id: int) -> int:
        return int(self._counts[self._column[node_id]])

    def velocity_counts(self, node_id: int) -> int:
        """0x606C, counts/s: the sampled one where the links' profiles map it, else the
        links' velocity now (between two SYNCs the bank holds the sample's state)."""
        j = self._column[node_id]
        if self._velocity is not None:
            return int(self._velocity[j])
        cpr = self.bank.counts_per_rev
        if cpr is None:
            return 0
        return int(units.rad_to_counts(self.bank.state.dq_rad_s[j], cpr[j]))

    def actual_per_mille(self, node_id: int) -> tuple[int, int]:
        j = self._column[node_id]
        return self._torque_pm[j], self._current_per_mille(j)

    def _current_per_mille(self, j: int) -> int:
        """0x6078, current actual in 0.1 % of rated (computed when asked: rarely mapped)."""
        i_rated = self.rated_current_A[j]
        return max(I16_MIN, min(I16_MAX, round(self._applied[j] * 1000.0 / i_rated)))

    # -- housekeeping ---------------------------------------------------------------------------

    def wake_by(self, t: float) -> None:
        """Run housekeeping no later than ``t`` (a delayed frame falls due)."""
        if t < self._wake:
            self._wake = t
            if self._kick is not None:  # inline: the time-keeping thread may be asleep
                self._kick.set()

    def _housekeeping(self, now: float, heard: float | None = None) -> float:
        self.timing.on_tick(now)
        self.effects.on_tick(self.bank.k)
        next_due = now + TICK_S
        for node in self.nodes:
            wake = node.tick(now, heard)
            if wake is not None and wake < next_due:
                next_due = wake
        wake = self.effects.send_due(now)
        if wake is not None and wake < next_due:
            next_due = wake
        if self.faults.active:
            wake = self.effects.flood(now)
            if wake is not None and wake < next_due:
                next_due = wake
        self.requests.serve_pending()
        return max(next_due, now + 1e-4)

    # -- control requests (socket, signals, tests): sim_device.requests ---------------------------

    @property
    def running(self) -> bool:
        return self.state is EmulatorState.RUNNING

    def submit(self, request: dict, timeout_s: float = 5.0) -> dict:
        """Run a control request on the emulator thread and wait for the reply."""
        return self.requests.submit(request, timeout_s)

    def submit_nowait(self, request: dict) -> None:
        """From a signal handler: queue and return."""
        self.requests.submit_nowait(request)

    def status(self) -> dict:
        return requests.status(self)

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
