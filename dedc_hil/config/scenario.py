"""The scenario: everything about one experiment (links, controller parts and gains, reference,
disturbances, drive units, start), composed of the parts its readers take."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from dedc_hil.config.loader import ConfigError, from_mapping, load, part, rule, to_plain

# --- the scenario: everything about one experiment -----------------------------------------

PerLink = float | tuple[float, ...]


def per_link(value: PerLink, n: int) -> tuple[float, ...]:
    """A scalar applies to every link; a list must have one entry per link."""
    if isinstance(value, tuple):
        return value
    return (value,) * n


@dataclass(frozen=True)
class ModelParams:
    """A link model: K (N·m/A), J (kg·m²), B (N·m·s/rad)."""

    K: float = rule(gt=0)
    J: float = rule(gt=0)
    B: float = rule(ge=0)


@dataclass(frozen=True)
class PlantLink:
    """One emulated link: the model plus what a real drive and load add."""

    K: float = rule(gt=0)
    J: float = rule(gt=0)
    B: float = rule(ge=0)
    mass_kg: float = rule(0.0, ge=0)  # gravity load m g l cos(q)
    lever_m: float = rule(0.0, ge=0)
    coulomb_Nm: float = rule(0.0, ge=0)
    current_limit_A: float | None = rule(None, gt=0)  # the drive's own limit
    current_tau_s: float = rule(0.0, ge=0)  # first-order current loop; 0 = ideal
    q0_rad: float = 0.0


@dataclass(frozen=True)
class Plant:
    links: tuple[PlantLink, ...] = rule(min_len=1, max_len=127)


@dataclass(frozen=True)
class PdGains:
    kp: float = rule(ge=0)  # A/rad
    kd: float = rule(ge=0)  # A·s/rad


@dataclass(frozen=True)
class OpenLoop:
    """A constant current U instead of the PD; with an excitation trajectory (chirp, prbs,
    multisine) its current (``amplitude_A``) is added to it, and ``window_rad`` is required."""

    current_A: PerLink  # constant U
    # The run stops (faults.on_control_fault) when a link is further than this from the
    # hold position (trajectory.q0_rad). In the scenario, not the daemon config: it belongs
    # to the experiment, travels with it in the log (replay re-decides it) and simulate
    # sees it too. None: no window (allowed without an excitation only).
    window_rad: float | None = rule(None, gt=0)


@dataclass(frozen=True)
class Consensus:
    graph: Literal["complete", "ring", "path", "none"] | tuple[tuple[float, ...], ...]
    kp: float = rule(ge=0)  # s^-2
    kv: float = rule(ge=0)  # s^-1

    def check(self):
        if isinstance(self.graph, tuple):
            n = len(self.graph)
            for i, row in enumerate(self.graph):
                if len(row) != n:
                    return (
                        "graph",
                        f"adjacency matrix must be square: row {i} has "
                        f"{len(row)} entries, expected {n}",
                    )
                if any(a < 0 for a in row):
                    return ("graph", f"adjacency weights must be >= 0 (row {i})")
                if row[i] != 0:
                    return ("graph", f"adjacency diagonal must be 0 (row {i})")
        return None


@dataclass(frozen=True)
class TransferFunction:
    num: tuple[float, ...] = rule(min_len=1)  # highest power of s first
    den: tuple[float, ...] = rule(min_len=1)

    def check(self):
        if len(self.num) > len(self.den):
            return ("num", "improper transfer function (numerator degree above denominator)")
        if self.den[0] == 0:
            return ("den", "leading coefficient must not be 0")
        return None


@dataclass(frozen=True)
class DisturbanceEstimator:
    compensate: bool  # U' = U + D_hat when true; estimation only when false
    C: TransferFunction  # the estimation controller, e.g. eq. (29)


@dataclass(frozen=True)
class ControllerCfg:
    desired_model: ModelParams | tuple[ModelParams, ...]  # G*, for the DE and consensus
    current_limit_A: PerLink = rule(gt=0)  # limit on U' (A)
    pd: PdGains | None = None
    open_loop: OpenLoop | None = None
    consensus: Consensus | None = None
    de: DisturbanceEstimator | None = None

    def check(self):
        if self.pd is not None and self.open_loop is not None:
            return ("open_loop", "choose either pd or open_loop, not both")
        if self.pd is None and self.open_loop is None:
            return ("pd", "one of pd or open_loop is needed")
        return None


# The excitation kinds, as control.trajectory.EXCITATIONS (config imports nothing of ours).
EXCITATIONS = ("chirp", "prbs", "multisine")


@dataclass(frozen=True)
class Trajectory:
    """The reference; chirp, prbs and multisine are excitations added to a hold at q0_rad
    from t0_s for duration_s (dedc_hil/control/trajectory.py has their formulas): under the
    PD a position (amplitude_rad, amplitudes_rad), in open loop a current (amplitude_A,
    amplitudes_A) added to controller.open_loop.current_A."""

    kind: Literal["min_jerk", "step", "sine", "hold", "chirp", "prbs", "multisine"]
    q0_rad: float = 0.0  # start / hold position
    q1_rad: float = 0.0  # min_jerk target, step level
    t0_s: float = rule(0.0, ge=0)  # start of the move / the step time / the excitation
    t1_s: float = rule(0.0, ge=0)  # end of the min_jerk move
    amplitude_rad: float = 0.0  # sine, chirp, prbs; multisine: each component's by default
    freq_hz: float = rule(0.0, ge=0)  # sine
    f0_hz: float = rule(0.0, ge=0)  # chirp: from
    f1_hz: float = rule(0.0, ge=0)  # chirp: to
    duration_s: float | None = rule(None, gt=0)  # excitation length (chirp: required)
    fade_s: float = rule(0.0, ge=0)  # excitation fade-in
    clock_s: float = rule(0.0, ge=0)  # prbs clock period
    seed: int = rule(1, ge=1, le=32767)  # prbs LFSR start state
    freqs_hz: tuple[float, ...] = rule((), gt=0)  # multisine components
    amplitudes_rad: tuple[float, ...] = ()  # multisine, one per component
    phases_rad: tuple[float, ...] | None = None  # multisine; null = Schroeder's phases
    amplitude_A: float = 0.0  # open loop: as amplitude_rad, a current
    amplitudes_A: tuple[float, ...] = ()  # open loop: as amplitudes_rad, a current

    def check(self):
        if self.kind == "min_jerk" and not self.t1_s > self.t0_s:
            return ("t1_s", f"must be > t0_s for a min_jerk move, got {self.t1_s}")
        if self.kind == "chirp" and self.duration_s is None:
            return ("duration_s", "needed for a chirp (the sweep's length)")
        if self.kind == "prbs" and not self.clock_s > 0:
            return ("clock_s", f"must be > 0 for a prbs, got {self.clock_s}")
        if self.kind == "multisine":
            n = len(self.freqs_hz)
            if n == 0:
                return ("freqs_hz", "needs at least one frequency for a multisine")
            for name in ("amplitudes_rad", "amplitudes_A", "phases_rad"):
                given = getattr(self, name)
                if given and len(given) != n:
                    return (name, f"has {len(given)} entries for {n} frequencies")
        return None

    def excitation_problem(self, open_loop: OpenLoop | None) -> tuple[str, str] | None:
        """An excitation's amplitude must be in the unit of the loop: A in open loop (a
        current), rad under the PD (a position); open loop needs its window."""
        if self.kind not in EXCITATIONS:
            return None
        given_rad = "amplitude_rad" if self.amplitude_rad else "amplitudes_rad"
        given_A = "amplitude_A" if self.amplitude_A else "amplitudes_A"
        if open_loop is None:
            if getattr(self, given_A):
                return (f"trajectory.{given_A}", "a current excitation needs open_loop")
            return None
        if getattr(self, given_rad):
            return (
                f"trajectory.{given_rad}",
                "in open loop the excitation is a current: give amplitude_A (amplitudes_A)",
            )
        if open_loop.window_rad is None:
            return (
                "controller.open_loop.window_rad",
                f"needed for an open-loop {self.kind} (the position window that stops it)",
            )
        return None


@dataclass(frozen=True)
class Disturbance:
    """One term of the schedule; terms on the same signal add up."""

    signal: Literal["d_in", "d_out", "mass"]  # N·m, rad, kg (added to the link's mass)
    kind: Literal["step", "ramp", "sine", "pulse"]
    t_s: float = rule(ge=0)  # when it starts
    value: PerLink  # step level, ramp end value, sine amplitude, pulse height
    links: tuple[int, ...] | None = None  # 1-based; None = every link
    t_end_s: float | None = rule(None, ge=0)  # ramp end; sine/pulse end (pulse: required)
    freq_hz: float = rule(0.0, ge=0)  # sine

    def check(self):
        if self.kind in ("ramp", "pulse") and self.t_end_s is None:
            return ("t_end_s", f"needed for a {self.kind}")
        if self.t_end_s is not None and self.t_end_s <= self.t_s:
            return ("t_end_s", f"must be > t_s ({self.t_s}), got {self.t_end_s}")
        if self.kind == "sine" and self.freq_hz <= 0:
            return ("freq_hz", "must be > 0 for a sine")
        return None


@dataclass(frozen=True)
class DriveUnits:
    """What crosses the bus for one link: present = the run models the CiA 402 units exactly.

    Either ``profile`` (a drive profile, config/drives/NAME.yaml, which gives every number
    below from its EDS and its own fields: dedc_hil.fieldbus.profile resolves it), or the
    numbers themselves (the default profile's layout with these units).

    Positions are encoder counts (quantised, 32-bit wrap) of the motor, ``gear_ratio`` motor
    revolutions per link revolution; velocity is 0x606C in counts/s where ``velocity_measured``,
    else a backward difference of positions. Target torque is per-mille of 0x6076 rated torque;
    the current at 1000 per-mille is ``full_scale_A`` (rated torque / torque constant, or the
    rated current where the drive derives its rated torque from it: no torque constant).
    """

    profile: str | None = None
    encoder_counts_per_rev: int | None = rule(None, gt=0)
    rated_current_A: float | None = rule(None, gt=0)  # 0x6075 (mA on the bus)
    rated_torque_Nm: float | None = rule(None, gt=0)  # 0x6076; default K * rated current
    torque_constant_Nm_per_A: float | None = rule(None, gt=0)  # None: 0x6076 = K_t x 0x6075
    gear_ratio: float = rule(1.0, gt=0)  # motor revolutions per link revolution (0x6091)
    velocity_measured: bool = False  # 0x606C mapped: dq from it, not from a difference

    def check(self):
        if self.profile is None:
            for name in ("encoder_counts_per_rev", "rated_current_A"):
                if getattr(self, name) is None:
                    return (name, "missing field (or name a profile)")
        if self.torque_constant_Nm_per_A is not None and self.rated_torque_Nm is None:
            return ("rated_torque_Nm", "needed with a torque constant")
        return None

    @property
    def resolved(self) -> bool:
        return self.encoder_counts_per_rev is not None and self.rated_current_A is not None

    @property
    def counts_per_link_rev(self) -> float:
        """Encoder counts per revolution of the link (the motor's through the gear)."""
        return self.encoder_counts_per_rev * self.gear_ratio

    @property
    def full_scale_A(self) -> float:
        """The current of target torque 1000: ``i = n * full_scale_A / 1000``, so that
        ``n = round(1000 * K_t * i / T_rated)`` (CiA 402: per-mille of 0x6076)."""
        if self.torque_constant_Nm_per_A is None:
            return self.rated_current_A
        return self.rated_torque_Nm / self.torque_constant_Nm_per_A


@dataclass(frozen=True)
class Start:
    """Where the run starts. By default the reference starts where the links are (their first
    measured position; dedc_hil/control/start.py); ``require_q0`` demands instead that every
    link stand within ``tolerance_rad`` of the trajectory's q0_rad before any enable, and runs
    the trajectory as written."""

    require_q0: bool = False
    tolerance_rad: float = rule(0.05, gt=0)


@dataclass(frozen=True)
class ControllerPart:
    """What the controller side reads (simulate's core, the daemon, replay): no plant."""

    n_links: int
    period_s: float
    controller: ControllerCfg  # desired model, gains, limits
    trajectory: Trajectory  # the controller's reference
    drive: tuple[DriveUnits, ...] | None  # per link; None = ideal measurement
    start: Start = Start()


@dataclass(frozen=True)
class PlantPart:
    """What the emulator simulates: the links and their disturbances, behind drive units."""

    n_links: int
    period_s: float
    plant: Plant
    disturbances: tuple[Disturbance, ...]
    drive: tuple[DriveUnits, ...] | None  # per link


CONTROLLER, PLANT = "controller", "plant"


@dataclass(frozen=True)
class Scenario:
    """One experiment, composed of the parts its readers take (``controller_part``,
    ``plant_part``) and the drive units between them.

    A file read for one side may leave out the other's part: the emulator reads no
    ``controller``/``trajectory``, the daemon on real drives no ``plant``; it then takes the
    number of links from a per-link list (``drive``, or one in ``controller``).
    """

    name: str
    period_s: float = rule(gt=0, le=1.0)
    duration_s: float = rule(gt=0)
    plant: Plant | None = part(PLANT)
    controller: ControllerCfg | None = part(CONTROLLER)
    trajectory: Trajectory | None = part(CONTROLLER)
    disturbances: tuple[Disturbance, ...] = ()
    # One DriveUnits for every link, or a list with one per link.
    drive: DriveUnits | tuple[DriveUnits, ...] | None = None
    description: str = ""
    start: Start = Start()  # from where the links are (default) or a demanded q0_rad

    @property
    def n_links(self) -> int:
        sized = next(self._sized_lists(), None)
        if sized is None:
            raise ConfigError(f"scenario {self.name}: no plant and no per-link list")
        return sized[1]

    @property
    def n_cycles(self) -> int:
        return int(round(self.duration_s / self.period_s))

    def drive_units(self) -> tuple[DriveUnits, ...] | None:
        """The drive units of each link; None = an ideal measurement, no bus units."""
        if self.drive is None or isinstance(self.drive, tuple):
            return self.drive
        return (self.drive,) * self.n_links

    def controller_part(self) -> ControllerPart:
        if self.controller is None or self.trajectory is None:
            raise ConfigError(f"scenario {self.name}: has no controller part")
        return ControllerPart(
            self.n_links,
            self.period_s,
            self.controller,
            self.trajectory,
            self.drive_units(),
            self.start,
        )

    def plant_part(self) -> PlantPart:
        if self.plant is None:
            raise ConfigError(f"scenario {self.name}: has no plant part")
        return PlantPart(
            self.n_links, self.period_s, self.plant, self.disturbances, self.drive_units()
        )

    def _sized_lists(self):
        """(field, length) of every list that must have one entry per link, plant first."""
        if self.plant is not None:
            yield "plant.links", len(self.plant.links)
        if isinstance(self.drive, tuple):
            yield "drive", len(self.drive)
        c = self.controller
        if c is not None:
            for name, value in (
                ("controller.current_limit_A", c.current_limit_A),
                ("controller.desired_model", c.desired_model),
                ("controller.open_loop.current_A", c.open_loop and c.open_loop.current_A),
                ("controller.consensus.graph", c.consensus and c.consensus.graph),
            ):
                if isinstance(value, tuple):
                    yield name, len(value)
        for i, d in enumerate(self.disturbances):
            if isinstance(d.value, tuple):
                yield f"disturbances[{i}].value", len(d.value)

    def check(self):
        if next(self._sized_lists(), None) is None:
            return (
                PLANT,
                "missing field (without a plant, a per-link list such as drive gives the "
                "number of links)",
            )
        n = self.n_links
        c = self.controller
        if c is not None and self.trajectory is not None:
            problem = self.trajectory.excitation_problem(c.open_loop)
            if problem:
                return problem
        if c is not None:
            for name, value in (("controller.current_limit_A", c.current_limit_A),):
                if isinstance(value, tuple) and len(value) != n:
                    return (name, f"has {len(value)} entries for {n} links")
            dm = c.desired_model
            if isinstance(dm, tuple) and len(dm) != n:
                return ("controller.desired_model", f"has {len(dm)} entries for {n} links")
            if c.open_loop is not None and isinstance(c.open_loop.current_A, tuple):
                if len(c.open_loop.current_A) != n:
                    return ("controller.open_loop.current_A", f"needs {n} entries")
            if c.consensus is not None and isinstance(c.consensus.graph, tuple):
                if len(c.consensus.graph) != n:
                    return (
                        "controller.consensus.graph",
                        f"adjacency matrix is {len(c.consensus.graph)}x"
                        f"{len(c.consensus.graph)} for {n} links",
                    )
        for i, d in enumerate(self.disturbances):
            if isinstance(d.value, tuple) and len(d.value) != n:
                return (f"disturbances[{i}].value", f"has {len(d.value)} entries for {n} links")
            for link in d.links or ():
                if not 1 <= link <= n:
                    return (f"disturbances[{i}].links", f"link {link} not in 1..{n}")
        if isinstance(self.drive, tuple) and len(self.drive) != n:
            return ("drive", f"has {len(self.drive)} entries for {n} links")
        if self.n_cycles < 1:
            return ("duration_s", "shorter than one period")
        return None


def load_scenario(path: str | Path, parts: tuple[str, ...] = (CONTROLLER, PLANT)) -> Scenario:
    """A scenario file with the parts its reader needs (by default every part). A drive
    profile named by a relative file (``x.yaml``) is the file next to the scenario, as a
    config's are next to the config; names (shipped, or the config's folder) stay names."""
    scenario = load(Scenario, path, parts=parts)
    per_link = scenario.drive_units()
    if per_link is None:
        return scenario
    here = Path(path).resolve().parent

    def beside(d: DriveUnits) -> DriveUnits:
        p = d.profile
        if p is None or not p.endswith((".yaml", ".yml")) or Path(p).expanduser().is_absolute():
            return d
        return dataclasses.replace(d, profile=str(here / p))

    found = tuple(beside(d) for d in per_link)
    if found == per_link:
        return scenario
    drive = found if isinstance(scenario.drive, tuple) else found[0]
    return dataclasses.replace(scenario, drive=drive)


def load_controller_part(path: str | Path) -> Scenario:
    """The scenario as the controller side reads it: ``plant`` may be left out."""
    return load_scenario(path, parts=(CONTROLLER,))


def load_plant_part(path: str | Path) -> Scenario:
    """The scenario as the emulator reads it: ``controller`` and ``trajectory`` may be left out."""
    return load_scenario(path, parts=(PLANT,))


def scenario_yaml(path: str | Path) -> str:
    """The file's text, for the log's metadata record (the config the run really used)."""
    return Path(path).read_text()




# -- what a SIGHUP reload may change, as the log's event records it -----------------------------

RELOADED_PREFIX = "reloaded gains and limits from "
RELOADABLE = ("pd", "consensus", "current_limit_A")  # of the controller


def reload_event_text(where: str, scenario: Scenario) -> str:
    """The /events line of a taken reload: the file, then the controller's reloadable fields
    as JSON, so the log says which gains ran after it and `replay` can take them."""
    import json

    controller = to_plain(dataclasses.asdict(scenario.controller))
    values = {name: controller[name] for name in RELOADABLE}
    return f"{RELOADED_PREFIX}{where}: {json.dumps(values, sort_keys=True)}"


def reloaded_scenario(scenario: Scenario, text: str) -> Scenario | None:
    """``scenario`` with the reloadable fields of a reload event's line, or None where the
    line carries none (a log of before 2026-12-24: the file's name only)."""
    import json

    head, sep, tail = text.partition(": {")
    if not head.startswith(RELOADED_PREFIX) or not sep:
        return None
    doc = to_plain(dataclasses.asdict(scenario))
    doc["controller"].update(json.loads("{" + tail))
    return from_mapping(Scenario, doc, "reload event")
