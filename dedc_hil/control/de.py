"""The disturbance estimator (Section III): extraction with G*, estimation with C(s).

Extraction ``theta_D = G* U' - y`` and estimation ``D_hat = C (theta_D - G* D_hat)`` hold two
copies of G*, each with a pole at s = 0: with D_hat != 0 both ramp without bound and only
their difference stays finite. Linearity folds them into one:

    D_hat = C (G* (U' - D_hat) - y)

so the single sub-model is driven by ``v = U'_applied - D_hat``, which the closed loop keeps
bounded. Feeding it the current actually applied (after the limit and the bus quantisation)
is also the anti-windup: with a matched model the estimation error becomes
``G2 D_in + D_out - G* D_hat`` whatever the limit did, so saturation is never read as a
disturbance and C's integrator does not wind up.

The law itself (estimate, then advance with the applied current) is written in `folded`.

Discretisation: G* by exact ZOH (strictly proper: its output at k depends on v up to k-1,
so there is no algebraic loop), C(s) by Tustin (biproper, with a direct feedthrough).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from dedc_hil.control.link import LinkParams, LinkZoh, link_zoh_bank, tustin_ss


@dataclass(frozen=True)
class DEParams:
    """A DE for N links sharing one C(s); G* may differ per link."""

    model_K: np.ndarray  # (N,) K* of G*
    model_J: np.ndarray  # (N,) J*
    model_zoh: LinkZoh  # G*'s exact ZOH, arrays (N,)
    c_a_t: np.ndarray  # (nc, nc) Tustin realisation of C, transposed for row-vector states
    c_b: np.ndarray  # (nc,)
    c_c: np.ndarray  # (nc,)
    c_d: float


class DEState(NamedTuple):
    """The DE's states as the paper names them (`ControllerState.de`; the law steps them in
    `folded`'s form)."""

    model_q: np.ndarray  # (N,) G* output: the position the desired model would have
    model_dq: np.ndarray  # (N,)
    c_x: np.ndarray  # (N, nc) state of C


def make_de(
    models: tuple[LinkParams, ...], c_num: np.ndarray, c_den: np.ndarray, period_s: float
) -> DEParams:
    c_a, c_b, c_c, c_d = _tustin(tuple(map(float, c_num)), tuple(map(float, c_den)), period_s)
    J = np.array([m.J for m in models])
    B = np.array([m.B for m in models])
    return DEParams(
        model_K=np.array([m.K for m in models]),
        model_J=J,
        model_zoh=link_zoh_bank(J, B, period_s),
        c_a_t=np.ascontiguousarray(c_a.T),
        c_b=c_b,
        c_c=c_c,
        c_d=c_d,
    )


@functools.lru_cache(maxsize=64)
def _tustin(num: tuple[float, ...], den: tuple[float, ...], period_s: float):
    # one C(s) for thousands of a sweep's members; the arrays are only read
    return tustin_ss(np.array(num), np.array(den), period_s)
