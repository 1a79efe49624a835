"""Plant physics of the emulated links, shared by the emulator and offline ``simulate``.

Per link ``J q'' + B q' = K i - D_in - tau_load - tau_coulomb``, vectorised over N links and
integrated by exact ZOH over each period: the drive holds the commanded current, and the
schedule holds D_in, over ``[t_k, t_k+1)``. The gravity load ``m g l cos q`` and Coulomb
friction are evaluated at ``t_k`` and held too (exact for the linear part; first order in the
period for these two state-dependent torques). An optional first-order current loop
``tau_i di/dt = i_cmd - i`` is folded into the same exact discretisation.

Pure functions of (params, state, inputs): the emulator and the simulator cannot drift apart.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import linalg

from dedc_hil.config import PlantLink
from dedc_hil.control.link import G_M_S2, LinkZoh, link_zoh_bank, zoh_step


@dataclass(frozen=True)
class PlantModel:
    """Discretised physics of N links at one period; every array has shape (N,)."""

    period_s: float
    K: np.ndarray
    J: np.ndarray
    B: np.ndarray
    mass_kg: np.ndarray
    lever_m: np.ndarray
    coulomb_Nm: np.ndarray
    current_limit_A: np.ndarray  # inf where the drive has none
    zoh: LinkZoh  # the link with the current held (ideal current loop)
    # First-order current loop: the current's deviation from the command decays by ``decay``
    # over a period and moves q and dq by ``lag_q``, ``lag_v`` per ampere of deviation.
    # All three are 0.0 for an ideal loop, so that case is the plain ZOH bit for bit.
    decay: np.ndarray
    lag_q: np.ndarray
    lag_v: np.ndarray
    # Which terms `step` has to compute at all, decided once: a test of an array is a numpy
    # call (3 µs on the CI machine), and most banks have no limit, load, friction or lag.
    limited: bool = field(init=False)
    loaded: bool = field(init=False)
    sticky: bool = field(init=False)
    lagging: bool = field(init=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__  # frozen: the flags are derived, never passed
        set_(self, "limited", bool(np.isfinite(self.current_limit_A).any()))
        set_(self, "loaded", bool(self.mass_kg.any()))
        set_(self, "sticky", bool(self.coulomb_Nm.any()))
        set_(self, "lagging", bool((self.decay > 0).any()))

    @property
    def n_links(self) -> int:
        return self.K.shape[0]


@dataclass(frozen=True)
class PlantState:
    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    i_A: np.ndarray  # current actually flowing (after the limit and the current loop)


def _current_lag(link: PlantLink, period_s: float) -> tuple[float, float, float]:
    """Exact effect of a decaying current deviation, from one matrix exponential."""
    if link.current_tau_s <= 0:
        return 0.0, 0.0, 0.0
    a = np.zeros((3, 3))
    a[0, 1] = 1.0
    a[1, 1] = -link.B / link.J
    a[1, 2] = link.K / link.J
    a[2, 2] = -1.0 / link.current_tau_s
    e = linalg.expm(a * period_s)
    return float(e[2, 2]), float(e[0, 2]), float(e[1, 2])


def make_plant(links: Sequence[PlantLink], period_s: float) -> PlantModel:
    def arr(name: str) -> np.ndarray:
        return np.array([getattr(link, name) for link in links], dtype=np.float64)

    limits = [np.inf if link.current_limit_A is None else link.current_limit_A for link in links]
    lags = np.array([_current_lag(link, period_s) for link in links])
    return PlantModel(
        period_s=period_s,
        K=arr("K"),
        J=arr("J"),
        B=arr("B"),
        mass_kg=arr("mass_kg"),
        lever_m=arr("lever_m"),
        coulomb_Nm=arr("coulomb_Nm"),
        current_limit_A=np.array(limits, dtype=np.float64),
        zoh=link_zoh_bank(arr("J"), arr("B"), period_s),
        decay=lags[:, 0],
        lag_q=lags[:, 1],
        lag_v=lags[:, 2],
    )


def initial_state(links: Sequence[PlantLink]) -> PlantState:
    n = len(links)
    return PlantState(
        q_rad=np.array([link.q0_rad for link in links], dtype=np.float64),
        dq_rad_s=np.zeros(n),
        i_A=np.zeros(n),
    )


def load_torque_Nm(model: PlantModel, q_rad: np.ndarray, extra_mass_kg: np.ndarray) -> np.ndarray:
    """Gravity torque of a mass at the lever tip; q = 0 is the lever horizontal."""
    return (model.mass_kg + extra_mass_kg) * G_M_S2 * model.lever_m * np.cos(q_rad)


def step(
    model: PlantModel,
    state: PlantState,
    i_cmd_A: np.ndarray,
    d_in_Nm: np.ndarray,
    extra_mass_kg: np.ndarray | None = None,
) -> PlantState:
    """Advance one period holding ``i_cmd_A`` and ``d_in_Nm``.

    The terms a bank does not have (no limit, load, friction or current lag: `PlantModel`'s
    flags) are skipped, with the same bits as computing them: a clip to +-inf, a zero load and
    a zero lag change nothing but -0.0 to 0.0, and the ``+ 0.0`` below keeps that too
    (tests/unit/test_plant_step.py holds it to the full expression)."""
    i_cmd = np.asarray(i_cmd_A, dtype=np.float64)
    if model.limited:
        i_cmd = np.clip(i_cmd, -model.current_limit_A, model.current_limit_A)
    tau_ext = -np.asarray(d_in_Nm, dtype=np.float64)
    extra_load = extra_mass_kg is not None and extra_mass_kg.any()
    if model.loaded or extra_load:
        extra = np.zeros(model.n_links) if extra_mass_kg is None else extra_mass_kg
        tau_ext = tau_ext - load_torque_Nm(model, state.q_rad, extra)
    # Deviation of the current from the command at t_k; an ideal loop has none to carry.
    if model.lagging:
        dev_A = np.where(model.decay > 0, state.i_A - i_cmd, 0.0)
        i_now = i_cmd + dev_A
    else:
        dev_A, i_now = None, i_cmd + 0.0
    if model.sticky:
        tau_ext = tau_ext - _coulomb(model, state, i_now, tau_ext)
    accel = (model.K * i_cmd + tau_ext) / model.J
    q, dq = zoh_step(model.zoh, state.q_rad, state.dq_rad_s, accel)
    if dev_A is None:  # q + lag_q * 0.0: the sum's +0.0 is all that is left of the lag
        return PlantState(q_rad=q + 0.0, dq_rad_s=dq + 0.0, i_A=i_now)
    q = q + model.lag_q * dev_A
    dq = dq + model.lag_v * dev_A
    return PlantState(q_rad=q, dq_rad_s=dq, i_A=i_cmd + dev_A * model.decay)


def _coulomb(
    model: PlantModel, state: PlantState, i_now: np.ndarray, tau_ext: np.ndarray
) -> np.ndarray:
    """Coulomb friction held over the period; a link at rest sticks while it can.

    At rest (|dq| below one period's worth of the friction deceleration) the friction
    balances the driving torque up to its level, so the link does not chatter about zero.
    """
    drive = model.K * i_now + tau_ext
    at_rest = np.abs(state.dq_rad_s) * model.J < model.coulomb_Nm * model.period_s
    sticking = np.clip(drive, -model.coulomb_Nm, model.coulomb_Nm)
    sliding = model.coulomb_Nm * np.sign(state.dq_rad_s)
    return np.where(at_rest, sticking, sliding)


def with_state(state: PlantState, **changes: np.ndarray) -> PlantState:
    return replace(state, **changes)
