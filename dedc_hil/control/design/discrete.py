"""The designed loop at a cycle rate: C by Tustin, the plant G by exact ZOH, poles of 1 + C G;
and the loop a run closes, with the PD around it (`loop_with_pd_check`).

Pure: numpy/scipy only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import signal

from dedc_hil.control.design.polynomials import DesignError, frozen, roots


@dataclass(frozen=True, eq=False)
class DiscreteCheck:
    """Closed loop 1 + C_d G_d at one cycle rate (C by Tustin, G by exact ZOH)."""

    rate_hz: float
    period_s: float
    c_num: np.ndarray
    c_den: np.ndarray
    plant_num: np.ndarray
    plant_den: np.ndarray
    poles: np.ndarray
    max_abs_z: float
    stable: bool


@dataclass(frozen=True)
class SlowestStableRate:
    """Lowest rate above which (up to ``high_hz``) the discrete loop is stable.

    ``rate_hz`` is None when the loop is unstable at ``high_hz`` itself. When every scanned
    rate is stable, ``rate_hz == low_hz`` and ``stable_at_low_bound`` is True (the true limit
    is lower). ``stable_islands_below`` flags stable rates found below the reported one:
    stability is not monotone in the rate.
    """

    rate_hz: float | None
    low_hz: float
    high_hz: float
    bracket_hz: tuple[float, float] | None
    stable_at_low_bound: bool
    stable_islands_below: bool


def discrete_check(
    c_num: np.ndarray,
    c_den: np.ndarray,
    plant_num: np.ndarray,
    plant_den: np.ndarray,
    rate_hz: float,
) -> DiscreteCheck:
    """Poles of 1 + C_d G_d, C_d by Tustin and G_d by exact ZOH at ``rate_hz``."""
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise DesignError(f"rate must be a positive number of Hz, got {rate_hz}")
    period_s = 1.0 / rate_hz
    cd_num, cd_den, _ = signal.cont2discrete((c_num, c_den), period_s, method="bilinear")
    gd_num, gd_den, _ = signal.cont2discrete((plant_num, plant_den), period_s, method="zoh")
    cd_num, gd_num = np.ravel(cd_num), np.ravel(gd_num)
    char = np.polyadd(np.polymul(cd_den, gd_den), np.polymul(cd_num, gd_num))
    poles = roots(char)
    max_abs_z = float(np.max(np.abs(poles))) if poles.size else 0.0
    return DiscreteCheck(
        rate_hz=float(rate_hz),
        period_s=period_s,
        c_num=frozen(cd_num),
        c_den=frozen(np.asarray(cd_den, dtype=float)),
        plant_num=frozen(gd_num),
        plant_den=frozen(np.asarray(gd_den, dtype=float)),
        poles=frozen(poles),
        max_abs_z=max_abs_z,
        stable=max_abs_z < 1.0,
    )


def loop_with_pd_check(
    c_num: np.ndarray,
    c_den: np.ndarray,
    plant_num: np.ndarray,
    plant_den: np.ndarray,
    model_num: np.ndarray,
    model_den: np.ndarray,
    kp: float,
    kd: float,
    rate_hz: float,
) -> DiscreteCheck:
    """Poles of the loop a run closes, the PD's with the DE inside it: u = (1 + C G*) P e
    - C y on y = G u, P = kp + kd (1 - 1/z) / T (the core's velocity by difference), so
    1 + G ((1 + C G*) P + C) = 0; G and G* by exact ZOH (the emulator's plant and the DE's
    model), C by Tustin. Where G = G* it factors into (1 + C G)(1 + G P) and the DE loop's
    check alone says nothing about the PD's; where G differs it does not factor at all."""
    check = discrete_check(c_num, c_den, plant_num, plant_den, rate_hz)
    period_s = check.period_s
    sd_num, sd_den, _ = signal.cont2discrete((model_num, model_den), period_s, method="zoh")
    sd_num = np.ravel(sd_num)
    pn, pd = np.array([kp + kd / period_s, -kd / period_s]), np.array([1.0, 0.0])
    cn, cd, gn, gd = check.c_num, check.c_den, check.plant_num, check.plant_den
    pm, pa = np.polymul, np.polyadd
    char = pa(
        pa(pm(pm(gd, cd), pm(sd_den, pd)), pm(gn, pm(pa(pm(cd, sd_den), pm(cn, sd_num)), pn))),
        pm(gn, pm(pm(cn, sd_den), pd)),
    )
    poles = roots(np.trim_zeros(char, "f"))
    max_abs_z = float(np.max(np.abs(poles))) if poles.size else 0.0
    return DiscreteCheck(
        rate_hz=check.rate_hz,
        period_s=period_s,
        c_num=check.c_num,
        c_den=check.c_den,
        plant_num=check.plant_num,
        plant_den=check.plant_den,
        poles=frozen(poles),
        max_abs_z=max_abs_z,
        stable=max_abs_z < 1.0,
    )


def slowest_stable_rate(
    is_stable_at: Callable[[float], bool],
    high_hz: float,
    low_hz: float = 1.0,
    grid_points: int = 200,
    rel_tol: float = 1e-3,
) -> SlowestStableRate:
    """Lowest rate r such that the loop is stable on the scanned grid from r up to ``high_hz``.

    Stability need not be monotone in the rate, so bisecting [low, high] directly could land
    on any transition. A log grid finds the highest unstable rate first; bisection then
    refines that last unstable -> stable transition to ``rel_tol`` (relative).
    """
    if not (np.isfinite(low_hz) and low_hz > 0 and np.isfinite(high_hz) and high_hz > low_hz):
        raise DesignError(f"rate scan needs 0 < low < high, got low={low_hz}, high={high_hz}")
    if grid_points < 2:
        raise DesignError(f"rate scan needs at least 2 grid points, got {grid_points}")
    if not is_stable_at(high_hz):
        return SlowestStableRate(None, low_hz, high_hz, None, False, False)
    grid = np.geomspace(low_hz, high_hz, grid_points)
    stable = np.array([is_stable_at(f) for f in grid[:-1]] + [True])
    unstable_idx = np.flatnonzero(~stable)
    if unstable_idx.size == 0:
        return SlowestStableRate(float(low_hz), low_hz, high_hz, None, True, False)
    last = int(unstable_idx[-1])
    lo_hz, hi_hz = float(grid[last]), float(grid[last + 1])
    while hi_hz / lo_hz - 1.0 > rel_tol:
        mid_hz = float(np.sqrt(lo_hz * hi_hz))
        if is_stable_at(mid_hz):
            hi_hz = mid_hz
        else:
            lo_hz = mid_hz
    return SlowestStableRate(
        rate_hz=hi_hz,
        low_hz=low_hz,
        high_hz=high_hz,
        bracket_hz=(lo_hz, hi_hz),
        stable_at_low_bound=False,
        stable_islands_below=bool(stable[:last].any()),
    )
