"""Polynomials and roots for the DE design: highest power first, real coefficients.

Factoring a polynomial into its desirable and undesirable parts (Section IV: "the subscript
d and u") is relative to a stated stability margin sigma: a root is desirable when
Re s < -sigma. Every tolerance used to compare roots or polynomials is defined here, once.

Pure: numpy only.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# A requested cancellation matches a plant root within this relative distance and is then
# snapped to the plant's exact root: users type "-3.333" for B/J = 3.3333...
MATCH_REL_TOL = 1e-3
# Root coincidence for Remark 4.1, coprimeness and common factors (np.roots is this good for
# simple roots and double roots of well-scaled polynomials).
COINCIDE_REL_TOL = 1e-6
# A root within this (relative) distance of the boundary Re s = -sigma counts as undesirable:
# an integrator computed as 1e-17 must not pass for a stable pole.
AXIS_REL_TOL = 1e-9
# Polynomial identities hold to rounding; this is far above it and far below any real error.
IDENTITY_REL_TOL = 1e-8


class DesignError(ValueError):
    """A design request that violates Theorem 1 or cannot give a proper controller.

    ``problems`` holds one line per failed condition, each starting with its name.
    """

    def __init__(self, *problems: str):
        super().__init__("\n".join(problems))
        self.problems = tuple(problems)


def frozen(array) -> np.ndarray:
    array = np.array(array)
    array.setflags(write=False)
    return array


def strip_zeros(poly) -> np.ndarray:
    """Drop exactly-zero leading coefficients (coefficients may span many decades)."""
    poly = np.atleast_1d(np.asarray(poly, dtype=float))
    nonzero = np.flatnonzero(poly != 0.0)
    return poly[nonzero[0] :] if nonzero.size else np.zeros(1)


def trim_leading(poly) -> np.ndarray:
    """Drop leading coefficients below 1e-12 of the largest: rounding left by a solve."""
    poly = np.atleast_1d(np.asarray(poly, dtype=float))
    scale = np.max(np.abs(poly)) if poly.size else 0.0
    nonzero = np.flatnonzero(np.abs(poly) > 1e-12 * scale)
    return poly[nonzero[0] :] if nonzero.size else np.zeros(1)


def degree(poly: np.ndarray) -> int:
    return len(poly) - 1


def roots(poly: np.ndarray) -> np.ndarray:
    return np.roots(poly).astype(complex) if len(poly) > 1 else np.zeros(0, dtype=complex)


def from_roots(values) -> np.ndarray:
    """Monic polynomial with these roots (conjugate pairs complete: real coefficients)."""
    values = np.asarray(values, dtype=complex)
    if values.size == 0:
        return np.array([1.0])
    return np.real(np.poly(values))


def is_stable(root: complex) -> bool:
    return is_desirable(root, 0.0)


def is_desirable(root: complex, sigma: float) -> bool:
    """Re s < -sigma, with a margin that keeps computed integrators out."""
    return root.real < -sigma - AXIS_REL_TOL * max(1.0, abs(root))


def region_text(sigma: float) -> str:
    return "Re s < 0" if sigma == 0 else f"Re s < -{sigma:g}"


def split(poly: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Roots of ``poly`` as (desirable, undesirable) for the margin sigma."""
    rs = roots(poly)
    good = np.array([r for r in rs if is_desirable(r, sigma)], dtype=complex)
    bad = np.array([r for r in rs if not is_desirable(r, sigma)], dtype=complex)
    return good, bad


def coincide(a: complex, b: complex, rel_tol: float = COINCIDE_REL_TOL) -> bool:
    return abs(a - b) <= rel_tol * max(1.0, abs(a), abs(b))


def nearest(root: complex, pool: Sequence[complex], rel_tol: float) -> int | None:
    if len(pool) == 0:
        return None
    distances = [abs(root - p) for p in pool]
    i = int(np.argmin(distances))
    return i if distances[i] <= rel_tol * max(1.0, abs(pool[i])) else None


def common_roots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Roots of ``a`` at which ``b`` vanishes (multiplicity counted, conjugate pairs together).

    ``b`` is deflated by each root found, so a double root of ``b`` (which np.roots splits
    by ~sqrt(eps)) is matched twice without a loose tolerance.
    """
    shared: list[complex] = []
    a = np.asarray(a, dtype=float)
    rest = np.asarray(b, dtype=float)
    for r0 in roots(a):
        if r0.imag < -AXIS_REL_TOL * max(1.0, abs(r0)) or degree(rest) < 1:
            continue  # a complex root is taken with its conjugate
        # np.roots splits a multiple root by ~sqrt(eps); Newton on the polynomial where the
        # root is simple finds it exactly, so try the root polished on each side
        found = [
            r for r in (_polish(rest, r0), _polish(a, r0)) if vanishes(rest, r) and vanishes(a, r)
        ]
        if not found:
            continue
        r = found[0]
        factor = _root_factor(r)
        deflated = quotient(rest, factor)
        if deflated is None:
            continue
        rest = deflated
        shared += [complex(r.real)] if len(factor) == 2 else [r, r.conjugate()]
    return np.array(shared, dtype=complex)


def _polish(poly: np.ndarray, r: complex, steps: int = 4) -> complex:
    """Newton steps on ``poly`` from r: a root of ``a`` split by a multiple root is ~sqrt(eps)
    off, and deflating ``b`` by it would leave an error of that size in the quotient."""
    d_poly = np.polyder(poly)
    for _ in range(steps):
        slope = np.polyval(d_poly, r)
        if slope == 0:
            break
        step = np.polyval(poly, r) / slope
        if not np.isfinite(step) or abs(np.polyval(poly, r - step)) > abs(np.polyval(poly, r)):
            break
        r = r - step
    return complex(r)


def _root_factor(r: complex) -> np.ndarray:
    """(s - r) for a real root, (s - r)(s - conj r) for a complex one."""
    if abs(r.imag) <= AXIS_REL_TOL * max(1.0, abs(r)):
        return np.array([1.0, -r.real])
    return np.array([1.0, -2.0 * r.real, abs(r) ** 2])


def quotient(poly: np.ndarray, factor: np.ndarray) -> np.ndarray | None:
    """poly / factor when factor divides poly up to rounding, else None."""
    q, r = np.polydiv(poly, factor)
    scale = float(np.max(np.abs(poly))) if poly.size else 0.0
    if r.size and np.max(np.abs(r)) > IDENTITY_REL_TOL * 1e3 * max(scale, 1e-300):
        return None
    return strip_zeros(q)


def divides(factor: np.ndarray, poly: np.ndarray) -> bool:
    """``factor`` divides ``poly`` up to rounding, judged root by root with multiplicity."""
    return len(common_roots(factor, poly)) == degree(factor)


def reduce(num: np.ndarray, den: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """num/den with the common roots cancelled (a minimal form for poles and responses)."""
    shared = common_roots(num, den)
    if shared.size == 0:
        return num, den
    factor = from_roots(shared)
    n, d = quotient(num, factor), quotient(den, factor)
    if n is None or d is None:
        return num, den
    return n, d


def vanishes(poly: np.ndarray, s: complex) -> bool:
    """poly(s) == 0 up to rounding, judged against the size of its terms.

    Terms are sized with |s| floored at 1, so that a root at s = 0 is judged against the
    coefficients and not against the constant term alone (deflation leaves it ~1e-15, not 0).
    """
    powers = max(abs(s), 1.0) ** np.arange(len(poly) - 1, -1, -1)
    size = float(np.sum(np.abs(poly) * powers))
    return abs(np.polyval(poly, s)) <= IDENTITY_REL_TOL * size


def same_poly(a: np.ndarray, b: np.ndarray) -> bool:
    n = max(len(a), len(b))
    a = np.pad(a, (n - len(a), 0))
    b = np.pad(b, (n - len(b), 0))
    return bool(np.max(np.abs(a - b)) <= IDENTITY_REL_TOL * max(np.max(np.abs(b)), 1e-300))


def as_roots(values, what: str) -> np.ndarray:
    try:
        rs = np.array([complex(v) for v in values], dtype=complex)
    except (TypeError, ValueError) as exc:
        raise DesignError(f"{what}: not a list of numbers ({exc})") from None
    if not np.all(np.isfinite(rs)):
        raise DesignError(f"{what}: roots must be finite")
    _require_conjugate_pairs(rs, what)
    return rs


def as_poly(coeffs, what: str) -> np.ndarray:
    poly = strip_zeros(coeffs)
    if not np.all(np.isfinite(poly)) or not poly.any():
        raise DesignError(f"{what}: coefficients must be finite and not all zero")
    return poly


def _require_conjugate_pairs(rs: np.ndarray, what: str) -> None:
    # Real coefficients need every complex root with its conjugate, with equal multiplicity.
    complex_roots = [r for r in rs if abs(r.imag) > AXIS_REL_TOL * max(1.0, abs(r))]
    upper = [r for r in complex_roots if r.imag > 0]
    lower = [r.conjugate() for r in complex_roots if r.imag < 0]
    for r in upper:
        i = nearest(r, lower, COINCIDE_REL_TOL)
        if i is None:
            raise DesignError(f"{what}: complex root {fmt(r)} needs its conjugate as well")
        lower.pop(i)
    if lower:
        raise DesignError(f"{what}: complex root {fmt(lower[0].conjugate())} needs its conjugate")


def fmt(z: complex) -> str:
    z = complex(z)
    if abs(z.imag) <= AXIS_REL_TOL * max(1.0, abs(z)):
        return f"{z.real:.6g}"
    sign = "+" if z.imag >= 0 else "-"
    return f"{z.real:.6g}{sign}{abs(z.imag):.6g}j"


def fmt_list(rs) -> str:
    return ", ".join(fmt(r) for r in rs)
