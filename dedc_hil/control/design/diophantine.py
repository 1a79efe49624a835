"""The Diophantine equation of the design (paper eqs. 19-20), solved as one Sylvester system.

    A(s) L(s) + B(s) P(s) = E(s)

with A = A' A_c (the plant poles C does not cancel, times the fixed factor), B = B' (the plant
zeros C does not cancel) and E the wanted closed-loop polynomial. The minimal-degree solution
has deg P = deg A - 1 (unique when A and B are coprime; any other adds a multiple of A to P)
and deg L = deg E - deg A.

Pure: numpy only.
"""

from __future__ import annotations

import numpy as np

from dedc_hil.control.design.polynomials import DesignError, degree

# Above this condition number (columns scaled to unit norm) A and B count as not coprime.
SYLVESTER_COND_MAX = 1e12


def solve_diophantine(
    a_poly: np.ndarray, b_poly: np.ndarray, e_poly: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(L, P) with A L + B P = E, deg P = deg A - 1, deg L = deg E - deg A.

    Unknowns are every coefficient of L and P; equations the coefficients of s^0 .. s^deg E,
    so the leading coefficient of L comes out of the system (1 when deg B P < deg E and A, E
    are monic; otherwise, for a biproper plant, whatever E needs).
    """
    n_a, n_b, n_e = degree(a_poly), degree(b_poly), degree(e_poly)
    n_l = n_e - n_a
    if n_a < 1:
        raise DesignError("Diophantine (20): nothing to place, A_c(s) A'(s) is a constant")
    if n_l < 0 or n_b + n_a - 1 > n_e:
        raise DesignError(
            f"Diophantine (20): deg E = {n_e} is below what deg A = {n_a} and deg B = {n_b} "
            "need (improper controller)"
        )
    a_asc, b_asc, e_asc = a_poly[::-1], b_poly[::-1], e_poly[::-1]
    sylvester = np.zeros((n_e + 1, n_l + 1 + n_a))
    for k in range(n_l + 1):
        sylvester[k : k + n_a + 1, k] = a_asc
    for k in range(n_a):
        sylvester[k : k + n_b + 1, n_l + 1 + k] = b_asc
    scale = np.linalg.norm(sylvester, axis=0)
    scaled = sylvester / scale
    if np.linalg.cond(scaled) > SYLVESTER_COND_MAX:
        raise DesignError("Diophantine (20): Sylvester matrix is singular (A and B not coprime)")
    x = np.linalg.solve(scaled, np.asarray(e_asc, dtype=float)) / scale
    return x[: n_l + 1][::-1], x[n_l + 1 :][::-1]
