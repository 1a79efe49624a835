"""Plants for the DE design: G = G1 G2 as rational functions (paper eq. 13).

``Rational`` is one transfer function num/den, highest power first. The link family of
eq. (28) and a loaded link linearised at an operating point are two ways to build one.

Pure: numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dedc_hil.control.design.polynomials import (
    DesignError,
    as_poly,
    coincide,
    degree,
    fmt,
    frozen,
    roots,
)
from dedc_hil.control.link import G_M_S2


@dataclass(frozen=True, eq=False)
class Rational:
    """num(s)/den(s), highest power first."""

    num: np.ndarray
    den: np.ndarray

    @classmethod
    def of(cls, num, den, what: str) -> Rational:
        n, d = as_poly(num, f"{what} numerator"), as_poly(den, f"{what} denominator")
        return cls(frozen(n), frozen(d))

    def __mul__(self, other: Rational) -> Rational:
        num, den = np.polymul(self.num, other.num), np.polymul(self.den, other.den)
        return Rational(frozen(num), frozen(den))

    def at(self, s: complex) -> complex:
        return complex(np.polyval(self.num, s) / np.polyval(self.den, s))

    def same_as(self, other: Rational) -> bool:
        """Equal as functions (cross-multiplied coefficients agree to rounding)."""
        a, b = np.polymul(self.num, other.den), np.polymul(other.num, self.den)
        n = max(len(a), len(b))
        a, b = np.pad(a, (n - len(a), 0)), np.pad(b, (n - len(b), 0))
        return bool(np.max(np.abs(a - b)) <= 1e-12 * max(np.max(np.abs(a)), np.max(np.abs(b))))


@dataclass(frozen=True, eq=False)
class Plant:
    """G = G1 G2: G1 = B_1/A_1 (e.g. the torque constant), G2 = B_2/A_2 (the mechanics).

    G2 matters on its own in eq. (11): an input disturbance enters before G2.
    """

    g1: Rational
    g2: Rational

    @property
    def g(self) -> Rational:
        return self.g1 * self.g2

    def check(self, what: str) -> None:
        g = self.g
        if degree(g.num) > degree(g.den):
            raise DesignError(f"{what}: G(s) = G1 G2 must be proper (deg num <= deg den)")
        for z in roots(g.num):
            for p in roots(g.den):
                if coincide(z, p):
                    raise DesignError(
                        f"{what}: G1 G2 has a common pole and zero at s = {fmt(p)} "
                        "(a hidden mode; write G without it)"
                    )


def link_model(k_nm_per_a: float, j_kgm2: float, b_nms_per_rad: float) -> tuple[np.ndarray, ...]:
    """G* = K / (s (J s + B)) as (num, den), highest power first."""
    _check_link(k_nm_per_a, j_kgm2, b_nms_per_rad, "model")
    return np.array([float(k_nm_per_a)]), np.array([float(j_kgm2), float(b_nms_per_rad), 0.0])


def link_plant(
    k_nm_per_a: float, j_kgm2: float, b_nms_per_rad: float, what: str = "plant"
) -> Plant:
    """Eq. (28): G1 = K, G2 = 1 / (s (J s + B)). ``what`` names it in an error: the plant G
    or a desired model G*."""
    return linearised_link(k_nm_per_a, j_kgm2, b_nms_per_rad, 0.0, 0.0, 0.0, what)


def linearised_link(
    k_nm_per_a: float,
    j_kgm2: float,
    b_nms_per_rad: float,
    mass_kg: float,
    lever_m: float,
    q0_rad: float,
    what: str = "plant",
) -> Plant:
    """J q'' + B q' + m g l cos q = K u linearised at q0: G2 = 1/(J s^2 + B s - m g l sin q0).

    Above the horizontal (0 < q0 < pi) the load is an inverted pendulum: one pole in the
    right half plane.
    """
    _check_link(k_nm_per_a, j_kgm2, b_nms_per_rad, what)
    for name, value in (("mass", mass_kg), ("lever", lever_m), ("q0", q0_rad)):
        if not np.isfinite(value):
            raise DesignError(f"{what}: {name} must be a finite number, got {value}")
    stiffness = -mass_kg * G_M_S2 * lever_m * np.sin(q0_rad)
    g1 = Rational(frozen([float(k_nm_per_a)]), frozen([1.0]))
    g2 = Rational(frozen([1.0]), frozen([float(j_kgm2), float(b_nms_per_rad), float(stiffness)]))
    return Plant(g1, g2)


def _check_link(k_nm_per_a: float, j_kgm2: float, b_nms_per_rad: float, what: str) -> None:
    for name, value in (("K", k_nm_per_a), ("J", j_kgm2), ("B", b_nms_per_rad)):
        if not np.isfinite(value):
            raise DesignError(f"{what}: {name} must be a finite number, got {value}")
    if k_nm_per_a == 0:
        raise DesignError(f"{what}: K must not be 0 (the link would not respond to current)")
    if j_kgm2 <= 0:
        raise DesignError(f"{what}: J must be > 0, got {j_kgm2}")
    if b_nms_per_rad < 0:
        raise DesignError(f"{what}: B must be >= 0, got {b_nms_per_rad}")
