"""The run plan: everything about a run that can be checked before the bus is opened.

`prepare` validates the config, the scenario, the EDS and the output, so a bad config (exit 2)
sends nothing; `effective_scenario` then takes the drives' own units once they are configured.
"""

from __future__ import annotations

import dataclasses
import re
import time
from dataclasses import dataclass
from pathlib import Path

import can
import yaml

from dedc_hil.config import ConfigError, DriveUnits, Scenario, load_controller_part, to_plain
from dedc_hil.config.outputs import file_problem, folder_problem
from dedc_hil.fieldbus.bringup import DriveInfo, DriveMismatch
from dedc_hil.fieldbus.profile import (
    DriveProfile,
    load_profile,
    resolve_scenario,
    resolve_units,
    units_of,
    with_profiles_from,
)
from dedc_hil.runtime.check import CheckResult, check_drives, node_profile_names
from dedc_hil.runtime.daemon_config import (
    DaemonConfig,
    bus_configs,
    check_against_scenario,
    kernel_sync_problem,
    with_overrides,
)


@dataclass(frozen=True)
class RunPlan:
    cfg: DaemonConfig
    scenario: Scenario  # as loaded; drive units may still come from the drives
    scenario_where: str  # file name (or "embedded ...") for error messages
    out_path: Path
    n_cycles: int | None  # None: until SIGTERM
    config_where: str = "config"
    profiles: tuple[DriveProfile, ...] = ()  # per node, in link order (over all buses)
    keep_existing: bool = False  # named in record.folder: never over another run's log

    @property
    def buses(self) -> tuple[DaemonConfig, ...]:
        """One single-bus config per bus (`daemon_config.bus_configs`), each with its nodes'
        profile names as the checks found them."""
        return bus_configs(self.cfg)


def node_profiles(cfg: DaemonConfig, scenario: Scenario) -> tuple[DriveProfile, ...]:
    """Each node's drive profile: the config's, else the scenario's, else the default."""
    folder = cfg.drives.profile_folder
    return tuple(load_profile(name, folder) for name in node_profile_names(cfg, scenario))


def check_setup(
    cfg: DaemonConfig, scenario: Scenario, config_where: str
) -> tuple[Scenario, CheckResult]:
    """`dedc-hil check`'s checks (and run's, before the bus): the config against the
    scenario (one line, ConfigError), then every node's profile and EDS and the bus load (all
    problems). The scenario comes back with its profile names found (the config's folder
    first)."""
    problem = kernel_sync_problem(cfg)
    if problem is not None:
        raise ConfigError(f"{config_where}: {problem}")
    scenario = with_profiles_from(scenario, cfg.drives.profile_folder)
    check_against_scenario(cfg, scenario, config_where)
    for d in scenario.drive_units() or ():
        if d.profile is not None and not d.resolved:
            # a missing or broken file says so, as itself (a name: every file looked for)
            load_profile(d.profile, cfg.drives.profile_folder)
    try:  # a drive section naming a profile takes its numbers from the EDS's DefaultValues
        resolve_scenario(scenario)
    except ConfigError as exc:
        raise ConfigError(
            f"scenario {scenario.name}: drive: {exc} (its profile's EDS gives the numbers "
            "simulate and the emulator use, and the daemon checks the drives against: state "
            "them in the scenario, or name the profile in the config's drives.profile only)"
        ) from None
    return scenario, check_drives(cfg, scenario, config_where)


def check_run(
    cfg: DaemonConfig, scenario: Scenario, config_where: str, out: str | Path | None = None
) -> tuple[Scenario, CheckResult]:
    """Everything `run` refuses before it opens a bus, for `dedc-hil check` and `prepare`
    alike (what check passes, run takes): the interfaces (one line, ConfigError),
    `check_setup`, and the folder the log goes to (``out``'s, else record.folder), proved to
    take a new file: run opens its log only after bring-up, too late to refuse it without
    having reset the drives. A bad output is one more of the result's problem lines."""
    for i, b in enumerate(bus_configs(cfg)):
        if b.bus.interface not in can.interfaces.VALID_INTERFACES:
            key = "bus" if cfg.buses is None else f"buses[{i}]"
            raise ConfigError(
                f"{config_where}: {key}.interface: unknown python-can interface {b.bus.interface!r}"
            )
    scenario, checked = check_setup(cfg, scenario, config_where)
    if out is not None:
        problem, key = file_problem(out), "--out"
    else:
        problem, key = folder_problem(cfg.record.folder), f"{config_where}: record.folder"
        if problem is not None and not Path(cfg.record.folder).exists():
            # check may run before the service that would make it: say who does
            problem += " (the unit's LogsDirectory= makes it; or create it, or give --out)"
    if problem is not None:
        checked = dataclasses.replace(checked, problems=(*checked.problems, f"{key}: {problem}"))
    return scenario, checked


def prepare(
    cfg: DaemonConfig,
    *,
    scenario: Scenario | None = None,
    scenario_path: str | Path | None = None,
    out: str | Path | None = None,
    mode: str | None = None,
    interface: str | None = None,
    channel: str | None = None,
    duration_s: float | None = None,
    config_where: str = "config",
) -> RunPlan:
    """Validate the config, the scenario, the EDS and the output before anything else."""
    if cfg.buses is not None and (interface is not None or channel is not None):
        raise ConfigError(
            f"--{'interface' if interface is not None else 'channel'}: {config_where} has "
            "buses:; each bus's interface and channel are set there"
        )
    cfg = with_overrides(
        cfg,
        **{
            "cycle.mode": mode,
            "bus.interface": interface,
            "bus.channel": channel,
            "cycle.duration_s": duration_s,
        },
    )
    if cfg.cycle.duration_s is not None and cfg.cycle.duration_s < 0:
        raise ConfigError("--duration: must be >= 0 (0 = until SIGTERM)")
    if scenario is None:
        path = Path(scenario_path) if scenario_path is not None else Path(cfg.scenario)
        scenario = load_controller_part(path)
        where = str(path)
    else:
        where = f"embedded scenario {scenario.name}"
    scenario, checked = check_run(cfg, scenario, config_where, out)
    if checked.problems:
        raise ConfigError("\n".join(checked.problems))
    profiles = checked.profiles
    if out is not None:
        out_path = Path(out)
    else:
        folder = Path(cfg.record.folder)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        # The name comes from the scenario file: "../x" or "/etc/x" must not steer the log
        # out of record.folder, so only a safe file name is made of it.
        safe = re.sub(r"[^A-Za-z0-9._-]", "_", scenario.name).lstrip(".") or "run"
        out_path = folder / f"{safe}_{stamp}.mcap"
    d = cfg.cycle.duration_s
    if d is None:
        n_cycles = scenario.n_cycles
    elif d == 0:
        n_cycles = None
    else:
        n_cycles = max(1, int(round(d / scenario.period_s)))
    return RunPlan(
        cfg, scenario, where, out_path, n_cycles, config_where, profiles, keep_existing=out is None
    )


def effective_scenario(
    plan: RunPlan, info: list[DriveInfo], names: list[str] | None = None
) -> Scenario:
    """The scenario with the drives' own units; a `drive` section that disagrees is refused.
    ``info``: each link's drive, in link order; ``names``: how messages name them (default
    "drive node N").

    The drives are the authority on what their numbers mean: a lab's real drives must not be
    run with another drive's scaling, so every disagreement is a DriveMismatch (exit 2).
    """
    where = plan.scenario_where
    names = names or [f"drive node {i.node_id}" for i in info]
    profiles = plan.profiles or node_profiles(plan.cfg, plan.scenario)
    refs = node_profile_names(plan.cfg, plan.scenario)  # what each was loaded from
    measured = []
    for i, name, prof, ref in zip(info, names, profiles, refs, strict=True):
        try:
            units = units_of(prof, i.unit_objects, name)
        except ConfigError as exc:
            raise DriveMismatch(f"{where}: drive: {exc}") from None
        # the log's scenario names the profile file, as `resolve_units` does: the emulator
        # reloads a drive's EDS and mapping from it, and a name could be the shipped one
        measured.append(dataclasses.replace(units, profile=ref))
    stated = plan.scenario.drive_units()
    if stated is None:
        return dataclasses.replace(plan.scenario, drive=tuple(measured))
    for i, name, sd, d in zip(info, names, stated, measured, strict=True):
        _check_agrees(where, name, resolve_units(sd, where), d, i)
    return resolve_scenario(plan.scenario)  # what it says, now checked: as the file has it


def _check_agrees(where: str, n: str, sd: DriveUnits, d: DriveUnits, info: DriveInfo) -> None:
    """The scenario's units of a link against what its drive reports (refused if they differ:
    a lab's real drives must not be run with another drive's scaling)."""
    if sd.counts_per_link_rev != d.counts_per_link_rev:
        gears = (
            ""
            if sd.gear_ratio == d.gear_ratio == 1.0
            else (f" (gear ratio {sd.gear_ratio:g} in the scenario, {d.gear_ratio:g} on the drive)")
        )
        raise DriveMismatch(
            f"{where}: drive.encoder_counts_per_rev: {sd.encoder_counts_per_rev}, but "
            f"{n} reports 0x608F = {info.encoder_increments}/{info.motor_revolutions} "
            f"increments per revolution{gears}"
        )
    if abs(sd.rated_current_A * 1000.0 - info.rated_current_mA) > 1e-6:
        raise DriveMismatch(
            f"{where}: drive.rated_current_A: {sd.rated_current_A} A, but "
            f"{n} reports 0x6075 = {info.rated_current_mA} mA"
        )
    if (
        sd.rated_torque_Nm is not None
        and info.rated_torque_mNm is not None
        and abs(sd.rated_torque_Nm * 1000.0 - info.rated_torque_mNm) > 1e-6
    ):
        raise DriveMismatch(
            f"{where}: drive.rated_torque_Nm: {sd.rated_torque_Nm} Nm, but "
            f"{n} reports 0x6076 = {info.rated_torque_mNm} mNm"
        )
    if sd.full_scale_A != d.full_scale_A or sd.velocity_measured != d.velocity_measured:
        raise DriveMismatch(
            f"{where}: drive: {n}'s profile {d.profile} scales torque or velocity "
            f"otherwise than the scenario's ({sd.profile or 'units'})"
        )


def scenario_yaml(scenario: Scenario) -> str:
    """The effective scenario as YAML that `dedc_hil.config.load` reads back (for replay)."""
    return yaml.safe_dump(to_plain(dataclasses.asdict(scenario)), sort_keys=False)
