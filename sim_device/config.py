"""The emulator's own settings (config/sim.yaml), validated by `dedc_hil.config`.

The scenario (links, period, disturbances, drive units) is the experiment and comes from a
scenario file; this file is about the emulated drives as bus devices: node ids, the EDS,
heartbeat, the command watchdog, fault injection and truth recording. Relative paths in
the file are relative to the file's own folder, so ``eds: drive.eds`` next to it works from
any working directory. `NodeSettings` is what one emulated node is given of all that, with
its link's units (the emulator builds one per node).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from dedc_hil.config import (
    ConfigError,
    DriveUnits,
    Plant,
    Scenario,
    load,
    load_plant_part,
    rule,
)
from dedc_hil.fieldbus.profile import DriveProfile
from dedc_hil.resources import table_ii_plant

Mode = Literal["lockstep", "realtime"]
FaultKind = Literal[
    "drop_tpdo",
    "delay_tpdo",
    "freeze_encoder",
    "glitch_encoder",
    "drive_fault",
    "reset",  # the node reboots by itself (boot-up mid-run), as on NMT reset node
    "silent",
    "wrong_dlc",
    "flood",
]


# Names a drive_fault can be raised under; the EMCY code each sends is in sim_device.node.
DRIVE_FAULT_NAMES = ("generic", "overcurrent", "following_error", "encoder", "communication")


@dataclass(frozen=True)
class Watchdog:
    """When a powered drive decides its master is gone: quick stop, current 0, FAULT, EMCY."""

    # Fault at the N-th SYNC in a row that ends a period without a valid RPDO (the current of
    # that period is already 0); 0 = off.
    max_syncs_without_rpdo: int = rule(10, ge=0)
    sync_timeout_s: float = rule(0.5, ge=0)  # 0 = off
    master_node_id: int = rule(0x7F, ge=1, le=127)
    master_heartbeat_timeout_ms: int = rule(0, ge=0, le=0xFFFF)  # 0x1016 sub1; 0 = off


@dataclass(frozen=True)
class DriveChecks:
    """The drive's own protections, beyond the watchdog."""

    # Consecutive SYNCs with the target above 0x6073 before a continuous over-current fault
    # (0x2310). 0 = off: the controllers here saturate on purpose, and the limit clips anyway.
    overcurrent_trip_syncs: int = rule(0, ge=0)
    # A change of more than this many increments between two samples is an encoder fault
    # (0x7305); 0 = off. 1024 of 4096 per period is far beyond any real link.
    encoder_max_step_counts: int = rule(0, ge=0)


@dataclass(frozen=True)
class NodeSettings:
    """What one node needs to know about its link, its units and its config."""

    node_id: int
    eds: str
    heartbeat_ms: int
    watchdog: Watchdog
    checks: DriveChecks
    rated_current_A: float
    rated_torque_Nm: float
    # The current of target torque 1000 (0x6076 through the drive's torque constant): target
    # torque is per-mille of 0x6076, 0x6073 per-mille of 0x6075, so the two limits meet here.
    full_scale_A: float
    counts_per_rev: int
    max_current_per_mille: int  # 0x6073 at boot
    period_s: float
    # The profile's PDOs are the drive's default mapping (after boot and reset communication).
    # None: the EDS's own defaults.
    profile: DriveProfile | None = None
    gear_ratio: tuple[int, int] | None = None  # 0x6091 motor revs : shaft revs, where it has one
    interpolation_time_index: int | None = None  # the only 0x60C2:02 it takes; None: any


@dataclass(frozen=True)
class FaultSpec:
    """One injected fault, active on cycles [from_cycle, until_cycle) of the physics clock.

    From the config file a missing ``from_cycle`` means cycle 0; from the control socket it
    means "now". ``t_s`` is the same start given as plant time (``ceil(t_s / period)``).
    """

    kind: FaultKind
    nodes: tuple[int, ...] | None = None  # None = every emulated node
    from_cycle: int | None = rule(None, ge=0)
    until_cycle: int | None = rule(None, ge=0)  # exclusive; None = for ever
    t_s: float | None = rule(None, ge=0)
    probability: float = rule(1.0, ge=0, le=1)  # drop_tpdo / delay_tpdo, per TPDO
    delay_s: float = rule(0.0, ge=0)  # delay_tpdo
    counts: int = 0  # glitch_encoder: offset added to the reading
    fault: Literal["generic", "overcurrent", "following_error", "encoder", "communication"] = (
        "generic"  # drive_fault
    )
    dlc: int = rule(7, ge=0, le=8)  # wrong_dlc: TPDOs go out with this many bytes
    rate_hz: float = rule(100.0, gt=0, le=20000)  # flood
    can_id: int = rule(0x7F0, ge=0, le=0x7FF)  # flood: the foreign frames' id
    seed: int | None = None  # drop/delay RNG; None = faults.seed + the spec's position

    def check(self):
        if self.kind == "delay_tpdo" and self.delay_s <= 0:
            return ("delay_s", "must be > 0 for delay_tpdo")
        if (
            self.from_cycle is not None
            and self.until_cycle is not None
            and self.until_cycle <= self.from_cycle
        ):
            return ("until_cycle", f"must be > from_cycle ({self.from_cycle})")
        if self.nodes is not None and not self.nodes:
            return ("nodes", "empty list: leave it out for every node")
        return None

    def start_cycle(self, period_s: float, default: int = 0) -> int:
        starts = []
        if self.from_cycle is not None:
            starts.append(self.from_cycle)
        if self.t_s is not None:
            starts.append(math.ceil(self.t_s / period_s - 1e-9))
        return max(starts) if starts else default


@dataclass(frozen=True)
class Faults:
    seed: int = 0
    control_socket: str | None = None  # AF_UNIX stream socket path (mode 0600); None = none
    plan: tuple[FaultSpec, ...] = ()  # active from the start
    on_sigusr1: tuple[FaultSpec, ...] = ()  # injected (from "now") on SIGUSR1; SIGUSR2 clears


@dataclass(frozen=True)
class Truth:
    enabled: bool = False
    path: str | None = None  # MCAP file; --truth FILE overrides and enables

    def check(self):
        if self.enabled and not self.path:
            return ("path", "needed when truth recording is enabled")
        return None


@dataclass(frozen=True)
class SimConfig:
    node_ids: tuple[int, ...] = rule((1, 2, 3), ge=1, le=127, min_len=1, max_len=127)
    eds: str | None = None  # None: each link's drive profile's EDS; a path: every node's
    mode: Mode = "lockstep"
    # As config/sim.yaml and the daemon's bus: the drives dedc-sim stands in for are on a
    # SocketCAN bus; an in-process virtual bus is for tests and the demo, which say so.
    interface: str = "socketcan"
    channel: str = "vcan0"
    heartbeat_ms: int = rule(100, ge=0, le=0xFFFF)  # 0x1017 at boot; 0 = no heartbeat
    # Nodes whose 0x1017 is CiA 301's default, 0, at power-on and after every reset until a
    # master writes it: a drive power-cycled since the last run, silent while the others
    # (heartbeat_ms: one stored, 0x1010) still heartbeat as the last run left them.
    heartbeat_off_nodes: tuple[int, ...] = rule((), ge=1, le=127)
    # The only 0x60C2:02 (interpolation time index) the drives take, though their EDS calls
    # it rw: Nanotec PD4-E/-C "must have the value -3", Delta ASDA "always -3". Any other
    # write aborts 0x06090030. None: any index whose pair with :01 is the cycle.
    interpolation_time_index: int | None = rule(None, ge=-128, le=127)
    # The PDOs at power-on and after a reset: the drive profile's (a drive mapped and stored
    # before, 0x1010) or the EDS's DefaultValues (out of the box: the master must map it).
    boot_mapping: Literal["profile", "eds"] = "profile"
    scenario: str | None = None  # a scenario file; None = period_s + plant below, no loads
    period_s: float = rule(0.001, gt=0, le=1.0)  # used without a scenario
    plant: Plant | None = None  # used without a scenario; None = Table II (table_ii_plant)
    drive: DriveUnits = DriveUnits(encoder_counts_per_rev=4096, rated_current_A=2.0)
    watchdog: Watchdog = Watchdog()
    checks: DriveChecks = DriveChecks()
    faults: Faults = Faults()
    truth: Truth = Truth()

    def check(self):
        if len(set(self.node_ids)) != len(self.node_ids):
            return ("node_ids", "node ids must be unique")
        if self.watchdog.master_node_id in self.node_ids:
            return ("watchdog.master_node_id", "is one of the emulated node ids")
        for node in self.heartbeat_off_nodes:
            if node not in self.node_ids:
                return ("heartbeat_off_nodes", f"node {node} is not emulated")
        for field_name, specs in (
            ("faults.plan", self.faults.plan),
            ("faults.on_sigusr1", self.faults.on_sigusr1),
        ):
            for i, spec in enumerate(specs):
                for node in spec.nodes or ():
                    if node not in self.node_ids:
                        return (f"{field_name}[{i}].nodes", f"node {node} is not emulated")
        return None


def load_sim_config(path: str | Path) -> SimConfig:
    """Load and validate; relative paths become relative to the file's folder."""
    path = Path(path)
    cfg: SimConfig = load(SimConfig, path)
    base = path.resolve().parent

    def rel(p: str | None) -> str | None:
        if p is None:
            return None
        q = Path(p).expanduser()
        return str(q if q.is_absolute() else base / q)

    faults = replace(cfg.faults, control_socket=rel(cfg.faults.control_socket))
    return replace(
        cfg,
        eds=rel(cfg.eds),
        scenario=rel(cfg.scenario),
        faults=faults,
        truth=replace(cfg.truth, path=rel(cfg.truth.path)),
    )


def default_config() -> SimConfig:
    """The built-in settings (every node's EDS is its drive profile's; for tests and the demo)."""
    return SimConfig()


def build_scenario(
    cfg: SimConfig,
    scenario_path: str | Path | None = None,
    links: tuple[int, int] | None = None,
) -> Scenario:
    """The scenario the emulator runs (its plant part): the file if any, else the config's
    own plant, or Table II without one, with no loads; ``links`` (first, last, 1-based): only
    those links of it (one emulator per bus, `link_subset`).

    A scenario without drive units (``drive: null``, an ideal measurement) gets the config's:
    a drive on a bus always has an encoder resolution and a rated current.
    """
    path = scenario_path if scenario_path is not None else cfg.scenario
    if path is not None:
        scenario = load_plant_part(path)
        where = str(path)
    else:
        scenario = Scenario(
            name="dedc-sim default plant",
            period_s=cfg.period_s,
            duration_s=3600.0,
            plant=cfg.plant if cfg.plant is not None else table_ii_plant(),
        )
        where = "sim config"
    if scenario.drive is None:
        scenario = replace(scenario, drive=cfg.drive)
    if links is not None:
        scenario = link_subset(scenario, *links, where=f"{where}: --links")
    if scenario.n_links != len(cfg.node_ids):
        raise ConfigError(
            f"{where}: plant.links: has {scenario.n_links} links for "
            f"{len(cfg.node_ids)} node ids {list(cfg.node_ids)}"
        )
    return scenario


def link_subset(scenario: Scenario, first: int, last: int, where: str = "--links") -> Scenario:
    """Links ``first``..``last`` (1-based, inclusive) of a plant part, renumbered from 1: the
    plant's links, their drive units and their share of each disturbance term (a term on none
    of them is dropped). The links of the plant are independent of each other, so an emulator
    of a subset computes exactly what one of all links computes for them."""
    n = scenario.n_links
    if not 1 <= first <= last <= n:
        raise ConfigError(f"{where}: {first}-{last} is not a range of links 1-{n}")
    cut = slice(first - 1, last)
    terms = []
    for d in scenario.disturbances:
        kept = None
        if d.links is not None:
            kept = tuple(i - first + 1 for i in d.links if first <= i <= last)
            if not kept:
                continue
        value = d.value if not isinstance(d.value, tuple) else d.value[cut]
        terms.append(replace(d, value=value, links=kept))
    drive = scenario.drive
    if isinstance(drive, tuple):
        drive = drive[cut]
    plant = scenario.plant
    return replace(
        scenario,
        plant=None if plant is None else replace(plant, links=plant.links[cut]),
        disturbances=tuple(terms),
        drive=drive,
    )


def parse_links(text: str) -> tuple[int, int]:
    """``4-6`` (or ``4``) -> (4, 6): the scenario links an emulator serves."""
    first, _, last = text.partition("-")
    try:
        a, b = int(first), int(last or first)
    except ValueError:
        raise ConfigError(f"--links: {text!r} is not FIRST-LAST (1-based, e.g. 4-6)") from None
    return a, b


def with_overrides(cfg: SimConfig, **changes) -> SimConfig:
    """Command-line overrides (None = keep the file's value)."""
    return dataclasses.replace(cfg, **{k: v for k, v in changes.items() if v is not None})
