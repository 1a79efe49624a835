"""The DC-motor link model of the paper (eq. 28) and its discretisations.

Link: ``J q'' + B q' = K i - tau`` with ``G1 = K`` and ``G2 = 1/(s (J s + B))``.
Models are discretised by exact zero-order hold (the drive holds a current over a period);
controllers such as C(s) of eq. (29) by Tustin.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy import linalg

# Standard gravity (m/s^2): the one value the plant's m g l cos q, the design's linearisation
# and the identification's m g l all use.
G_M_S2 = 9.80665


@dataclass(frozen=True)
class LinkParams:
    """One link: torque constant K (N·m/A), inertia J (kg·m²), viscous friction B (N·m·s/rad)."""

    K: float
    J: float
    B: float

    def tf(self) -> tuple[np.ndarray, np.ndarray]:
        """G = G1 G2 = K / (J s² + B s), from current (A) to position (rad)."""
        return np.array([self.K]), np.array([self.J, self.B, 0.0])


@dataclass(frozen=True)
class LinkZoh:
    """Exact ZOH of links over one period, as coefficients (floats, or arrays over links).

    With constant acceleration input ``a`` (rad/s²) over the period:
    ``q+ = q + phi_qv dq + gam_q a`` and ``dq+ = phi_vv dq + gam_v a``.
    """

    phi_qv: float | np.ndarray
    phi_vv: float | np.ndarray
    gam_q: float | np.ndarray
    gam_v: float | np.ndarray


@functools.lru_cache(maxsize=4096)
def link_zoh(J: float, B: float, period_s: float) -> LinkZoh:
    """Exact ZOH coefficients of one link by the matrix exponential of the augmented system.

    expm handles B = 0 (a double integrator) without the 0/0 of the textbook closed form.
    Cached (a value of floats): a sweep's members share G* and many plant links.
    """
    aug = np.zeros((3, 3))
    aug[0, 1] = 1.0
    aug[1, 1] = -B / J
    aug[1, 2] = 1.0
    phi = linalg.expm(aug * period_s)
    return LinkZoh(
        phi_qv=float(phi[0, 1]),
        phi_vv=float(phi[1, 1]),
        gam_q=float(phi[0, 2]),
        gam_v=float(phi[1, 2]),
    )


def link_zoh_bank(J: np.ndarray, B: np.ndarray, period_s: float) -> LinkZoh:
    """``link_zoh`` for N links at once, coefficients as arrays of shape (N,)."""
    each = [link_zoh(float(j), float(b), period_s) for j, b in zip(J, B, strict=True)]
    return LinkZoh(
        *(np.array([getattr(z, f) for z in each]) for f in ("phi_qv", "phi_vv", "gam_q", "gam_v"))
    )


def zoh_step(
    z: LinkZoh, q: np.ndarray, dq: np.ndarray, accel: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One period of the link with acceleration ``accel`` held.

    The plant emulator and the DE's sub-model both step through this one expression, so a
    matched model with no disturbance leaves the DE's error exactly 0.0, not merely small.
    """
    return q + z.phi_qv * dq + z.gam_q * accel, z.phi_vv * dq + z.gam_v * accel


def tustin_ss(
    num: np.ndarray, den: np.ndarray, period_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Discretise a proper transfer function by Tustin; return (A, B, C, D) of a SISO realisation.

    B and C are returned as 1-D vectors so a step over N links is one matmul.

    This is scipy.signal's ``cont2discrete(tf2ss(num, den), period_s, "bilinear")``, operation
    for operation (tests/unit/test_link.py holds it to scipy's, bit for bit). Written out
    because importing scipy.signal takes seconds on a slow machine, and every start of the
    service and of the emulator paid for it: the DE's filters are all they need of it.
    """
    a, b, c, d = _tf2ss(num, den)
    alpha = 0.5
    ima = np.eye(a.shape[0]) - alpha * period_s * a
    ad = linalg.solve(ima, np.eye(a.shape[0]) + (1.0 - alpha) * period_s * a)
    bd = linalg.solve(ima, period_s * b)
    cd = linalg.solve(ima.transpose(), c.transpose()).transpose()
    dd = d + alpha * np.dot(c, bd)
    return ad, bd[:, 0], cd[0, :], float(dd[0, 0])


def _tf2ss(num, den) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """scipy.signal.tf2ss (controller canonical form) of a SISO proper transfer function."""
    den = np.asarray(den, float)
    nonzero = np.flatnonzero(den)
    if nonzero.size == 0:
        raise ValueError("Denominator must have at least one nonzero element.")
    den = den[nonzero[0] :]
    num = np.atleast_1d(np.asarray(num, float)) / den[0]
    den = den / den[0]
    # normalize(): leading numerator coefficients of at most 1e-14 go, at least one stays
    lead = 0
    while lead < num.size - 1 and abs(num[lead]) <= 1e-14:
        lead += 1
    num = num[lead:]
    n_den = len(den)
    if num.size > n_den:
        raise ValueError("Improper transfer function. `num` is longer than `den`.")
    num = np.hstack((np.zeros(n_den - num.size), num))[np.newaxis, :]
    d = np.atleast_2d(num[:, 0])
    if n_den == 1:
        return np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), d.reshape((1, 1))
    a = np.r_[-np.array([den[1:]]), np.eye(n_den - 2, n_den - 1)]
    b = np.eye(n_den - 1, 1)
    c = num[:, 1:] - np.outer(num[:, 0], den[1:])
    return a, b, c, d.reshape((c.shape[0], b.shape[1]))


def zoh_tf(num: np.ndarray, den: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH of a transfer function, as a discrete transfer function in z."""
    from scipy import signal  # the design's and the tests' (see tustin_ss)

    numd, dend, _ = signal.cont2discrete((num, den), period_s, method="zoh")
    return np.atleast_1d(np.squeeze(numd)), dend


def tustin_tf(num: np.ndarray, den: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Tustin discretisation of a transfer function, as a discrete transfer function in z."""
    from scipy import signal

    numd, dend, _ = signal.cont2discrete((num, den), period_s, method="bilinear")
    return np.atleast_1d(np.squeeze(numd)), dend
