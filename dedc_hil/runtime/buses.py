"""Several CAN buses as one machine: one FieldBus, CyclicIO, bring-up, master heartbeat and
drive watch per bus, composed into the one cycle the daemon runs.

The scenario's links map in order onto (bus, node): bus 0's nodes are links 1..n0, bus 1's
the next, and so on; node ids may repeat on different buses. A link's column (0-based, over
all buses) is how the daemon names a drive where node ids are ambiguous (the `lost` sets).

One cycle over all buses (`MultiIO`, CyclicIO's interface): the SYNCs go out back to back in
bus order, the TPDOs of every bus are collected in this one thread, one controller step runs
over all links, the RPDOs of every bus go out. The TPDOs are waited for with one poll over
the sockets of the buses still missing a drive, each frame dispatched when it comes (an EMCY
or heartbeat on one bus is not left queued while another bus waits), each bus's CyclicIO the
one place its frames are decoded; buses without a descriptor (python-can's virtual) are
collected bus after bus against the same deadline, with the same frames and numbers.

Faults per bus (a bus down, a drive lost on one bus) are faults of the whole machine (the
links are coupled by consensus): the Fault carries the bus in its line ("bus vcan1: ...")
and the lost drives as columns; the daemon stops every bus.
"""

from __future__ import annotations

import json
import logging
import select
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

import can

from dedc_hil.fieldbus.bringup import Bringup, BringupError, DriveInfo
from dedc_hil.fieldbus.bus import BusSettings, FieldBus
from dedc_hil.fieldbus.profile import DriveProfile
from dedc_hil.runtime import rt
from dedc_hil.runtime.cycle import CyclicIO, DriveEvent, Sample, tpdo_ids
from dedc_hil.runtime.daemon_config import DaemonConfig
from dedc_hil.runtime.heartbeat import MasterHeartbeat
from dedc_hil.runtime.recording import Recording
from dedc_hil.runtime.recovery import faults_after_outage, recover_bus
from dedc_hil.runtime.report import Report
from dedc_hil.runtime.watch import DriveWatch, Fault

log = logging.getLogger("dedc_hil.daemon")


@dataclass
class BusUnit:
    """One bus and its drives: the single-bus config they run by, and their columns."""

    cfg: DaemonConfig  # a one-bus config (daemon_config.bus_configs)
    label: str  # "" with one bus (the log lines of a one-bus setup), else "bus CHANNEL: "
    first: int  # column of its first drive
    profiles: tuple[DriveProfile, ...]
    bus: FieldBus
    io: CyclicIO
    heartbeat: MasterHeartbeat
    watch: DriveWatch
    bringup: Bringup | None = None

    @property
    def node_ids(self) -> tuple[int, ...]:
        return self.cfg.drives.node_ids

    @property
    def columns(self) -> range:
        return range(self.first, self.first + len(self.node_ids))

    def node_of(self, lost_columns: frozenset[int]) -> frozenset[int]:
        return frozenset(self.node_ids[j - self.first] for j in lost_columns if j in self.columns)

    def relabel(self, fault: Fault) -> Fault:
        """The bus's Fault (its line already names the bus) with the lost drives as columns."""
        lost = frozenset(self.first + self.node_ids.index(n) for n in fault.lost)
        return Fault(fault.reason, fault.reaction, lost)


def make_units(
    buses: tuple[DaemonConfig, ...],
    profiles: tuple[DriveProfile, ...],
    recording: Recording,
    opener: Callable[..., can.BusABC],
    on_frame,
    sync_rx: bool = False,
) -> list[BusUnit]:
    units, first = [], 0
    several = len(buses) > 1
    for b in buses:
        nodes = b.drives.node_ids
        prof = profiles[first : first + len(nodes)] if profiles else ()
        bus = FieldBus(
            BusSettings(
                interface=b.bus.interface,
                channel=b.bus.channel,
                node_ids=nodes,
                tpdo_ids=tpdo_ids(nodes, prof),
                bitrate=b.bus.bitrate,
                reopen_initial_s=b.bus.reopen_initial_s,
                reopen_max_s=b.bus.reopen_max_s,
                sync_rx=sync_rx,
            ),
            opener=opener,
            # With several buses a /can record says its bus (node ids may repeat).
            on_frame=partial(on_frame, bus=b.bus.channel) if several and on_frame else on_frame,
        )
        io = CyclicIO(bus, nodes, profiles=prof)
        label = f"bus {b.bus.channel}: " if several else ""
        m = b.master
        units.append(
            BusUnit(
                b,
                label,
                first,
                prof,
                bus,
                io,
                MasterHeartbeat(bus, m.node_id, m.heartbeat_ms),
                DriveWatch(b, io, recording, label),
            )
        )
        first += len(nodes)
    return units


def relabelled(unit: BusUnit, exc: BringupError) -> BringupError:
    """A bring-up error of one bus, its line naming the bus (unchanged with one bus)."""
    if not unit.label:
        return exc
    out = BringupError(exc.node_id, exc.step, "")
    out.args = (unit.label + str(exc),)
    return out


def each_bus(units: list[BusUnit], step: Callable[[BusUnit], object]) -> list:
    """``step`` on every bus at once (bring-up is per bus and waits on SDO round trips: in
    turn, the first bus's enabled drives would wait for their first SYNC while the last bus
    is walked through CiA 402). Not the hot path. The first bus's error is raised."""
    if len(units) == 1:
        return [_labelled(units[0], step)]
    with ThreadPoolExecutor(len(units), thread_name_prefix="bringup") as pool:
        futures = [pool.submit(_labelled, u, step) for u in units]
        return [f.result() for f in futures]


def _labelled(unit: BusUnit, step):
    try:
        return step(unit)
    except BringupError as exc:
        raise relabelled(unit, exc) from None


class MultiIO:
    """CyclicIO's interface over every bus's CyclicIO, columns in link order."""

    def __init__(self, units: list[BusUnit]):
        self.units = units
        self.tracks = [t for u in units for t in u.io.tracks]
        self.node_ids = tuple(n for u in units for n in u.node_ids)
        several = len(units) > 1
        # How a drive is named where node ids may repeat: "vcan1:2" (a node id with one bus).
        self.names = tuple(
            f"{u.cfg.bus.channel}:{n}" if several else n for u in units for n in u.node_ids
        )
        if not several:
            # One bus: its CyclicIO's own methods, without a call more per cycle each.
            io = units[0].io
            self.drain, self.sync, self.collect, self.command = (
                io.drain,
                io.sync,
                io.collect,
                io.command,
            )

    @property
    def active(self) -> bool:
        """Every bus up (else the cycle recovers first). Read every cycle: no generator."""
        for u in self.units:
            if not u.bus.active:
                return False
        return True

    @property
    def any_active(self) -> bool:
        return any(u.bus.active for u in self.units)

    def buses_down(self) -> list[tuple[str, range]]:
        """(label, columns) of each bus that is down; the label is "" with one bus."""
        return [(u.label, u.columns) for u in self.units if not u.bus.active]

    @property
    def syncs_sent(self) -> int:
        return sum(u.io.syncs_sent for u in self.units)

    def drain(self) -> None:
        for u in self.units:
            u.io.drain()

    def sync(self) -> bool:
        sent = True
        for u in self.units:
            sent = u.io.sync() and sent
        return sent

    def collect(self, deadline_s: float, wait_for: tuple[bool, ...] | None = None) -> Sample:
        units = self.units
        wants = [
            None if wait_for is None else wait_for[u.first : u.first + len(u.node_ids)]
            for u in units
        ]
        if any(u.bus.fileno() < 0 for u in units):
            # No descriptor to poll (python-can's virtual bus): bus after bus, one deadline.
            samples = [u.io.collect(deadline_s, w) for u, w in zip(units, wants, strict=True)]
        else:
            samples = self._collect_polled(deadline_s, wants)
        return merge_samples(samples)

    def _collect_polled(self, deadline_s: float, wants: list) -> list[Sample]:
        """One poll over the sockets of the buses still missing a drive: each frame is taken
        when it comes, whichever bus it is on (an EMCY or heartbeat on bus 1 is not left
        queued while bus 0 waits), until every bus is complete or the deadline passes."""
        units = self.units
        for u, want in zip(units, wants, strict=True):
            u.io.begin_collect(want)
        while True:
            waiting = []
            for u in units:
                if u.io.outstanding > 0:
                    u.io.take(None)  # what is queued, without a wait or a clock read
                    if u.io.outstanding > 0:
                        waiting.append(u)
            if not waiting:
                break
            left_s = deadline_s - time.monotonic()  # the daemon's deadlines are monotonic
            if left_s <= 0:
                break
            poller = select.poll()  # one per wait: it costs no syscall (rawcan.RawSocket.wait)
            for u in waiting:
                poller.register(u.bus.fileno(), select.POLLIN)
            if not poller.poll(int(left_s * 1000.0 + 0.999)):
                break
        return [u.io.end_collect() for u in units]

    def command(self, controlwords, target_torques) -> int:
        sent = 0
        for u in self.units:
            cols = slice(u.first, u.first + len(u.node_ids))
            sent += u.io.command(controlwords[cols], target_torques[cols])
        return sent

    def take_events(self) -> list[DriveEvent]:
        return [e for u in self.units for e in u.io.take_events()]


def merge_samples(samples: list[Sample]) -> Sample:
    """One Sample of all links from each bus's, in bus order."""
    counts = None
    if all(s.counts is not None for s in samples):
        counts = tuple(c for s in samples for c in s.counts)
    velocity = None
    if any(s.velocity is not None for s in samples):
        held = [s.velocity if s.velocity is not None else (0,) * len(s.fresh) for s in samples]
        velocity = tuple(v for vs in held for v in vs)
    return Sample(
        statusword=tuple(w for s in samples for w in s.statusword),
        counts=counts,
        torque=tuple(t for s in samples for t in s.torque),
        fresh=tuple(f for s in samples for f in s.fresh),
        velocity=velocity,
    )


class MachineWatch:
    """DriveWatch's `check` over every bus: the first bus's Fault, in the machine's terms."""

    def __init__(self, units: list[BusUnit]):
        self.units = units

    def check(self, seq: int, now_s: float | None = None) -> None:
        for u in self.units:
            try:
                u.watch.check(seq, now_s)
            except Fault as fault:
                raise u.relabel(fault) from None


def recover(
    units: list[BusUnit],
    recording: Recording,
    report: Report,
    stop_requested: threading.Event,
    clock: rt.CycleClock | None,
    ramp_others: Callable[[frozenset[int]], None],
) -> None:
    """Buses that went down: with others still up, the machine stops first (``ramp_others``:
    the drives of the buses still up ramp to 0 and are disabled, the down buses' columns
    lost); each down bus then reopens with its backoff (`recovery.recover_bus`), and the
    others' drives are enabled again. A Fault (not recovered) names the bus."""
    down = [u for u in units if not u.bus.active]
    up = [u for u in units if u.bus.active]
    lost = frozenset(j for u in down for j in u.columns)
    stopped = []  # the others stop once, after the first down bus's line

    def stop_others() -> None:
        if up and not stopped:
            stopped.append(True)
            ramp_others(lost)

    for u in down:
        try:
            recover_bus(
                u.cfg.bus,
                u.bus,
                u.bringup,
                u.io,
                u.node_ids,
                recording,
                report,
                stop_requested,
                None if up else clock,
                on_reopen=u.heartbeat.ensure,
                label=u.label,
                on_down=stop_others,
            )
        except Fault as fault:
            raise u.relabel(fault) from None
    if not up:
        return

    def enable(u: BusUnit) -> tuple[list[str], dict[int, int]]:
        with u.bringup.pump():
            reset = faults_after_outage(u.bringup, u.node_ids, u.label)
            return reset, u.bringup.enable()

    try:
        # At once on every bus (the first bus's enabled drives must not wait for the last);
        # the events from this, the control thread (the recorder's one producer).
        enabled = each_bus(up, enable)
    except BringupError as exc:
        raise Fault(f"after bus-off: {exc}", "disable") from None
    for u, (reset, words) in zip(up, enabled, strict=True):
        for line in reset:
            recording.warn(line)
        u.io.reset_after_reopen()
        msg = f"{u.label}drives re-enabled: " + ", ".join(
            f"node {n} sw {w:#06x}" for n, w in words.items()
        )
        recording.warn(msg)
    if clock is not None:
        clock.wait_next()  # the cycles spent recovering are overruns of the grid


def counters(units: list[BusUnit]) -> tuple[dict[str, int], dict[str, dict[str, int]]]:
    """The buses' counters added up (the report's `bus`) and, with several buses, each
    bus's by channel (`bus_by_channel`; empty with one bus, whose report is as it was)."""
    each = {u.cfg.bus.channel: u.bus.counters.as_dict() for u in units}
    total: dict[str, int] = {}
    for one in each.values():
        for key, value in one.items():
            total[key] = total.get(key, 0) + value
    return total, each if len(units) > 1 else {}


def metadata(cfg: DaemonConfig, units: list[BusUnit]) -> dict[str, str]:
    """The log's metadata about the buses (none with the one-bus form: logs as before):
    ``buses``, JSON, per bus its channel, nodes and the scenario links (1-based) behind them."""
    if cfg.buses is None:
        return {}
    rows = [
        {
            "interface": u.cfg.bus.interface,
            "channel": u.cfg.bus.channel,
            "node_ids": list(u.node_ids),
            "links": [j + 1 for j in u.columns],
        }
        for u in units
    ]
    return {"buses": json.dumps(rows)}


def drive_infos(units: list[BusUnit], infos: list[dict[int, DriveInfo]]) -> list[DriveInfo]:
    """Each link's drive, in link order, from each bus's bring-up answer."""
    return [info[n] for u, info in zip(units, infos, strict=True) for n in u.node_ids]


def drive_names(units: list[BusUnit]) -> list[str]:
    """How messages name each link's drive: "drive node N", with the bus when several."""
    return [
        f"{u.label.removesuffix(': ')} drive node {n}".lstrip() for u in units for n in u.node_ids
    ]
