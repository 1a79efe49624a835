"""The daemon's config file (config/dedc-hil.yaml): schema, defaults, and the checks that must
pass before anything is sent on the bus.

Same mechanism as the scenario (dedc_hil.config): frozen dataclasses, range rules on the
fields, one-line `ConfigError`s naming file, field and problem. Paths inside the file are
relative to the file's folder, so a unit file can point at /etc/dedc-hil/dedc-hil.yaml and
the rest follows; paths on the command line are relative to the working directory.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import yaml

from dedc_hil.config import ConfigError, Scenario, from_mapping, load, rule, to_plain
from dedc_hil.fieldbus import busload
from dedc_hil.fieldbus.profile import find_profile
from dedc_hil.resources import config_dir

Mode = Literal["lockstep", "realtime"]
Reaction = Literal["quick_stop", "disable", "ramp"]


@dataclass(frozen=True)
class BusCfg:
    interface: str = "socketcan"  # any python-can interface name (socketcan, virtual, pcan...)
    channel: str = "vcan0"
    # The bus-load check's bit rate; passed to python-can (SocketCAN ignores it: ip link).
    # At most 1 Mbit/s: a higher figure would pass the load check for frames that cannot fit.
    bitrate: int | None = rule(
        None,
        gt=0,
        le=busload.CLASSICAL_MAX_BITRATE,
        why="classical CAN, and CAN FD's arbitration phase, run at 1 Mbit/s at most: ISO 11898-1",
    )
    reopen_initial_s: float = rule(0.1, gt=0)  # first reopen this long after a bus-off
    reopen_max_s: float = rule(2.0, gt=0)  # backoff doubles up to this
    recover_timeout_s: float = rule(10.0, ge=0)  # give up (fault) after this; 0 = never reopen

    def check(self):
        if self.reopen_max_s < self.reopen_initial_s:
            return ("reopen_max_s", f"must be >= reopen_initial_s ({self.reopen_initial_s})")
        return None


@dataclass(frozen=True)
class BusEntry(BusCfg):
    """One bus of ``buses:``: the bus and the drives on it (their node ids may repeat on
    another bus); the scenario's links map in order onto (bus, node)."""

    node_ids: tuple[int, ...] = rule((1, 2, 3), ge=1, le=127, min_len=1)
    # As drives.profile, for this bus's nodes; None: drives.profile if it is one name, else
    # the scenario's drive section's profiles of these links.
    profile: str | tuple[str, ...] | None = None

    def check(self):
        if len(set(self.node_ids)) != len(self.node_ids):
            return ("node_ids", f"must be distinct, got {list(self.node_ids)}")
        if isinstance(self.profile, tuple) and len(self.profile) != len(self.node_ids):
            return ("profile", f"has {len(self.profile)} entries for {len(self.node_ids)} nodes")
        return super().check()


@dataclass(frozen=True)
class DrivesCfg:
    node_ids: tuple[int, ...] = rule((1, 2, 3), ge=1, le=127, min_len=1)  # one per link
    # The drive profile of each node (config/drives/NAME.yaml, or a .yaml path relative to
    # this file): one name for all, or one per node. None: the scenario's drive section's
    # profiles, the default profile where it names none.
    profile: str | tuple[str, ...] | None = None
    # Profile names (here and in the scenario's drive section) are looked up in this folder
    # (relative to this file) first, then among the shipped ones: an exported config's
    # drives/ holds editable copies.
    profile_folder: str = "drives"
    eds: str | None = None  # None: each profile's EDS; a path (relative to this file): every node's
    # 0x1000 of every drive: its device profile (bits 0-15, 0x0192 = CiA 402) must be this
    # one's; other bits 16-31 (drive type, vendor's) are a warning (bringup)
    device_type: int = rule(0x00020192, ge=0)
    heartbeat_ms: int = rule(100, ge=0, le=65535)  # producer heartbeat 0x1017 set on each drive
    heartbeat_timeout_ms: int = rule(1000, ge=0)  # fault after this without one; 0 = no check
    # 0x1400:02. None: 1 in lockstep (act at the next SYNC: the command holds over the next
    # period, as in simulate) and 255 in realtime (act on arrival, as DESIGN.md's timing says).
    rpdo_transmission_type: int | None = rule(None, ge=0, le=255)
    # 0x1007 synchronous window, in us, written where the EDS has the object: a TPDO1 the
    # drive cannot send within it is not sent, so a late sample cannot pass as the next
    # cycle's. None: as long as the cycle waits for TPDOs (realtime tpdo_deadline_fraction of
    # the period, lockstep lockstep_timeout_s); 0: no window.
    sync_window_us: int | None = rule(None, ge=0, le=0xFFFFFFFF)
    # Before configuring anything, listen this long: a configured node that stays silent
    # while other drives are heard is asked by one SDO read of 0x1000, and one that does not
    # answer that either is an unknown drive id (exit 2, nothing else sent). 0 = no check.
    presence_check_s: float = rule(0.5, ge=0)
    boot_timeout_s: float = rule(3.0, gt=0)  # NMT reset -> boot-up message
    sdo_timeout_s: float = rule(0.5, gt=0)  # per SDO request
    sdo_retries: int = rule(2, ge=0)
    nmt_timeout_s: float = rule(1.0, gt=0)  # NMT start -> heartbeat says OPERATIONAL
    state_timeout_s: float = rule(1.0, gt=0)  # per CiA 402 transition

    def check(self):
        if len(set(self.node_ids)) != len(self.node_ids):
            return ("node_ids", f"must be distinct, got {list(self.node_ids)}")
        if isinstance(self.profile, tuple) and len(self.profile) != len(self.node_ids):
            return ("profile", f"has {len(self.profile)} entries for {len(self.node_ids)} nodes")
        return None

    def rpdo_type(self, realtime: bool) -> int:
        """0x1400:02 as bring-up writes it (the default by the cycle's mode)."""
        if self.rpdo_transmission_type is not None:
            return self.rpdo_transmission_type
        return 255 if realtime else 1


@dataclass(frozen=True)
class CycleCfg:
    mode: Mode = "lockstep"
    # realtime: TPDOs are due this fraction of a period after the SYNC. At 1 Mbit/s, SYNC + 3
    # TPDO1 + 3 RPDO1 take ~0.75 ms of wire time, so 0.7 of 1 ms leaves the drives ~0.5 ms.
    tpdo_deadline_fraction: float = rule(0.7, gt=0, lt=1)
    # lockstep: wait this long for a cycle's TPDOs. No SYNC goes out meanwhile, so it must stay
    # well below the drives' SYNC timeout (dedc-sim: 0.5 s), or a late TPDO faults them all.
    lockstep_timeout_s: float = rule(0.2, gt=0)
    max_missed_tpdo: int = rule(3, ge=0)  # hold the last value this many cycles, then fault
    duration_s: float | None = rule(None, ge=0)  # None: the scenario's; 0: until SIGTERM
    status_interval_s: float = rule(1.0, gt=0)  # STATUS= to systemd and a log line
    # realtime: what times the SYNC. "python": the control thread's clock_nanosleep (any bus).
    # "kernel": a SocketCAN broadcast manager task, the loop woken by the SYNC frames; it sends
    # at most kernel_sync_periods SYNCs the loop did not service, then stops (the loop re-arms).
    # Realtime only (lockstep sends each SYNC when the last cycle is done); SocketCAN only.
    sync: Literal["python", "kernel"] = "python"
    kernel_sync_periods: int = rule(20, ge=2)


@dataclass(frozen=True)
class FaultsCfg:
    on_drive_fault: Reaction = "quick_stop"  # a statusword reports FAULT
    on_emcy: Reaction | Literal["log"] = "quick_stop"  # an EMCY other than "error reset"
    on_lost_drive: Reaction = "ramp"  # TPDOs missing too long: ramp the others
    # Loss of control, whatever the drive says: a measured position this far from its
    # reference (an encoder that jumps, or freezes during a move) ...
    max_following_error_rad: float | None = rule(None, gt=0)  # None = no check
    # ... or a current held at the controller's limit for this long (an encoder frozen at
    # standstill: the DE integrates the missing motion into the limit). None = no check.
    # Both off by default only because a config written before them may run scenarios
    # (open loop, PD with large sag) that they would stop; RELIABILITY.md gives values.
    max_saturated_s: float | None = rule(None, gt=0)
    on_control_fault: Reaction = "quick_stop"


@dataclass(frozen=True)
class StopCfg:
    ramp_s: float = rule(0.2, ge=0)  # currents to 0 over this, through the current limit
    method: Literal["disable", "quick_stop"] = "disable"  # after the ramp
    timeout_s: float = rule(1.0, gt=0)  # for the drives to report the stop state


@dataclass(frozen=True)
class RealtimeCfg:
    priority: int | None = rule(None, ge=1, le=99)  # SCHED_FIFO; None = leave SCHED_OTHER
    lock_memory: bool = False  # mlockall
    cpus: tuple[int, ...] | None = rule(None, ge=0, min_len=1)  # affinity of the control thread
    timer_slack_ns: int | None = rule(1, ge=1)  # control thread's timer slack; None = kernel's
    idle_poll: bool = False  # a SCHED_IDLE poller on each CPU of the control thread
    # /dev/cpu_dma_latency held at this many µs while the drives are enabled; None = not held
    cpu_latency_us: int | None = rule(None, ge=0, le=2_000_000_000)


@dataclass(frozen=True)
class RecordCfg:
    # Must exist and take new files (`runplan.check_run` proves it before the bus is opened);
    # relative paths from this file.
    folder: str = "/var/log/dedc-hil"
    can: bool = False  # raw frames on /can
    queue_size: int = rule(8192, ge=16)  # records; a full queue drops (counted, an event)
    # A crash loses at most about this much; closing a chunk holds the GIL for its message
    # index (mcap's Python, ~1 µs a message), so short chunks keep that under the slack
    # of a 1 kHz cycle (BENCHMARKS.md, round 6).
    chunk_span_s: float = rule(0.1, gt=0)
    chunk_kib: int = rule(768, ge=16)
    rotate_mib: float | None = rule(None, gt=0)
    rotate_s: float | None = rule(None, gt=0)


ABORT_CONNECTION_OPTION = {"fault": 1, "disable_voltage": 2, "quick_stop": 3}  # CiA 402 0x6007


@dataclass(frozen=True)
class MasterCfg:
    """The daemon as a CANopen master: its own heartbeat, and what the drives do without it.

    Each drive's heartbeat consumer 0x1016 watches this node's heartbeat and, after the
    consumer time without one, acts by its abort connection option 0x6007 (both written at
    bring-up where the EDS has them): a daemon that dies leaves no drive powered."""

    node_id: int = rule(127, ge=1, le=127)  # 0x700 + node_id; not one of drives.node_ids
    heartbeat_ms: int = rule(50, ge=0, le=65535)  # producer period; 0 = no heartbeat, no 0x1016
    consumer_time_ms: int | None = rule(None, ge=1, le=65535)  # 0x1016; None = 3 x heartbeat
    abort_connection: Literal["fault", "disable_voltage", "quick_stop"] = "quick_stop"  # 0x6007

    @property
    def consumer_ms(self) -> int:
        """The drives' consumer time: 3 periods by default (one lost frame is no loss)."""
        if self.heartbeat_ms == 0:
            return 0
        return self.consumer_time_ms if self.consumer_time_ms is not None else 3 * self.heartbeat_ms

    def check(self):
        if self.consumer_time_ms is not None and self.consumer_time_ms <= self.heartbeat_ms:
            return ("consumer_time_ms", f"must be > heartbeat_ms ({self.heartbeat_ms})")
        return None


@dataclass(frozen=True)
class DaemonConfig:
    scenario: str = "scenarios/hil_fig9c.yaml"  # relative to this file
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    bus: BusCfg = BusCfg()
    # Several buses in one cycle: each with its nodes (then `bus` and drives.node_ids and
    # drives.profile are not used). None: the one bus of `bus` with drives.node_ids.
    buses: tuple[BusEntry, ...] | None = rule(None, min_len=1)
    drives: DrivesCfg = DrivesCfg()
    cycle: CycleCfg = CycleCfg()
    faults: FaultsCfg = FaultsCfg()
    stop: StopCfg = StopCfg()
    realtime: RealtimeCfg = RealtimeCfg()
    record: RecordCfg = RecordCfg()
    master: MasterCfg = MasterCfg()

    def check(self):
        if self.buses is None:
            if self.master.heartbeat_ms and self.master.node_id in self.drives.node_ids:
                return ("master.node_id", f"{self.master.node_id} is one of drives.node_ids")
            return None
        if isinstance(self.drives.profile, tuple):
            return ("drives.profile", "a list per node goes in each bus's buses[i].profile")
        seen: dict[str, int] = {}
        for i, b in enumerate(self.buses):
            if b.channel in seen:
                return (f"buses[{i}].channel", f"{b.channel} is also buses[{seen[b.channel]}]'s")
            seen[b.channel] = i
            if self.master.heartbeat_ms and self.master.node_id in b.node_ids:
                return ("master.node_id", f"{self.master.node_id} is one of buses[{i}].node_ids")
        return None

    @property
    def n_drives(self) -> int:
        return sum(len(c.drives.node_ids) for c in bus_configs(self))

    def nodes_key(self) -> str:
        """The config key that lists the drives (for error messages)."""
        return "drives.node_ids" if self.buses is None else "buses"


def bus_configs(cfg: DaemonConfig) -> tuple[DaemonConfig, ...]:
    """One single-bus config per bus, in link order: every per-bus step (bring-up, the
    checks, recovery) takes one of these, as it took the whole config of a one-bus setup.
    Without `buses:` that is the config itself."""
    if cfg.buses is None:
        return (cfg,)
    shared = cfg.drives.profile  # one name (check() refuses a list here)
    bus_fields = [f.name for f in dataclasses.fields(BusCfg)]
    return tuple(
        dataclasses.replace(
            cfg,
            buses=None,
            bus=BusCfg(**{k: getattr(b, k) for k in bus_fields}),
            drives=dataclasses.replace(
                cfg.drives,
                node_ids=b.node_ids,
                profile=b.profile if b.profile is not None else shared,
            ),
        )
        for b in cfg.buses
    )


def _resolve(cfg: DaemonConfig, base: Path) -> DaemonConfig:
    """The file's relative paths made absolute against its folder."""

    def rel(value: str) -> str:
        p = Path(value)
        return str(p if p.is_absolute() else (base / p))

    return dataclasses.replace(
        cfg,
        scenario=rel(cfg.scenario),
        drives=dataclasses.replace(
            cfg.drives,
            eds=None if cfg.drives.eds is None else rel(cfg.drives.eds),
            profile=_rel_profiles(cfg.drives.profile, rel, rel(cfg.drives.profile_folder)),
            profile_folder=rel(cfg.drives.profile_folder),
        ),
        record=dataclasses.replace(cfg.record, folder=rel(cfg.record.folder)),
        buses=None
        if cfg.buses is None
        else tuple(
            dataclasses.replace(
                b, profile=_rel_profiles(b.profile, rel, rel(cfg.drives.profile_folder))
            )
            for b in cfg.buses
        ),
    )


def _rel_profiles(profile, rel, folder: str):
    """Profile files become paths relative to the config file; names become the config's own
    profile file where its profile folder has one, else stay names (the shipped ones)."""

    def one(name: str) -> str:
        return rel(name) if name.endswith((".yaml", ".yml")) else find_profile(name, folder)

    if profile is None:
        return None
    return one(profile) if isinstance(profile, str) else tuple(one(p) for p in profile)


# Without a file, relative defaults (drive.eds, scenarios/...) mean the shipped config/.
BUILTIN_BASE = config_dir()


def load_config(path: str | Path | None) -> DaemonConfig:
    """The file's config, or the built-in defaults relative to the shipped config/."""
    if path is None:
        return _resolve(DaemonConfig(), BUILTIN_BASE)
    return _resolve(load(DaemonConfig, path), Path(path).resolve().parent)


def config_from_mapping(data: dict, base_dir: str | Path = ".") -> DaemonConfig:
    return _resolve(from_mapping(DaemonConfig, data), Path(base_dir).resolve())


def with_overrides(cfg: DaemonConfig, **changes) -> DaemonConfig:
    """Command-line options over the file: keys like ``cycle.mode``; None leaves a key alone."""
    for dotted, value in changes.items():
        if value is None:
            continue
        section, key = dotted.split(".")
        sub = dataclasses.replace(getattr(cfg, section), **{key: value})
        problem = getattr(sub, "check", lambda: None)()
        if problem:
            raise ConfigError(f"{section}.{problem[0]}: {problem[1]}")
        cfg = dataclasses.replace(cfg, **{section: sub})
    return cfg


def as_yaml(cfg: DaemonConfig) -> str:
    """The effective config, for the log's metadata record."""
    data = dataclasses.asdict(cfg)
    return yaml.safe_dump(to_plain(data), sort_keys=False)


def control_checks_off(cfg: DaemonConfig) -> str | None:
    """The warning for a config whose loss-of-control checks are off (the schema's default;
    config/dedc-hil.yaml sets both), or None."""
    off = [
        key
        for key, value in (
            ("faults.max_following_error_rad", cfg.faults.max_following_error_rad),
            ("faults.max_saturated_s", cfg.faults.max_saturated_s),
        )
        if value is None
    ]
    if not off:
        return None
    return (
        f"{' and '.join(off)} null: a frozen or jumping encoder is not caught by "
        f"{'these checks' if len(off) > 1 else 'this check'} (config/dedc-hil.yaml sets "
        "0.5 rad and 0.5 s)"
    )


def kernel_sync_problem(cfg: DaemonConfig) -> str | None:
    """Why ``cycle.sync: kernel`` cannot run with this config, or None. The broadcast manager
    times one bus's SYNC; several buses would each run their own timer, and the cycle's one
    period would not hold across them."""
    if cfg.cycle.mode != "realtime" or cfg.cycle.sync != "kernel":
        return None
    buses = bus_configs(cfg)
    if len(buses) == 1 and buses[0].bus.interface == "socketcan":
        return None
    return (
        "cycle.sync: kernel needs exactly one bus on SocketCAN's broadcast manager; the "
        f"config has {len(buses)} bus(es), the first on {buses[0].bus.interface!r}"
    )


def check_against_scenario(cfg: DaemonConfig, scenario: Scenario, where: str) -> None:
    """The checks that need both files: one drive per link."""
    n_drives, n_links = cfg.n_drives, scenario.n_links
    if n_drives != n_links:
        nodes = [list(c.drives.node_ids) for c in bus_configs(cfg)]
        listed = nodes[0] if cfg.buses is None else " + ".join(map(str, nodes))
        raise ConfigError(
            f"{where}: {cfg.nodes_key()}: {n_drives} drives {listed} for "
            f"{n_links} links of scenario {scenario.name}"
        )
