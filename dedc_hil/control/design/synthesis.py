"""DE controller design by affine parameterisation (PAPER.md Section IV, eqs. 13-21, Theorem 1).

The compensated loop of the disturbance estimator is ``1 + C(s) G(s)`` with the real plant
``G = G1 G2 = B/A`` (A monic); the desired model G* only enters the shaping (eqs. 9, 23).
For a stability margin sigma every root is desirable (Re s < -sigma) or undesirable. The
designer names

- ``cancel``: desirable poles (and zeros) of G that C cancels; ``cancel_desirable`` takes
  every desirable pole, the paper's A_d in eq. (21),
- A_c(s), the fixed factor of the controller denominator (an integrator is the root 0),
- the wanted closed-loop poles, i.e. the monic polynomial E(s) (desirable, Theorem 1 (i)).

Write ``A = A_s A'`` (A_s = cancelled poles) and ``B = B_s B'`` (B_s = cancelled zeros). The
controller is ``C = A_s P / (B_s A_c L)`` and the loop polynomial becomes

    Dc A + Nc B = A_s B_s [ A' A_c L + B' P ],

so the design is the Diophantine equation (paper eq. 20, with the paper's A_d = A_s and
A_u = A')

    A' A_c L + B' P = E,

and C is eq. (21). Undesirable poles and zeros of G stay in A' and B': they are never
cancelled, which is Theorem 1 (ii)-(iii) and Remark 4.1. Degree rules (n_x = degree of x,
n = deg A):

- ``n_P = n_A - 1`` with ``A = A' A_c``: the minimal-degree solution;
- ``n_L = n_E - n_A``;
- C proper needs ``n_E >= n_A + n - 1 - n_Bs`` wanted poles; more give a strictly proper C.

For the Table I link (G = 51.8 / (s (s + 2))), cancelling s = -2 with an integrator gives
n_A = 2, n_E >= 3, n_P = 1, n_L = 1 and reproduces eq. (29):
C = (144 s^2 + 306 s + 36) / (s^2 + 150 s).

Pure: numpy/scipy only, no I/O, nothing else of the project.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from dedc_hil.control.design.diophantine import solve_diophantine
from dedc_hil.control.design.discrete import (
    DiscreteCheck,
    SlowestStableRate,
    discrete_check,
    loop_with_pd_check,
    slowest_stable_rate,
)
from dedc_hil.control.design.plants import Plant, Rational, link_plant
from dedc_hil.control.design.polynomials import (
    MATCH_REL_TOL,
    DesignError,
    as_poly,
    as_roots,
    common_roots,
    degree,
    fmt,
    fmt_list,
    from_roots,
    frozen,
    is_desirable,
    nearest,
    quotient,
    region_text,
    roots,
    same_poly,
    trim_leading,
)
from dedc_hil.control.design.sensitivities import (
    Margins,
    Response,
    loop_margins,
    responses,
    shaping_error,
)
from dedc_hil.control.design.theorem1 import Check, loop_polynomial, theorem1_checks

# Table I of the paper and the characteristic polynomial that eq. (29) places.
TABLE_I_K_NM_PER_A = 0.0259
TABLE_I_J_KGM2 = 0.0005
TABLE_I_B_NMS_PER_RAD = 0.001
PAPER_EQ29_CHAR_POLY = (1.0, 150.0, 7459.2, 932.4)
PAPER_EQ29_POLES_ROUNDED = (-0.1253, -74.94 + 42.72j, -74.94 - 42.72j)
PAPER_EQ29_CANCEL = (-2.0,)


@dataclass(frozen=True, eq=False)
class DEDesign:
    """The designed C(s) with everything needed to check it. Polynomials highest power first."""

    plant: Plant
    model: Rational  # G*, the desired model (the plant itself when matched)
    margin_sigma: float
    plant_num: np.ndarray  # G = B/A with A monic
    plant_den: np.ndarray
    cancelled_poles: np.ndarray
    cancelled_zeros: np.ndarray
    a_c: np.ndarray
    wanted_poles: np.ndarray
    e_poly: np.ndarray
    l_poly: np.ndarray
    p_poly: np.ndarray
    num: np.ndarray
    den: np.ndarray
    q_num: np.ndarray
    q_den: np.ndarray
    closed_loop_poles: np.ndarray
    checks: tuple[Check, ...]
    sensitivities: dict[str, Response]
    margins: Margins
    shaping_error: Response | None  # eq. (23); None when G = G*

    @property
    def fixed_roots(self) -> np.ndarray:
        return frozen(roots(self.a_c))

    def check(self, name: str) -> bool:
        return next(c.passed for c in self.checks if c.name == name)

    def discrete(self, rate_hz: float) -> DiscreteCheck:
        return discrete_check(self.num, self.den, self.plant_num, self.plant_den, rate_hz)

    def is_stable_at(self, rate_hz: float) -> bool:
        return self.discrete(rate_hz).stable

    def with_pd(self, kp: float, kd: float, rate_hz: float) -> DiscreteCheck:
        """The loop the run closes at ``rate_hz``: the PD (kp A/rad, kd A s/rad) with this
        DE inside it (`loop_with_pd_check`)."""
        return loop_with_pd_check(
            self.num, self.den, self.plant_num, self.plant_den,
            self.model.num, self.model.den, kp, kd, rate_hz,
        )  # fmt: skip

    def slowest_with_pd(self, kp: float, kd: float, high_hz: float, low_hz: float = 1.0):
        return slowest_stable_rate(lambda f: self.with_pd(kp, kd, f).stable, high_hz, low_hz)

    def slowest_stable_rate(
        self,
        high_hz: float,
        low_hz: float = 1.0,
        grid_points: int = 200,
        rel_tol: float = 1e-3,
    ) -> SlowestStableRate:
        return slowest_stable_rate(self.is_stable_at, high_hz, low_hz, grid_points, rel_tol)

    def zpk(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Zeros, poles and gain of C(s)."""
        return roots(self.num), roots(self.den), float(self.num[0] / self.den[0])


# ---------------------------------------------------------------------------------------------
# public entry points


def design_link_de(
    k_nm_per_a: float,
    j_kgm2: float,
    b_nms_per_rad: float,
    *,
    cancel: Iterable[complex] = (),
    integrator: bool = False,
    poles: Sequence[complex] | None = None,
    char_poly: Sequence[float] | None = None,
) -> DEDesign:
    """Design C(s) for the link G = K / (s (J s + B)) (paper eq. 28), matched model."""
    fixed = (0.0,) if integrator else ()
    return design_de(
        link_plant(k_nm_per_a, j_kgm2, b_nms_per_rad),
        cancel=cancel,
        fixed_roots=fixed,
        poles=poles,
        char_poly=char_poly,
    )


def paper_eq29_design() -> DEDesign:
    """The paper's case: Table I link, cancel s = -2, integrator, eq. (29)'s closed-loop poles."""
    return design_link_de(
        TABLE_I_K_NM_PER_A,
        TABLE_I_J_KGM2,
        TABLE_I_B_NMS_PER_RAD,
        cancel=PAPER_EQ29_CANCEL,
        integrator=True,
        char_poly=PAPER_EQ29_CHAR_POLY,
    )


def design_de_controller(
    plant_num: Sequence[float], plant_den: Sequence[float], **kwargs
) -> DEDesign:
    """design_de for G given as one num/den (G1 = 1, G2 = G)."""
    g2 = Rational.of(plant_num, plant_den, "G")
    return design_de(Plant(Rational.of([1.0], [1.0], "G1"), g2), **kwargs)


def design_de(
    plant: Plant,
    *,
    model: Rational | None = None,
    cancel: Iterable[complex] = (),
    cancel_desirable: bool = False,
    fixed_roots: Iterable[complex] = (),
    a_c: Sequence[float] | None = None,
    poles: Sequence[complex] | None = None,
    char_poly: Sequence[float] | None = None,
    margin_sigma: float = 0.0,
) -> DEDesign:
    """Solve eqs. (19)-(21) for C(s); raise DesignError naming every failed condition.

    Give the wanted closed-loop poles either as ``poles`` (conjugate pairs complete) or as
    ``char_poly`` (E(s), highest power first; normalised to monic). They exclude the cancelled
    factors, which stay closed-loop poles of 1 + C G as well. A_c is ``fixed_roots`` times
    ``a_c`` (a polynomial); both empty: A_c = 1.
    """
    if not (np.isfinite(margin_sigma) and margin_sigma >= 0):
        raise DesignError(f"margin: sigma must be a number >= 0, got {margin_sigma}")
    sigma = float(margin_sigma)
    plant.check("plant")
    model = plant.g if model is None else model
    bp, ap = _monic(plant.g)
    problems: list[str] = []

    e_poly, wanted = _wanted_polynomial(poles, char_poly)
    bad = [p for p in wanted if not is_desirable(p, sigma)]
    if bad:
        problems.append(
            f"Theorem 1 (i): E(s) must have its zeros in the desirable region {region_text(sigma)}"
            f" (Q(s) stable), but the wanted pole(s) {fmt_list(bad)} are not"
        )
    requested = as_roots(cancel, "cancel")
    if cancel_desirable:
        # every desirable pole the request does not name already (the paper's A_d)
        pool = [p for p in roots(ap) if is_desirable(p, sigma)]
        for r in requested:
            i = nearest(r, pool, MATCH_REL_TOL)
            if i is not None:
                pool.pop(i)
        requested = np.concatenate([requested, np.array(pool, dtype=complex)])
    cancelled_poles, cancelled_zeros = _split_cancellations(
        requested, roots(ap), roots(bp), sigma, problems
    )
    fixed = from_roots(as_roots(fixed_roots, "fixed factor A_c"))
    extra = np.array([1.0]) if a_c is None else as_poly(a_c, "A_c")
    a_c_poly = np.polymul(fixed, extra / extra[0])

    if problems:  # the degree count below depends on what is cancelled: report these first
        raise DesignError(*problems)
    a_s, b_s = from_roots(cancelled_poles), from_roots(cancelled_zeros)
    a_rest = quotient(ap, a_s)
    b_rest = quotient(bp, b_s)
    if a_rest is None or b_rest is None:
        raise DesignError("internal: a cancelled factor does not divide G")
    a_poly = np.polymul(a_rest, a_c_poly)
    if degree(a_poly) == 0:
        problems.append(
            "nothing to place: A_c(s) A(s)/A_s(s) is constant, so C(s) would be 0; "
            "cancel fewer poles or add a fixed factor (e.g. an integrator)"
        )
    else:
        _require_enough_poles(degree(e_poly), a_poly, ap, b_s, a_s, a_c_poly, problems)
    if problems:
        raise DesignError(*problems)
    _require_coprime(a_poly, b_rest, sigma)

    l_poly, p_poly = solve_diophantine(a_poly, b_rest, e_poly)
    num = trim_leading(np.polymul(a_s, p_poly))
    den = trim_leading(np.polymul(np.polymul(b_s, a_c_poly), l_poly))
    if degree(num) > degree(den) or abs(l_poly[0]) <= 1e-12 * np.max(np.abs(l_poly)):
        raise DesignError(
            "improper controller: the leading coefficient of L(s) vanishes "
            f"(deg num C = {degree(num)}, deg den C = {degree(den)}); ask for one more pole"
        )
    norm = den[0]
    num, den = num / norm, den / norm
    char = loop_polynomial(plant, num, den)
    checks = theorem1_checks(plant, num, den, sigma) + (
        Check(
            "closed-loop poles",
            _same_char(char, np.polymul(np.polymul(a_s, b_s), e_poly)),
            "1 + C G has the wanted poles plus the cancelled factors",
        ),
    )
    failed = [c for c in checks if not c.passed]
    if failed:
        raise DesignError(*(f"{c.name}: {c.detail}" for c in failed))

    return DEDesign(
        plant=plant,
        model=model,
        margin_sigma=sigma,
        plant_num=frozen(bp),
        plant_den=frozen(ap),
        cancelled_poles=frozen(cancelled_poles),
        cancelled_zeros=frozen(cancelled_zeros),
        a_c=frozen(a_c_poly),
        wanted_poles=frozen(wanted),
        e_poly=frozen(e_poly),
        l_poly=frozen(l_poly / norm),
        p_poly=frozen(p_poly / norm),
        num=frozen(num),
        den=frozen(den),
        q_num=frozen(trim_leading(np.polymul(ap, p_poly / norm))),
        q_den=frozen(np.polymul(b_s, e_poly)),
        closed_loop_poles=frozen(roots(char)),
        checks=checks,
        sensitivities=responses(plant, model, num, den),
        margins=loop_margins(num, den, plant.g),
        shaping_error=shaping_error(plant, model, num, den),
    )


# ---------------------------------------------------------------------------------------------
# request validation (each problem a line naming the condition)


def _monic(g: Rational) -> tuple[np.ndarray, np.ndarray]:
    lead = g.den[0]
    return g.num / lead, g.den / lead


def _wanted_polynomial(poles, char_poly) -> tuple[np.ndarray, np.ndarray]:
    if (poles is None) == (char_poly is None):
        raise DesignError("give the wanted closed-loop poles either as poles or as char_poly")
    if char_poly is not None:
        e_poly = as_poly(char_poly, "char_poly")
        if len(e_poly) < 2:
            raise DesignError("char_poly: E(s) must have degree >= 1")
        e_poly = e_poly / e_poly[0]
        return e_poly, roots(e_poly)
    wanted = as_roots(poles, "poles")
    if wanted.size == 0:
        raise DesignError("poles: give at least one wanted closed-loop pole")
    return from_roots(wanted), wanted


def _split_cancellations(cancel, plant_poles, plant_zeros, sigma, problems):
    """Match each requested root to a plant pole or zero (multiplicity counted)."""
    free_poles, free_zeros = list(plant_poles), list(plant_zeros)
    taken_poles: list[complex] = []
    taken_zeros: list[complex] = []
    for root in cancel:
        i = nearest(root, free_poles, MATCH_REL_TOL)
        if i is not None:
            pole = free_poles.pop(i)
            if is_desirable(pole, sigma):
                taken_poles.append(pole)
            else:
                problems.append(
                    f"Theorem 1 (ii)/(iii): cannot cancel the pole of G(s) at s = {fmt(pole)}: "
                    f"it is undesirable (not {region_text(sigma)}), so it must stay a zero of Q(s) "
                    "and of 1 - Q(s)G(s) (unstable pole-zero cancellation, Remark 4.1)"
                )
            continue
        i = nearest(root, free_zeros, MATCH_REL_TOL)
        if i is not None:
            zero = free_zeros.pop(i)
            if is_desirable(zero, sigma):
                taken_zeros.append(zero)
            else:
                problems.append(
                    f"Theorem 1 (i): cannot cancel the zero of G(s) at s = {fmt(zero)}: it is "
                    f"undesirable (not {region_text(sigma)}) and would become a pole of Q(s) "
                    "(unstable pole-zero cancellation, Remark 4.1)"
                )
            continue
        problems.append(
            f"Theorem 1 (ii): s = {fmt(root)} is not a factor of G(s) left to cancel "
            f"(poles: {fmt_list(plant_poles) or 'none'};"
            f" zeros: {fmt_list(plant_zeros) or 'none'})"
        )
    return np.array(taken_poles, dtype=complex), np.array(taken_zeros, dtype=complex)


def _require_enough_poles(n_e, a_poly, ap, b_s, a_s, a_c, problems) -> None:
    n_a, n_ap, n_bs = degree(a_poly), degree(ap), degree(b_s)
    needed = n_a + n_ap - 1 - n_bs
    if n_e < needed:
        problems.append(
            f"improper controller: with deg A = {n_ap}, {degree(a_s)} cancelled pole(s), "
            f"{n_bs} cancelled zero(s) and deg A_c = {degree(a_c)}, C(s) is proper only with "
            f"at least {needed} wanted closed-loop poles (got {n_e})"
        )


def _require_coprime(a_poly: np.ndarray, b_poly: np.ndarray, sigma: float) -> None:
    shared = common_roots(a_poly, b_poly)
    if shared.size:
        root = shared[0]
        why = (
            "a pole of C on an undesirable zero of G (Remark 4.1)"
            if not is_desirable(root, sigma)
            else "C would cancel that zero through A_c"
        )
        raise DesignError(
            f"Diophantine (20): A_c(s) A'(s) and the numerator of G(s) share the root "
            f"s = {fmt(root)}, {why}; no unique controller (move that root out of A_c)"
        )


def _same_char(char: np.ndarray, expected: np.ndarray) -> bool:
    return same_poly(char / char[0], expected / expected[0])
