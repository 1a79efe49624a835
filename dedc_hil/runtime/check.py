"""`dedc-hil check`: the daemon config, its scenario, the drive profiles and their EDS files
validated together, offline (no bus). `dedc-hil run` runs the same checks before it opens the
bus (`runplan.check_run`, for both, adds the interfaces and the log's folder), so what `check`
passes, `run` accepts, and the other way round.

One line per problem, naming the file, the object and the nodes it concerns.
"""

from __future__ import annotations

from dataclasses import dataclass

from dedc_hil.config import ConfigError, Scenario
from dedc_hil.fieldbus import busload, profile_check
from dedc_hil.fieldbus.profile import (
    DEFAULT_PROFILE,
    DriveProfile,
    frame_dlcs,
    load_profile,
    profile_file,
    profile_names,
)
from dedc_hil.runtime.daemon_config import DaemonConfig, bus_configs


@dataclass(frozen=True)
class CheckResult:
    problems: tuple[str, ...]
    warnings: tuple[str, ...]
    profiles: tuple[DriveProfile | None, ...]  # per node; None where it has none
    load: float | None  # worst-case bus load of the cyclic frames (None: not computed)
    rate_bps: float | None = None

    per_bus: tuple[CheckResult, ...] = ()  # several buses: each bus's own (load, rate)

    def summary(self, cfg: DaemonConfig) -> str:
        names = sorted({p.name for p in self.profiles if p is not None})
        n_pdos = sum(len(p.tpdo) + len(p.rpdo) for p in self.profiles if p is not None)
        if not self.per_bus:
            return (
                f"{len(self.profiles)} nodes {list(cfg.drives.node_ids)}, profiles "
                f"{', '.join(names)}, {n_pdos} PDOs per cycle, bus load {self.load:.0%} "
                f"(worst case, {_rate(self.rate_bps, cfg.bus.bitrate)})"
            )
        loads = "; ".join(
            f"{b.bus.channel} nodes {list(b.drives.node_ids)} load {r.load:.0%}"
            for b, r in zip(bus_configs(cfg), self.per_bus, strict=True)
        )
        return (
            f"{len(self.profiles)} nodes on {len(self.per_bus)} buses, profiles "
            f"{', '.join(names)}, {n_pdos} PDOs per cycle; bus load (worst case): {loads}"
        )


def _rate(rate_bps: float, bitrate: int | None) -> str:
    return f"{rate_bps / 1000:g} kbit/s{'' if bitrate else ' assumed'}"


def node_profile_names(cfg: DaemonConfig, scenario: Scenario) -> tuple[str, ...]:
    """Each node's drive profile name, in link order: the config's, else the scenario's, else
    the default."""
    n = cfg.n_drives
    from_scenario = profile_names(scenario) or (DEFAULT_PROFILE,) * n
    out: list[str] = []
    for b in bus_configs(cfg):
        k, names = len(out), b.drives.profile
        m = len(b.drives.node_ids)
        if names is None:
            out.extend(from_scenario[k : k + m])
        else:
            out.extend((names,) * m if isinstance(names, str) else names)
    return tuple(out)


def _nodes(nodes: list[int]) -> str:
    return f"node{'s' if len(nodes) > 1 else ''} {', '.join(map(str, nodes))}"


def check_drives(cfg: DaemonConfig, scenario: Scenario, config_where: str) -> CheckResult:
    """Every node's profile against its EDS, and each bus's load of the frames they configure."""
    if cfg.buses is None:
        return _check_bus(cfg, node_profile_names(cfg, scenario), scenario, config_where)
    names = node_profile_names(cfg, scenario)
    results, k = [], 0
    for b in bus_configs(cfg):
        m = len(b.drives.node_ids)
        results.append(_check_bus(b, names[k : k + m], scenario, config_where))
        k += m
    return CheckResult(
        tuple(p for r in results for p in r.problems),
        tuple(w for r in results for w in r.warnings),
        tuple(p for r in results for p in r.profiles),
        None if any(r.load is None for r in results) else max(r.load for r in results),
        None,
        tuple(results),
    )


def _check_bus(
    cfg: DaemonConfig, names: tuple[str, ...], scenario: Scenario, config_where: str
) -> CheckResult:
    users: dict[str, list[int]] = {}
    for node, name in zip(cfg.drives.node_ids, names, strict=True):
        users.setdefault(name, []).append(node)
    problems, warnings, loaded = [], [], {}
    for name, nodes in users.items():
        try:
            prof = load_profile(name, cfg.drives.profile_folder)
        except ConfigError as exc:
            problems.append(f"{config_where}: {_nodes(nodes)}: no drive profile: {exc}")
            continue
        loaded[name] = prof
        eds = cfg.drives.eds or prof.eds
        found = profile_check.problems(
            prof,
            profile_file(name),
            eds,
            cfg.drives.device_type,
            tuple(nodes),
            cfg.drives.rpdo_type(cfg.cycle.mode == "realtime"),
        )
        for p in found:
            obj = "" if p.obj == "EDS" else f"{p.obj}: "
            problems.append(f"{p.file}: {obj}{p.what} ({_nodes(nodes)})")
        if not found:
            for p in profile_check.warnings(prof, eds, cfg.drives.device_type):
                warnings.append(f"{p.file}: {p.obj}: {p.what} ({_nodes(nodes)})")
    profiles = tuple(loaded.get(name) for name in names)
    if problems:
        return CheckResult(tuple(problems), (), profiles, None)
    rate = cfg.bus.bitrate or busload.CLASSICAL_MAX_BITRATE
    dlcs = frame_dlcs(cfg.drives.node_ids, profiles)
    load, warning = busload.check(dlcs, scenario.period_s, cfg.bus.bitrate)
    bus = f"bus {cfg.bus.interface} {cfg.bus.channel}"
    # Over 100 % the frames cannot all go out in a period: refused where the bitrate is known.
    # Without one (a vcan has no bit time; a real interface left as configured) the figure
    # is for 1 Mbit/s, an assumption: a warning.
    if load > 1.0 and cfg.bus.bitrate is not None:
        problems.append(f"{config_where}: {bus}: the cyclic frames do not fit: {warning}")
    elif warning:
        warnings.append(f"{config_where}: {bus}: {warning}")
    return CheckResult(tuple(problems), tuple(warnings), profiles, load, rate)
