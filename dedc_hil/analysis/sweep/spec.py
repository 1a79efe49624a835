"""A sweep spec: a base scenario, the axes that vary, the metrics kept. YAML -> a checked value.

    base: ../scenarios/fig9c_consensus_de.yaml   # relative to the spec, or a shipped name
    vary:
      - name: J                                  # default: the first path
        path: plant.links[*].J                   # or a list of paths, all set together
        scale: true                              # multiply the base value (default: absolute)
        range: {start: 0.5, stop: 2.0, num: 7, spacing: log}    # or lin (default)
      - path: controller.desired_model.K
        values: [0.0259, 0.03]
      - path: plant.links[*].mass_kg
        distribution: {kind: uniform, low: 0.0, high: 0.3}      # normal: mean, sigma;
        each: true                               # loguniform: low, high (> 0)
    runs: 20          # Monte Carlo draws per grid point (only with a distribution)
    seed: 1
    metrics: {after_s: 1.5, diverged_rad: 10.0}
    plot: {map: [J, K], line: J, metric: tracking_after_max_rad}

Members are the grid's product (the first axis slowest) times the draws: member
``g * runs + d`` is grid point g with draw d, whose values come from a generator seeded with
``(seed, d)`` alone, so a member's scenario depends neither on the engine nor on --resume.
A `[*]` path sets every element; a distribution draws one value for them all, or one each
with ``each: true``. Every problem is one line naming the key (`ConfigError`, exit 2).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from dedc_hil import resources
from dedc_hil.config import (
    ConfigError,
    Scenario,
    describe,
    from_mapping,
    load_scenario,
    read_yaml,
    to_plain,
)

KINDS = ("values", "range", "distribution")
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "sigma"),
                 "loguniform": ("low", "high")}
SPEC_KEYS = ("base", "vary", "runs", "seed", "metrics", "plot", "description")
AXIS_KEYS = ("name", "path", "scale", "each", *KINDS)
METRIC_KEYS = ("after_s", "diverged_rad")
PLOT_KEYS = ("map", "line", "metric")
METRICS = (  # a member's figures, its row's columns (members.py computes them)
    "tracking_after_max_rad",
    "tracking_after_rms_rad",
    "disagreement_after_max_rad",
    "d_hat_error_final_A",
    "saturated_s",
    "tracking_max_rad",
)
_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\*|\d+)\]|\.")


@dataclass(frozen=True)
class Axis:
    name: str
    paths: tuple[tuple[str | int, ...], ...]  # parsed; "*" where every element is set
    scale: bool
    each: bool
    grid: tuple[float, ...] | None  # values or range; None for a distribution
    distribution: tuple[str, float, float] | None  # (kind, p1, p2)


@dataclass(frozen=True)
class Metrics:
    after_s: float = 0.0  # tracking error and disagreement over t >= after_s
    diverged_rad: float = 10.0  # diverged: max |q_ref - q| above this, or a non-finite figure


@dataclass(frozen=True)
class Spec:
    source: str  # the spec file
    base_path: str
    base: dict  # the base scenario, plain (every field explicit)
    axes: tuple[Axis, ...]
    runs: int
    seed: int
    metrics: Metrics
    plot: dict
    text: dict  # the spec as read, for sweep.yaml

    @property
    def grid_axes(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if a.grid is not None)

    @property
    def random_axes(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if a.distribution is not None)

    @property
    def n_grid(self) -> int:
        return math.prod(len(a.grid) for a in self.grid_axes)

    @property
    def n_members(self) -> int:
        return self.n_grid * self.runs

    def with_runs(self, runs: int) -> Spec:
        if not self.random_axes:
            raise ConfigError(f"{self.source}: --runs: the spec has no distribution to draw")
        if runs < 1:
            raise ConfigError(f"--runs: must be >= 1, got {runs}")
        _check_size(self.n_grid, runs, "--runs")
        return Spec(**{**self.__dict__, "runs": runs})


# A sweep's members are listed and each validated before the first runs: beyond this many that
# alone takes hours and gigabytes (1e10 members grew 270 MB/s, reviewed 2026-12-24), and at the
# 185 runs/s of BENCHMARKS.md's batched passes 10^7 members are 15 hours on this machine.
MAX_MEMBERS = 10**7


def _check_size(n_grid: int, runs: int, where: str) -> None:
    if n_grid * runs > MAX_MEMBERS:
        raise ConfigError(
            f"{where}: {n_grid} grid points x {runs} runs = {n_grid * runs:.3g} members, more "
            f"than the {MAX_MEMBERS:.0e} a sweep takes: split it into several"
        )


# -- reading ---------------------------------------------------------------------------------


def load_spec(path: str | Path) -> Spec:
    path = Path(path)
    data = read_yaml(path)  # the one loader: YAML 1.2 floats, one line for a bad file
    try:
        return parse_spec(data, path)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def parse_spec(data: Any, path: Path) -> Spec:
    data = _mapping(data, "(top level)", SPEC_KEYS)
    base_path = _base_path(_required(data, "base", str), path)
    scenario = load_scenario(base_path)
    base = to_plain(_asdict(scenario))
    vary = data.get("vary")
    if not isinstance(vary, list) or not vary:
        raise ConfigError("vary: expected a non-empty list of axes")
    axes = tuple(_axis(a, f"vary[{i}]", base) for i, a in enumerate(vary))
    names = [a.name for a in axes]
    for name in names:
        if names.count(name) > 1:
            raise ConfigError(f"vary: two axes named {name!r} (give each a name:)")
    _no_shared_targets(axes, base)
    random = any(a.distribution is not None for a in axes)
    runs = data.get("runs", 1)
    if not _is_int(runs) or runs < 1:
        raise ConfigError(f"runs: must be an integer >= 1, got {runs!r}")
    if runs > 1 and not random:
        raise ConfigError("runs: more than 1 needs an axis with a distribution")
    _check_size(math.prod(len(a.grid) for a in axes if a.grid is not None), runs, "vary")
    seed = data.get("seed", 0)
    if not _is_int(seed) or seed < 0:
        raise ConfigError(f"seed: must be an integer >= 0, got {seed!r}")
    m = _mapping(data.get("metrics", {}), "metrics", METRIC_KEYS)
    metrics = Metrics(
        after_s=_number(m.get("after_s", 0.0), "metrics.after_s", ge=0.0),
        diverged_rad=_number(m.get("diverged_rad", 10.0), "metrics.diverged_rad", gt=0.0),
    )
    plot = _mapping(data.get("plot", {}), "plot", PLOT_KEYS)
    for key in ("map", "line"):
        chosen = plot.get(key)
        wanted = chosen if isinstance(chosen, list) else [] if chosen is None else [chosen]
        if key == "map" and chosen is not None and len(wanted) != 2:
            raise ConfigError(f"plot.map: expected two axis names, got {chosen!r}")
        for name in wanted:
            if name not in names:
                raise ConfigError(f"plot.{key}: no axis named {name!r} (axes: {names})")
    if "metric" in plot and plot["metric"] not in METRICS:
        raise ConfigError(
            f"plot.metric: expected one of {', '.join(METRICS)}, got {plot['metric']!r}"
        )
    spec = Spec(str(path), str(base_path), base, axes, runs, seed, metrics, plot, data)
    member_scenario(spec, 0)  # the base with the first values must load
    return spec


def _asdict(scenario: Scenario) -> dict:
    import dataclasses

    return dataclasses.asdict(scenario)


def _base_path(text: str, spec_path: Path) -> Path:
    here = (spec_path.parent / text).resolve()
    if here.is_file():
        return here
    for name in (text, f"scenarios/{text}", f"scenarios/{text}.yaml"):
        try:
            shipped = resources.shipped(name)
        except (FileNotFoundError, ValueError):
            continue
        if shipped.is_file():
            return shipped
    raise ConfigError(f"base: no scenario {text!r} beside the spec or shipped")


def _axis(data: Any, where: str, base: dict) -> Axis:
    data = _mapping(data, where, AXIS_KEYS)
    raw = _required(data, "path", (str, list), where)
    texts = raw if isinstance(raw, list) else [raw]
    if not texts or not all(isinstance(t, str) for t in texts):
        raise ConfigError(f"{where}.path: expected a path or a list of paths")
    paths = tuple(parse_path(t, f"{where}.path") for t in texts)
    for text, p in zip(texts, paths, strict=True):
        for found in expand(base, p, f"{where}.path {text}"):
            value = get(base, found)
            if not _is_number(value):
                raise ConfigError(
                    f"{where}.path: {text} is {describe(value)} in the base scenario, not a number"
                )
    kinds = [k for k in KINDS if k in data]
    if len(kinds) != 1:
        raise ConfigError(f"{where}: give exactly one of {', '.join(KINDS)}")
    scale = data.get("scale", False)
    each = data.get("each", False)
    for key, flag in (("scale", scale), ("each", each)):
        if not isinstance(flag, bool):
            raise ConfigError(f"{where}.{key}: expected true or false, got {flag!r}")
    grid = distribution = None
    kind = kinds[0]
    if kind == "values":
        values = data["values"]
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{where}.values: expected a non-empty list of numbers")
        for i, v in enumerate(values):
            _number(v, f"{where}.values[{i}]")
        grid = tuple(values)
    elif kind == "range":
        grid = _range(data["range"], f"{where}.range")
    else:
        distribution = _distribution(data["distribution"], f"{where}.distribution")
    if each and distribution is None:
        raise ConfigError(f"{where}.each: only a distribution draws one value per element")
    return Axis(data.get("name", texts[0]), paths, scale, each, grid, distribution)


def _range(data: Any, where: str) -> tuple[float, ...]:
    data = _mapping(data, where, ("start", "stop", "num", "spacing"))
    start = _number(_required(data, "start", object, where), f"{where}.start")
    stop = _number(_required(data, "stop", object, where), f"{where}.stop")
    num = _required(data, "num", object, where)
    if not _is_int(num) or num < 1:
        raise ConfigError(f"{where}.num: must be an integer >= 1 (an empty range), got {num!r}")
    if num > MAX_MEMBERS:
        raise ConfigError(
            f"{where}.num: {num:.3g} values, more than the {MAX_MEMBERS:.0e} members a sweep takes"
        )
    spacing = data.get("spacing", "lin")
    if spacing == "lin":
        return tuple(float(v) for v in np.linspace(start, stop, num))
    if spacing == "log":
        if not (start > 0 and stop > 0):
            raise ConfigError(f"{where}: a log range needs start and stop > 0")
        return tuple(float(v) for v in np.geomspace(start, stop, num))
    raise ConfigError(f"{where}.spacing: expected lin or log, got {spacing!r}")


def _distribution(data: Any, where: str) -> tuple[str, float, float]:
    data = _mapping(data, where, ("kind", "low", "high", "mean", "sigma"))
    kind = _required(data, "kind", str, where)
    if kind not in DISTRIBUTIONS:
        raise ConfigError(f"{where}.kind: expected one of {', '.join(DISTRIBUTIONS)}, got {kind!r}")
    names = DISTRIBUTIONS[kind]
    for key in data:
        if key != "kind" and key not in names:
            raise ConfigError(f"{where}.{key}: not a parameter of {kind} ({', '.join(names)})")
    p1, p2 = (_number(_required(data, n, object, where), f"{where}.{n}") for n in names)
    if kind == "normal" and not p2 > 0:
        raise ConfigError(f"{where}.sigma: must be > 0, got {p2!r}")
    if kind in ("uniform", "loguniform") and not p2 > p1:
        raise ConfigError(f"{where}.high: must be > low ({p1!r}), got {p2!r}")
    if kind == "loguniform" and not p1 > 0:
        raise ConfigError(f"{where}.low: must be > 0 for loguniform, got {p1!r}")
    return kind, p1, p2


# -- paths into the plain scenario -------------------------------------------------------------


def _path_text(path: tuple) -> str:
    """A concrete path as a spec writes it: plant.links[0].J."""
    return "".join(f"[{step}]" if isinstance(step, int) else f".{step}" for step in path)[1:]


def parse_path(text: str, where: str) -> tuple[str | int, ...]:
    steps: list[str | int] = []
    pos = 0
    while pos < len(text):
        m = _STEP.match(text, pos)
        if m is None or m.end() == pos:
            raise ConfigError(f"{where}: cannot read {text!r} at character {pos + 1}")
        if m.group(1):
            steps.append(m.group(1))
        elif m.group(2):
            steps.append("*" if m.group(2) == "*" else int(m.group(2)))
        pos = m.end()
    if not steps or not isinstance(steps[0], str):
        raise ConfigError(f"{where}: {text!r} must start with a key")
    return tuple(steps)


def expand(doc: Any, path: tuple, where: str) -> list[tuple]:
    """The concrete paths (no `*`) that ``path`` names in ``doc``; unknown ones are an error."""
    out: list[tuple] = [()]
    node_of = {(): doc}
    for step in path:
        nxt = []
        for prefix in out:
            node = node_of[prefix]
            if step == "*":
                if not isinstance(node, list):
                    raise ConfigError(f"{where}: [*] on {describe(node)}, not a list")
                keys = list(range(len(node)))
            elif isinstance(step, int):
                if not isinstance(node, list) or not 0 <= step < len(node):
                    size = len(node) if isinstance(node, list) else None
                    raise ConfigError(
                        f"{where}: no element [{step}] ("
                        + (f"{size} entries)" if size is not None else f"{describe(node)})")
                    )
                keys = [step]
            else:
                if not isinstance(node, dict) or step not in node:
                    known = ", ".join(sorted(node)) if isinstance(node, dict) else describe(node)
                    raise ConfigError(f"{where}: unknown key {step!r} (here: {known})")
                keys = [step]
            for key in keys:
                node_of[(*prefix, key)] = node[key]
                nxt.append((*prefix, key))
        out = nxt
    return out


def get(doc: Any, path: tuple) -> Any:
    for step in path:
        doc = doc[step]
    return doc


def _set(doc: Any, path: tuple, value: Any) -> None:
    for step in path[:-1]:
        doc = doc[step]
    doc[path[-1]] = value


# -- members ---------------------------------------------------------------------------------


def member_values(spec: Spec, member: int) -> dict[str, float | list[float]]:
    """Axis name -> the value (a scale factor where ``scale``) of member ``member``."""
    if not 0 <= member < spec.n_members:
        raise ConfigError(f"--member: {member} not in 0..{spec.n_members - 1}")
    g, d = divmod(member, spec.runs)
    sizes = [len(a.grid) for a in spec.grid_axes]
    index = [int(i) for i in np.unravel_index(g, sizes)] if sizes else []
    out: dict[str, float | list[float]] = {}
    for axis, i in zip(spec.grid_axes, index, strict=True):
        out[axis.name] = axis.grid[i]
    rng = np.random.default_rng([spec.seed, d])
    for axis in spec.random_axes:
        n = _element_count(spec, axis) if axis.each else 1
        draws = [float(x) for x in _draw(rng, axis.distribution, n)]
        out[axis.name] = draws if axis.each else draws[0]
    return out


def _draw(rng: np.random.Generator, dist: tuple[str, float, float], n: int) -> np.ndarray:
    kind, p1, p2 = dist
    if kind == "uniform":
        return rng.uniform(p1, p2, n)
    if kind == "normal":
        return rng.normal(p1, p2, n)
    return np.exp(rng.uniform(math.log(p1), math.log(p2), n))


def _element_count(spec: Spec, axis: Axis) -> int:
    return sum(len(expand(spec.base, p, axis.name)) for p in axis.paths)


def member_plain(spec: Spec, member: int) -> dict:
    """Member ``member``'s scenario as a plain dict (the base with its values substituted)."""
    import copy

    doc = copy.deepcopy(spec.base)
    values = member_values(spec, member)
    for axis in spec.axes:
        value = values[axis.name]
        targets = [t for p in axis.paths for t in expand(spec.base, p, axis.name)]
        each = value if isinstance(value, list) else [value] * len(targets)
        for target, v in zip(targets, each, strict=True):
            old = get(spec.base, target)
            new = old * v if axis.scale else v
            # An integer field (encoder counts) takes the nearest integer of a scaled value.
            _set(doc, target, int(round(new)) if _is_int(old) and axis.scale else new)
    doc["name"] = f"{spec.base['name']}~{member}"
    return doc


def member_scenario(spec: Spec, member: int) -> Scenario:
    """The validated scenario of member ``member``; a value the loader refuses is one line."""
    doc = member_plain(spec, member)
    try:
        scenario = from_mapping(Scenario, doc)
        if not spec.metrics.after_s < scenario.duration_s:
            raise ConfigError(
                f"metrics.after_s: {spec.metrics.after_s:g} s is not within the run's "
                f"duration_s {scenario.duration_s:g} s (the after-figures would have no cycle)"
            )
    except ConfigError as exc:
        values = member_values(spec, member)
        raise ConfigError(f"member {member} {values}: {exc}") from None
    return scenario


def _no_shared_targets(axes: tuple[Axis, ...], base: dict) -> None:
    """Two axes that set one element: the row would give both values, the run only the
    last's."""
    owner: dict[tuple, str] = {}
    for axis in axes:
        for path in axis.paths:
            for found in expand(base, path, axis.name):
                if found in owner and owner[found] != axis.name:
                    raise ConfigError(
                        f"vary: axes {owner[found]!r} and {axis.name!r} both set "
                        f"{_path_text(found)} (one value per element: split the paths)"
                    )
                owner[found] = axis.name


def member_yaml(spec: Spec, member: int) -> str:
    member_scenario(spec, member)
    return yaml.safe_dump(member_plain(spec, member), sort_keys=False)


# -- small checks ------------------------------------------------------------------------------


def _mapping(data: Any, where: str, known: tuple[str, ...]) -> dict:
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {describe(data)}")
    for key in data:
        if key not in known:
            prefix = "" if where == "(top level)" else f"{where}."
            raise ConfigError(f"{prefix}{key}: unknown key (known: {', '.join(known)})")
    return data


def _required(data: dict, key: str, tp: Any, where: str = "") -> Any:
    name = f"{where}.{key}" if where else key
    if key not in data:
        raise ConfigError(f"{name}: missing field")
    value = data[key]
    if tp is not object and not isinstance(value, tp):
        raise ConfigError(f"{name}: expected {getattr(tp, '__name__', 'a path')}, got "
                          f"{describe(value)}")
    return value


def _number(value: Any, where: str, gt: float | None = None, ge: float | None = None) -> float:
    if not _is_number(value) or not math.isfinite(value):
        raise ConfigError(f"{where}: expected a finite number, got {describe(value)}")
    if gt is not None and not value > gt:
        raise ConfigError(f"{where}: must be > {gt}, got {value!r}")
    if ge is not None and not value >= ge:
        raise ConfigError(f"{where}: must be >= {ge}, got {value!r}")
    return value


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


