"""`dedc-hil identify`: each link's model from a log's measured q and applied u (/cycle).

Model per link (rad, A, SI): ``J q'' + B q' + c sign(q') + m g l cos(q) = K u``. Only the
ratios ``theta = (K/J, B/J, c/J, m g l/J)`` are identifiable from q and u; with K given (a
datasheet, the drive profile, or the log's scenario) also J = K / (K/J), B, c and m g l.

Method: modulating functions (Shinbrot's method), i.e. the model integrated over windows
against a smooth weight, so the quantised positions are never differentiated. Over a window
[t_a, t_a + W] of m periods, with ``phi(s) = (tau (1 - tau))^4 / (W Beta(5, 5))``, ``tau = (s -
t_a) / W`` (unit area; phi and its first three derivatives vanish at both ends), integrating by
parts twice gives, without boundary terms,

    int phi'' q  =  (B/J) int phi' q  +  (K/J) int phi u  -  (c/J) int phi sign(q')
                    -  (m g l/J) int phi cos(q)

The left side and the B/J regressor are sums of the sampled q against phi'' and phi' (the
trapezoid rule; the weights vanish at the ends, so that is all of it); u, cos(q_k) and the
sign are taken as held over each period, as a drive holds its current (and the emulator its
gravity torque), so their integrals are exact sums against the integrals of phi over each
period. sign(q') is that of the central difference q(k+1) - q(k-1). One row per window;
windows of ``window_s`` (default 0.2 s, at least 50 periods) every ``hop_s`` (default a
quarter of the window); a window is used
only if its cycles are contiguous (no seq gap), none was a held TPDO (``missed``) and none was
saturated. Ordinary least squares on the rows gives theta.

Confidence intervals: windows that overlap share samples, so their residuals are correlated
(and the quantisation error of a slowly moving link is not white either). The covariance is
the Newey-West (Bartlett kernel) sandwich ``(X'X)^-1 S (X'X)^-1`` with ``S`` summing residual
products up to a lag of twice the windows' overlap; the 95 % interval is ``theta +- 1.96 sd``.
It is the sampling uncertainty of an unbiased fit under the stated noise; it does not cover
a wrong model structure (e.g. a current loop that is not ideal, a bus delay in realtime runs).

Fit quality: the first 70 % of the cycles after ``--after`` are fitted, the last 30 % are the
validation part. The identified model is simulated over it (exact ZOH of ``q'' = -(B/J) q' +
a``, ``a = (K/J) u - (c/J) sign(q') - (m g l/J) cos(q)`` held per period, as the emulator does)
driven by the logged u from the logged q and a central-difference velocity at the validation
start; ``nrmse = rms(q_sim - q) / rms(q - mean(q))`` over the validation part.

Refusals (one line per link, no numbers): a link whose position range in the fit part is
below ``MIN_RANGE_RAD`` (never moved); more than ``MAX_SATURATED_FRACTION`` of the fit cycles
saturated (the current that flowed is not known from u; a cycle whose |u| passes the drive's
own limit, the log's scenario's plant.links[].current_limit_A, counts too); too few usable
windows; fewer than
``MIN_MOVING_FRACTION`` of the windows in which q moves by more than ``MIN_RANGE_RAD`` (a hold
without excitation: a settling transient at the start is not enough); a regressor whose
column-scaled condition number exceeds ``MAX_CONDITION`` (the excitation does not separate
inertia, friction and gravity); a K/J whose 95 % interval reaches 0 (the current does not
explain the motion: clipped by a drive, a wrong sign or unit).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import yaml

from dedc_hil.control.link import G_M_S2, link_zoh, zoh_step

SCHEMA = "dedc-hil.identify/1"
PARAMS = ("K_over_J", "B_over_J", "coulomb_over_J", "gravity_over_J")

PHI_ORDER = 4
Z95 = 1.959964
MIN_RANGE_RAD = 1e-3
MAX_SATURATED_FRACTION = 0.01
MAX_CONDITION = 1e3
MIN_WINDOWS = 20
MIN_MOVING_FRACTION = 0.25  # of the windows, each moving by more than MIN_RANGE_RAD
# The trapezoid rule on the window's weight, a polynomial of degree 8: on identify_table2 at
# 1 kHz B/J is off by up to 6.5 % with windows of 20 periods, 2.2 % at 25, 0.85 % at 30,
# 0.2 % at 40 and 0.05 % at 50 (K/J: 0.04 % at 20). Shorter than MIN is refused; the default
# window is 0.2 s, but at least DEFAULT_MIN periods (0.5 s at 100 Hz).
MIN_WINDOW_PERIODS = 30
DEFAULT_MIN_WINDOW_PERIODS = 50


@dataclass(frozen=True)
class Settings:
    window_s: float | None = None  # None: 0.2 s, at least DEFAULT_MIN_WINDOW_PERIODS
    hop_s: float | None = None  # None: a quarter of the window
    after_s: float = 0.0
    validation_fraction: float = 0.3


@dataclass
class LinkFit:
    """One link's result; ``problem`` set means nothing was identified (all numbers None)."""

    link: int  # 1-based
    problem: str | None = None
    theta: np.ndarray | None = None  # PARAMS order
    cov: np.ndarray | None = None
    nrmse: float | None = None
    n_windows: int = 0
    condition: float | None = None
    q_range_rad: float = 0.0
    saturated_fraction: float = 0.0
    K: float | None = None  # given torque constant, N·m/A
    resolution: np.ndarray | None = None  # PARAMS order: the method's own, see identify_arrays
    K_source: str | None = None

    def ci95(self) -> dict[str, list[float]]:
        sd = np.sqrt(np.diag(self.cov))
        return {
            p: [float(v - Z95 * s), float(v + Z95 * s)]
            for p, v, s in zip(PARAMS, self.theta, sd, strict=True)
        }

    def physical(self) -> dict[str, float] | None:
        """J, B, c, m g l from the given K, with 95 % intervals by the delta method."""
        if self.K is None or self.theta is None:
            return None
        k_j = self.theta[0]
        out: dict = {"K": self.K, "K_source": self.K_source, "ci95": {}}
        grads = {"J": np.array([-self.K / k_j**2, 0, 0, 0])}
        values = {"J": self.K / k_j}
        for name, i in (("B", 1), ("coulomb_Nm", 2), ("mgl_Nm", 3)):
            values[name] = self.K * self.theta[i] / k_j
            g = np.zeros(4)
            g[0] = -self.K * self.theta[i] / k_j**2
            g[i] = self.K / k_j
            grads[name] = g
        for name, value in values.items():
            sd = math.sqrt(float(grads[name] @ self.cov @ grads[name]))
            out[name] = float(value)
            out["ci95"][name] = [float(value - Z95 * sd), float(value + Z95 * sd)]
        return out

    def as_dict(self) -> dict:
        if self.problem is not None:
            return {"link": self.link, "problem": self.problem, **dict.fromkeys(PARAMS)}
        d: dict = {"link": self.link}
        d.update({p: float(v) for p, v in zip(PARAMS, self.theta, strict=True)})
        d["ci95"] = self.ci95()
        d["nrmse"] = self.nrmse
        d["windows"] = self.n_windows
        d["condition"] = self.condition
        phys = self.physical()
        if phys is not None:
            d["physical"] = phys
        return d


@dataclass
class Identification:
    links: list[LinkFit]
    period_s: float
    n_cycles: int
    fit_span_s: tuple[float, float]
    validation_span_s: tuple[float, float]
    notes: list[str] = field(default_factory=list)
    lever_m: list[float] | None = None  # from the log's scenario, for plant_fragment

    @property
    def ok(self) -> bool:
        return all(f.problem is None for f in self.links)

    def as_dict(self) -> dict:
        return {
            "schema": SCHEMA,
            "method": "modulating functions (window integrals), OLS, Newey-West 95 % CI",
            "period_s": self.period_s,
            "cycles": self.n_cycles,
            "fit_s": list(self.fit_span_s),
            "validation_s": list(self.validation_span_s),
            "links": [f.as_dict() for f in self.links],
        }


# -- the regression -------------------------------------------------------------------------


def window_weights(m: int, period_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weights of one window of m periods: (T phi''(t_j), T phi'(t_j)) for the m + 1 samples
    (the trapezoid rule; the ends weigh 0) and int phi over each of the m periods."""
    P = np.polynomial.Polynomial
    base = P([0.0, 1.0, -1.0]) ** PHI_ORDER  # (tau (1 - tau))^p on tau in [0, 1]
    antider = base.integ()
    width_s = m * period_s
    scale = 1.0 / (width_s * (antider(1.0) - antider(0.0)))  # unit area in t
    tau = np.arange(m + 1) / m
    w2 = period_s * scale * base.deriv(2)(tau) / width_s**2
    w1 = period_s * scale * base.deriv(1)(tau) / width_s
    area = scale * width_s * np.diff(antider(tau))
    return w2, w1, area


def usable_cycles(seq: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """Per cycle: True if it follows its predecessor without a seq gap and is not ``bad``."""
    ok = ~bad
    ok[1:] &= np.diff(seq) == 1
    return ok


def regression(
    q: np.ndarray, u: np.ndarray, linked: np.ndarray, m: int, hop: int, period_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(y, X, moving) of the windows of m periods every hop cycles over which ``linked``
    (cycle k usable and contiguous with k - 1) holds for every cycle after the first;
    ``moving``: q moved by more than MIN_RANGE_RAD within the window."""
    n = q.shape[0]
    if n < m + 2:
        return np.zeros(0), np.zeros((0, 4)), np.zeros(0, dtype=bool)
    w2, w1, area = window_weights(m, period_s)
    broken = np.concatenate(([0], np.cumsum(~linked[1:])))  # breaks up to each cycle
    starts = np.arange(1, n - m - 1, hop)
    # every link from starts-1 (for the sign's difference) to starts+m+1 must hold
    whole = broken[starts + m + 1] - broken[starts - 1] == 0
    whole &= linked[starts - 1]
    starts = starts[whole]
    idx = starts[:, None] + np.arange(m + 1)
    qw = q[idx]
    # int phi'' and int phi' of a constant are 0, their trapezoid sums not quite (sum w2 is
    # -0.054 at 50 periods): q less the window's first sample keeps where the link holds
    # (-0.6 rad, or a turn away) out of the two q regressors
    dqw = qw - qw[:, :1]
    sign = np.sign(q[idx[:, :-1] + 1] - q[idx[:, :-1] - 1])
    y = dqw @ w2
    moving = np.ptp(qw, axis=1) > MIN_RANGE_RAD
    X = np.column_stack(
        (dqw @ w1, u[idx[:, :-1]] @ area, -(sign @ area), -(np.cos(qw[:, :-1]) @ area))
    )
    # columns: B/J, K/J, c/J, mgl/J -> reorder to PARAMS
    return y, X[:, [1, 0, 2, 3]], moving


def least_squares(y: np.ndarray, X: np.ndarray, lag: int) -> tuple[np.ndarray, np.ndarray]:
    """OLS estimate and its Newey-West covariance (Bartlett weights up to ``lag`` rows)."""
    theta, *_ = np.linalg.lstsq(X, y, rcond=None)
    e = y - X @ theta
    xe = X * e[:, None]
    S = xe.T @ xe
    for ell in range(1, min(lag, len(y) - 1) + 1):
        g = xe[ell:].T @ xe[:-ell]
        S += (1.0 - ell / (lag + 1)) * (g + g.T)
    inv = np.linalg.inv(X.T @ X)
    return theta, inv @ S @ inv


def condition_number(X: np.ndarray) -> float:
    norms = np.linalg.norm(X, axis=0)
    if np.any(norms == 0):
        return math.inf
    s = np.linalg.svd(X / norms, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else math.inf


# -- validation by free-run simulation ---------------------------------------------------


def free_run(
    theta: np.ndarray,
    q0_rad: float,
    dq0_rad_s: float,
    u: np.ndarray,
    steps: np.ndarray,
    period_s: float,
) -> np.ndarray:
    """q of the identified model at each logged cycle, from (q0, dq0) at the first, driven by
    the logged u held until the next logged cycle (``steps[k]`` periods after cycle k)."""
    k_j, b_j, c_j, g_j = (float(v) for v in theta)
    zoh = link_zoh(1.0, max(b_j, 0.0), period_s)
    q = np.empty(u.shape[0])
    qk, dqk = q0_rad, dq0_rad_s
    for k in range(u.shape[0]):
        q[k] = qk
        for _ in range(int(steps[k])):
            a = k_j * u[k] - c_j * math.copysign(1.0, dqk) * (dqk != 0.0) - g_j * math.cos(qk)
            qk, dqk = zoh_step(zoh, qk, dqk, a)
        if not math.isfinite(qk) or abs(qk) > 1e6:
            q[k:] = math.inf
            break
    return q


def nrmse(q_sim: np.ndarray, q: np.ndarray) -> float:
    spread = float(np.sqrt(np.mean((q - q.mean()) ** 2)))
    if not np.all(np.isfinite(q_sim)) or spread == 0.0:
        return math.inf
    return float(np.sqrt(np.mean((q_sim - q) ** 2)) / spread)


# -- per link and per log -----------------------------------------------------------------


def identify_arrays(
    seq: np.ndarray,
    q: np.ndarray,
    u: np.ndarray,
    saturated: np.ndarray,
    missed: np.ndarray | None,
    period_s: float,
    settings: Settings = Settings(),
    K: Sequence[float | None] | None = None,
    K_source: str | None = None,
) -> Identification:
    """Fit every link of the (n,) seq and (n, N) q, u, saturated [, missed] columns."""
    n, n_links = q.shape
    if settings.window_s is None:
        m = max(int(round(0.2 / period_s)), DEFAULT_MIN_WINDOW_PERIODS)
    else:
        m = int(round(settings.window_s / period_s))
    window_s = m * period_s
    if m < MIN_WINDOW_PERIODS:
        raise ValueError(
            f"--window {window_s:g} s is {m} periods at {1 / period_s:g} Hz: a window "
            f"needs at least {MIN_WINDOW_PERIODS} ({MIN_WINDOW_PERIODS * period_s:g} s) for its "
            "integrals to hold"
        )
    t = (seq - seq[0]) * period_s
    keep = t >= settings.after_s - 1e-12
    if not keep.any():
        raise ValueError(
            f"--after {settings.after_s:g} s is past the log's last cycle, at {t[-1]:.3f} s"
        )
    seq, q, u, saturated, t = seq[keep], q[keep], u[keep], saturated[keep], t[keep]
    missed = None if missed is None else missed[keep]
    n_use = seq.shape[0]
    split = int(round(n_use * (1.0 - settings.validation_fraction)))
    fits: list[LinkFit] = []
    result = Identification(
        fits,
        period_s,
        n,
        (float(t[0]), float(t[split - 1])) if split > 0 else (0.0, 0.0),
        (float(t[split]), float(t[-1])) if split < n_use else (0.0, 0.0),
    )
    hop = max(1, int(round(m / 4 if settings.hop_s is None else settings.hop_s / period_s)))
    lag = 2 * math.ceil(m / hop)
    for j in range(n_links):
        fit = LinkFit(link=j + 1)
        if K is not None and K[j] is not None:
            fit.K, fit.K_source = float(K[j]), K_source
        fits.append(fit)
        bad = saturated[:, j].copy()
        if missed is not None:
            bad |= missed[:, j]
        qf = q[:split, j]
        fit.q_range_rad = float(qf.max() - qf.min()) if split else 0.0
        fit.saturated_fraction = float(saturated[:split, j].mean()) if split else 0.0
        if fit.q_range_rad < MIN_RANGE_RAD:
            fit.problem = (
                f"link {j + 1}: never moved in the fit part (position range "
                f"{fit.q_range_rad:.2e} rad < {MIN_RANGE_RAD} rad): nothing to identify"
            )
            continue
        if fit.saturated_fraction > MAX_SATURATED_FRACTION:
            fit.problem = (
                f"link {j + 1}: current saturated in {100 * fit.saturated_fraction:.1f} % of "
                f"the fit cycles (> {100 * MAX_SATURATED_FRACTION:.0f} %): at the limit the "
                "current that flowed is not known from u; excite with less amplitude"
            )
            continue
        linked = usable_cycles(seq[:split], bad[:split])
        y, X, moving = regression(q[:split, j], u[:split, j], linked, m, hop, period_s)
        fit.n_windows = int(y.shape[0])
        if fit.n_windows < MIN_WINDOWS:
            fit.problem = (
                f"link {j + 1}: only {fit.n_windows} usable windows of {window_s:g} s "
                f"(need {MIN_WINDOWS}; gaps, held TPDOs or saturation break them): log too short"
            )
            continue
        if moving.mean() < MIN_MOVING_FRACTION:
            fit.problem = (
                f"link {j + 1}: not excited: q moves by more than {MIN_RANGE_RAD} rad in only "
                f"{int(moving.sum())} of {fit.n_windows} windows (need "
                f"{100 * MIN_MOVING_FRACTION:.0f} %); a hold without excitation?"
            )
            continue
        fit.condition = condition_number(X)
        if not fit.condition <= MAX_CONDITION:
            fit.problem = (
                f"link {j + 1}: the regressor is ill-conditioned (condition {fit.condition:.3g} "
                f"> {MAX_CONDITION:g}): the excitation does not separate inertia, friction "
                "and gravity; sweep q wider and over more frequencies"
            )
            continue
        fit.theta, fit.cov = least_squares(y, X, lag)
        k_j_low = fit.theta[0] - Z95 * math.sqrt(fit.cov[0, 0])
        if not k_j_low > 0:
            fit.problem = (
                f"link {j + 1}: the current does not explain the motion (K/J "
                f"{fit.theta[0]:.4g}, 95 % interval from {k_j_low:.4g}: not > 0); a drive "
                "that clipped the current below the command, a wrong sign or unit?"
            )
            fit.theta = fit.cov = None
            continue
        # what a quadrature error of (T / W)^2 of the left side moves each ratio by: below
        # it a value is the method's rounding (an exact plant's c/J of -1e-9), not the link's
        fit.resolution = np.linalg.norm(y) / np.linalg.norm(X, axis=0) / m**2
        if split < n_use - 2:
            v = slice(split, n_use)
            qv = q[v, j]
            dq0 = (q[split + 1, j] - q[split - 1, j]) / (2.0 * period_s)
            steps = np.append(np.diff(seq[v]), 1)
            fit.nrmse = nrmse(free_run(fit.theta, qv[0], dq0, u[v, j], steps, period_s), qv)
    return result


def identify_log(
    paths, settings: Settings = Settings(), K: Sequence[float] | None = None
) -> Identification:
    """Read /cycle through the public reader and fit; K from ``K`` or the log's scenario."""
    from dedc_hil.analysis.inspect import logged_scenario
    from dedc_hil.config import ConfigError
    from dedc_hil.recorder import read_log

    log = read_log(paths)
    c = log.cycles
    if len(c) == 0:
        raise ConfigError("the log has no /cycle record")
    scenario = None
    try:
        scenario = logged_scenario(log.metadata)
    except ConfigError:
        pass
    period_s = scenario.period_s if scenario is not None else _period_from(c)
    plant = scenario.plant if scenario is not None and scenario.n_links == c.n_links else None
    source = None
    if K is not None:
        if len(K) == 1:
            K = list(K) * c.n_links
        if len(K) != c.n_links:
            raise ConfigError(f"--K: give 1 or {c.n_links} values, got {len(K)}")
        source = "--K"
    elif plant is not None:
        K = [link.K for link in plant.links]
        source = "the log's scenario (plant.links[].K)"
    saturated, note = c.saturated, None
    if plant is not None:
        # /cycle's u is the command: where a drive's own limit is lower, it clipped what flowed
        clipped = np.abs(c.u) > drive_limits_A(log.metadata, scenario)
        if clipped.any():
            saturated = saturated | clipped
            note = (
                f"{int(clipped.any(axis=1).sum())} cycles above a drive's own limit (its "
                "0x6072 / 0x6073 as bring-up read them, or the scenario's "
                "plant.links[].current_limit_A) count as saturated"
            )
    try:
        result = identify_arrays(
            c.seq, c.q, c.u, saturated, c.missed, period_s, settings, K, source
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    if log.truncated:
        result.notes.append(f"truncated log: recovered {len(c)} cycles")
    if note is not None:
        result.notes.append(note)
    result.lever_m = None if plant is None else [link.lever_m for link in plant.links]
    return result


def drive_limits_A(metadata: dict[str, str], scenario) -> np.ndarray:
    """Per link, the current its drive applies at most: the scenario's plant.links[]
    .current_limit_A (what simulate and the emulator apply) and, in a daemon's log, the
    drive's 0x6072 / 0x6073 as bring-up read them (metadata ``drives``); inf where neither."""
    import json

    from dedc_hil.analysis.replay import logged_drives
    from dedc_hil.compose import controller_params
    from dedc_hil.fieldbus.bringup import DriveInfo

    out = np.array(
        [np.inf if link.current_limit_A is None else link.current_limit_A
         for link in scenario.plant.links]
    )
    drives, order = metadata.get("drives"), logged_drives(metadata)
    if not drives or not order or len(order) != len(out):
        return out
    infos = json.loads(drives)
    full_scale_A = controller_params(scenario).rated_current_A
    if full_scale_A is None:
        return out
    for j, (bus, node) in enumerate(order):
        info = infos.get(str(node) if bus is None else f"{bus}:{node}")
        if info is None:
            continue
        per_mille = DriveInfo(**info).limit_per_mille(float(full_scale_A[j]))
        if per_mille is not None:
            out[j] = min(out[j], per_mille * float(full_scale_A[j]) / 1000.0)
    return out


def _period_from(c) -> float:
    steps = np.diff(c.seq)
    dt = np.diff(c.t)
    ok = steps > 0
    if not ok.any():
        raise ValueError("cannot tell the period from a log of one cycle")
    return float(np.median(dt[ok] / steps[ok]))


# -- output -------------------------------------------------------------------------------


def format_table(result: Identification) -> str:
    lines = [
        f"identify: {result.n_cycles} cycles at {1 / result.period_s:g} Hz; fit "
        f"{result.fit_span_s[0]:.3f}-{result.fit_span_s[1]:.3f} s, validation "
        f"{result.validation_span_s[0]:.3f}-{result.validation_span_s[1]:.3f} s",
        "  model J q'' + B q' + c sign(q') + m g l cos(q) = K u; estimate [95 % interval]",
    ]
    lines += [f"  {note}" for note in result.notes]
    for f in result.links:
        if f.problem is not None:
            lines.append(f"  {f.problem}")
            continue
        ci = f.ci95()
        lines.append(
            f"  link {f.link}: {f.n_windows} windows, condition {f.condition:.3g}, "
            f"free-run NRMSE on validation {f.nrmse:.4f}"
        )
        for p, v in zip(PARAMS, f.theta, strict=True):
            lo, hi = ci[p]
            lines.append(f"    {p:15s} {v:+.6g}  [{lo:+.6g}, {hi:+.6g}]")
        phys = f.physical()
        if phys is not None:
            lines.append(f"    with K = {phys['K']:g} N·m/A from {phys['K_source']}:")
            for name, unit in (
                ("J", "kg·m²"),
                ("B", "N·m·s/rad"),
                ("coulomb_Nm", "N·m"),
                ("mgl_Nm", "N·m"),
            ):
                lo, hi = phys["ci95"][name]
                lines.append(f"    {name:15s} {phys[name]:+.6g}  [{lo:+.6g}, {hi:+.6g}] {unit}")
    return "\n".join(lines)


def plant_fragment(result: Identification) -> str:
    """A ``plant:`` YAML mapping (scenario format) from the identified links.

    m g l maps back as ``mass_kg = m g l / (g lever_m)`` with the log's scenario's lever, or
    ``lever_m: 1.0`` when it has none (only the product m l matters to the plant). A value
    below 0 whose interval contains 0, or within the method's resolution of 0, is written as
    0 (the schema needs >= 0); one that is significantly negative is refused: the model does
    not fit that link.
    """
    from dedc_hil.config import ConfigError

    links = []
    for f in result.links:
        phys = f.physical() if f.problem is None else None
        if phys is None:
            why = f.problem or f"link {f.link}: no K given (--K) for J, B, c and m g l"
            raise ConfigError(f"--out: {why}")
        values = {}
        negligible = f.K * f.resolution / f.theta[0]  # in N·m (s/rad) as B, c and m g l
        for i, name in enumerate(("J", "B", "coulomb_Nm", "mgl_Nm")):
            v, (lo, hi) = phys[name], phys["ci95"][name]
            if v < 0 and (hi >= 0 or (i and -v <= negligible[i])):
                v = 0.0
            elif v < 0 or (name == "J" and v <= 0):
                raise ConfigError(
                    f"--out: link {f.link}: {name} = {v:.4g} is negative beyond its 95 % "
                    f"interval [{lo:.4g}, {hi:.4g}]: the model does not fit this link"
                )
            values[name] = v
        given = result.lever_m[f.link - 1] if result.lever_m is not None else 0.0
        lever = given if given > 0 else 1.0
        links.append(
            {
                "K": phys["K"],
                "J": float(f"{values['J']:.6g}"),
                "B": float(f"{values['B']:.6g}"),
                "coulomb_Nm": float(f"{values['coulomb_Nm']:.6g}"),
                "mass_kg": float(f"{values['mgl_Nm'] / (G_M_S2 * lever):.6g}"),
                "lever_m": lever,
            }
        )
    head = (
        "# identified by dedc-hil identify: J = K / (K/J), B, c, m g l = ratio * J;\n"
        "# mass_kg = m g l / (9.80665 lever_m). Add current_limit_A, q0_rad as the rig needs.\n"
    )
    return head + yaml.safe_dump(
        {"plant": {"links": links}}, sort_keys=False, default_flow_style=None
    )
