"""Theorem 1 (i)-(iii) and Remark 4.1, checked for any C(s) on a plant G = G1 G2.

With C = Nc/Dc and G = B/A the loop polynomial is ``char = Dc A + Nc B`` and

    Q = C/(1 + G C) = Nc A / char,     1 - Q G = A Dc / char      (eqs. 10-12, 14)

both taken with their common roots cancelled. For the stability margin sigma (desirable:
Re s < -sigma):

- (i)   Q is stable: its poles are desirable (the zeros of E~, eq. 13);
- (ii)  the undesirable poles of G are zeros of Q (PAPER.md: "A_u" in the text means these);
- (iii) the undesirable poles of G2 are zeros of 1 - Q G (eq. 11 stays stable);
- Remark 4.1: no zero of C sits on an undesirable pole of G and no pole of C on an
  undesirable zero of G (roots coincide within COINCIDE_REL_TOL, relative).

The design meets them by construction; the checks compute them again from C alone, so they
also judge a C from elsewhere (eq. 29 on a plant it was not made for).

Pure: numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dedc_hil.control.design.plants import Plant
from dedc_hil.control.design.polynomials import (
    COINCIDE_REL_TOL,
    coincide,
    degree,
    divides,
    fmt_list,
    from_roots,
    is_desirable,
    reduce,
    region_text,
    roots,
    split,
    strip_zeros,
)


@dataclass(frozen=True)
class Check:
    name: str
    passed: bool
    detail: str


def loop_polynomial(plant: Plant, c_num: np.ndarray, c_den: np.ndarray) -> np.ndarray:
    g = plant.g
    return np.polyadd(np.polymul(c_den, g.den), np.polymul(c_num, g.num))


def theorem1_checks(
    plant: Plant, c_num: np.ndarray, c_den: np.ndarray, sigma: float
) -> tuple[Check, ...]:
    """Theorem 1 (i), (ii), (iii), C proper and Remark 4.1, in that order."""
    g = plant.g
    char = loop_polynomial(plant, c_num, c_den)
    q_num, q_den = reduce(np.polymul(c_num, g.den), char)
    s_num, _ = reduce(np.polymul(g.den, c_den), char)
    region = region_text(sigma)

    bad_q = [p for p in roots(q_den) if not is_desirable(p, sigma)]
    check_i = Check(
        "Theorem 1 (i)",
        not bad_q,
        f"Q(s) = C/(1 + G C) has its poles in the desirable region {region}"
        if not bad_q
        else f"Q(s) has poles {fmt_list(bad_q)} outside the desirable region {region}",
    )
    _, g_bad = split(g.den, sigma)
    missing_q = _not_zeros(g_bad, q_num)
    check_ii = Check(
        "Theorem 1 (ii)",
        not missing_q,
        f"undesirable poles of G ({fmt_list(g_bad) or 'none'}) are zeros of Q(s)"
        if not missing_q
        else f"undesirable poles {fmt_list(missing_q)} of G are not zeros of Q(s)",
    )
    _, g2_bad = split(plant.g2.den, sigma)
    missing_s = _not_zeros(g2_bad, s_num)
    check_iii = Check(
        "Theorem 1 (iii)",
        not missing_s,
        f"undesirable poles of G2 ({fmt_list(g2_bad) or 'none'}) are zeros of 1 - Q(s)G(s)"
        if not missing_s
        else f"undesirable poles {fmt_list(missing_s)} of G2 are not zeros of 1 - Q(s)G(s)",
    )
    n_num, n_den = degree(strip_zeros(c_num)), degree(strip_zeros(c_den))
    check_proper = Check("C(s) proper", n_num <= n_den, f"deg num = {n_num}, deg den = {n_den}")
    return check_i, check_ii, check_iii, check_proper, remark_4_1_check(plant, c_num, c_den, sigma)


def remark_4_1_check(plant: Plant, c_num: np.ndarray, c_den: np.ndarray, sigma: float) -> Check:
    g = plant.g
    _, g_bad_poles = split(g.den, sigma)
    _, g_bad_zeros = split(g.num, sigma)
    hidden = [z for z in roots(c_num) for p in g_bad_poles if coincide(z, p)] + [
        p for p in roots(c_den) for z in g_bad_zeros if coincide(z, p)
    ]
    return Check(
        "Remark 4.1",
        not hidden,
        "no undesirable pole-zero cancellation between C and G "
        f"(roots coincide within {COINCIDE_REL_TOL:g} relative)"
        if not hidden
        else f"undesirable pole-zero cancellation between C and G at s = {fmt_list(hidden)}",
    )


def _not_zeros(required: np.ndarray, poly: np.ndarray) -> list[complex]:
    """The required roots (multiplicity counted) that ``poly`` does not have."""
    if divides(from_roots(required), poly):
        return []
    return [r for r in required if not divides(from_roots([r]), poly)] or list(required)
