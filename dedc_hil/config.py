"""YAML files -> frozen, validated dataclasses; one clear error per bad field.

Every schema is a frozen dataclass. ``load(cls, path)`` reads with `YamlLoader` (PyYAML's
SafeLoader: no tags that build objects; floats as YAML 1.2 writes them), then ``from_mapping``
walks the dataclass fields: unknown keys, missing fields, wrong types and out-of-range values
each raise ``ConfigError`` whose text is one line, ``FILE: FIELD: PROBLEM``. Range rules sit
on the fields as metadata (``gt``, ``ge``, ``le``, ``choices``), so the schema reads as the
documentation of the file.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from typing import Any, Literal

import yaml


class ConfigError(ValueError):
    """A bad config or scenario file; ``str()`` is one line naming file, field and problem."""


def rule(default: Any = dataclasses.MISSING, **checks: Any) -> Any:
    """A dataclass field with range checks (gt, ge, lt, le, min_len, max_len) and a doc."""
    kwargs: dict[str, Any] = {"metadata": checks}
    if isinstance(default, list | dict):
        kwargs["default_factory"] = lambda d=default: type(d)(d)
    elif default is not dataclasses.MISSING:
        kwargs["default"] = default
    return field(**kwargs)


MAX_DEPTH = 12
_NONE = type(None)


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " or ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is tuple:
        return f"list of {_type_name(typing.get_args(tp)[0])}"
    if tp is _NONE:
        return "null"
    if dataclasses.is_dataclass(tp):
        return "mapping"
    return getattr(tp, "__name__", str(tp))


def _convert(tp: Any, value: Any, where: str, depth: int) -> Any:
    if depth > MAX_DEPTH:
        raise ConfigError(f"{where}: nested too deeply")
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(tp)
        if value is None and _NONE in options:
            return None
        # A mapping can only be a dataclass option, a list only a list option: when the shape
        # leaves one, its own error (naming the inner field) is the useful one, not "expected
        # A or B".
        if isinstance(value, dict | list):
            shaped = [o for o in options if _takes_shape(o, value)]
            if len(shaped) == 1:
                return _convert(shaped[0], value, where, depth + 1)
        errors = []
        for option in options:
            if option is _NONE:
                continue
            try:
                return _convert(option, value, where, depth + 1)
            except ConfigError as exc:
                errors.append(exc)
        if len(errors) == 1:
            raise errors[0]
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {_describe(value)}")
    if origin is Literal:
        if value in typing.get_args(tp) and type(value) is type(typing.get_args(tp)[0]):
            return value
        raise ConfigError(f"{where}: expected one of {_type_name(tp)}, got {value!r}")
    if origin is tuple:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {_describe(value)}")
        (item_tp, _) = typing.get_args(tp)
        return tuple(_convert(item_tp, v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value))
    if dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, where, depth + 1)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {_describe(value)}")
        out = float(value)
        if not math.isfinite(out):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        return out
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {_describe(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {_describe(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {_describe(value)}")
        return value
    raise TypeError(f"schema type {tp!r} not supported")  # a bug in a schema, not in a file


def _takes_shape(tp: Any, value: dict | list) -> bool:
    if isinstance(value, dict):
        return dataclasses.is_dataclass(tp)
    return typing.get_origin(tp) is tuple


def _describe(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    text = repr(value)
    return f"{type(value).__name__} {text[:40]}"


def _check_range(value: Any, checks: dict[str, Any], where: str) -> None:
    if value is None:
        return
    items = value if isinstance(value, tuple) else (value,)
    for v in items:
        if not isinstance(v, int | float) or isinstance(v, bool):
            continue
        if "gt" in checks and not v > checks["gt"]:
            raise ConfigError(f"{where}: must be > {checks['gt']}, got {v!r}")
        if "ge" in checks and not v >= checks["ge"]:
            raise ConfigError(f"{where}: must be >= {checks['ge']}, got {v!r}")
        if "lt" in checks and not v < checks["lt"]:
            raise ConfigError(f"{where}: must be < {checks['lt']}, got {v!r}")
        if "le" in checks and not v <= checks["le"]:
            raise ConfigError(f"{where}: must be <= {checks['le']}, got {v!r}")
    if isinstance(value, tuple):
        if "min_len" in checks and len(value) < checks["min_len"]:
            raise ConfigError(f"{where}: needs at least {checks['min_len']} entries")
        if "max_len" in checks and len(value) > checks["max_len"]:
            raise ConfigError(f"{where}: allows at most {checks['max_len']} entries")


def part(name: str) -> Any:
    """A field that belongs to part ``name`` of a file: required where that part is read.

    A file may leave out a part its reader does not use (the emulator reads no controller);
    a reader that asks for the part gets "missing field", and null is refused as for any
    mapping, so a file read for every part behaves as if the field had no default.
    """
    return field(default=None, metadata={"part": name})


def _without_none(tp: Any) -> Any:
    options = tuple(o for o in typing.get_args(tp) if o is not _NONE)
    return options[0] if len(options) == 1 else typing.Union[options]  # noqa: UP007


def from_mapping(
    cls: type,
    data: Any,
    where: str = "",
    depth: int = 0,
    parts: tuple[str, ...] | None = None,
) -> Any:
    """Build dataclass ``cls`` from a YAML mapping, checking every field.

    ``parts`` names the parts (fields made with ``part``) the reader needs; None = all of them.
    """
    label = where or "(top level)"
    if not isinstance(data, dict):
        raise ConfigError(f"{label}: expected a mapping, got {_describe(data)}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{_join(where, str(key))}: unknown key (known: {known})")
    values = {}
    for name, f in fields.items():
        sub = _join(where, name)
        part_name = f.metadata.get("part")
        needed = part_name is not None and (parts is None or part_name in parts)
        if name not in data:
            optional = f.default is not dataclasses.MISSING
            optional = optional or f.default_factory is not dataclasses.MISSING
            if needed or not optional:
                raise ConfigError(f"{sub}: missing field")
            continue
        tp = _without_none(hints[name]) if needed else hints[name]
        value = _convert(tp, data[name], sub, depth + 1)
        _check_range(value, dict(f.metadata), sub)
        values[name] = value
    obj = cls(**values)
    check = getattr(obj, "check", None)
    if check is not None:
        problem = check()
        if problem:
            field_name, text = problem
            raise ConfigError(f"{_join(where, field_name)}: {text}")
    return obj


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


class YamlLoader(yaml.SafeLoader):
    """safe_load's loader with YAML 1.2's floats: ``1e-9``, ``1E3`` and ``-2.5e-3`` are
    numbers (YAML 1.1, which PyYAML follows, needs a dot and a signed exponent, and reads
    them as strings). Everything else is SafeLoader's."""


_FLOAT_TAG = "tag:yaml.org,2002:float"
YamlLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != _FLOAT_TAG]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
YamlLoader.add_implicit_resolver(
    _FLOAT_TAG,
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def parse_yaml(text: str) -> Any:
    """YAML text as `load` reads it (`YamlLoader`); raises yaml.YAMLError."""
    return yaml.load(text, Loader=YamlLoader)  # noqa: S506 - a SafeLoader subclass


def load(cls: type, path: str | Path, parts: tuple[str, ...] | None = None) -> Any:
    """Read ``path`` (UTF-8 YAML, `YamlLoader`) and validate it as ``cls``; every problem,
    an unreadable, binary or non-UTF-8 file too, is one ConfigError line naming the file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: not a UTF-8 text file (byte {raw[exc.start]:#04x} at offset {exc.start})"
        ) from None
    try:
        data = parse_yaml(text)
    except yaml.reader.ReaderError as exc:  # a control character: a binary file, most likely
        char = exc.character if isinstance(exc.character, int) else ord(exc.character)
        raise ConfigError(
            f"{path}: not a YAML text file (control character U+{char:04X} at offset "
            f"{exc.position})"
        ) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or type(exc).__name__
        raise ConfigError(f"{path}: not valid YAML{at}: {problem}") from None
    except RecursionError:
        raise ConfigError(f"{path}: nested too deeply") from None
    try:
        return from_mapping(cls, data, parts=parts)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: nested too deeply") from None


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
    """A scenario file with the parts its reader needs (by default every part)."""
    return load(Scenario, path, parts=parts)


def load_controller_part(path: str | Path) -> Scenario:
    """The scenario as the controller side reads it: ``plant`` may be left out."""
    return load_scenario(path, parts=(CONTROLLER,))


def load_plant_part(path: str | Path) -> Scenario:
    """The scenario as the emulator reads it: ``controller`` and ``trajectory`` may be left out."""
    return load_scenario(path, parts=(PLANT,))


def scenario_yaml(path: str | Path) -> str:
    """The file's text, for the log's metadata record (the config the run really used)."""
    return Path(path).read_text()


# -- shared by every room (config is the leaf each of them may import) ----------------------


def to_plain(obj: Any) -> Any:
    """``dataclasses.asdict`` output with tuples as lists, so ``yaml.safe_dump`` writes it
    as plain YAML that ``load`` reads back (a tuple would need a Python tag)."""
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple | list):
        return [to_plain(v) for v in obj]
    return obj


class ExitCode(IntEnum):
    """Process exit codes of every command (DESIGN.md, command line)."""

    OK = 0  # done
    FAULT = 1  # runtime fault (drive or bus); for replay: the commands differ
    USAGE = 2  # bad usage or config: one line naming file, field and problem
