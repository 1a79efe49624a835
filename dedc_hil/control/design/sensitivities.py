"""What a control engineer reads after the design: sensitivities, peaks, margins, shaping error.

With C = Nc/Dc, G = B/A (the real plant), G2 = B2/A2, G* = B*/A* (the desired model) and
``char = Dc A + Nc B`` the polynomial forms are exact (no division by a possibly unstable
factor), then common roots are cancelled for the poles and the responses:

    To  = G (1 + G* C)/(1 + G C)   = B (A* Dc + B* Nc) / (A* char)      (9)
    So  = -1/(1 + G C)             = -A Dc / char                        (10)
    Sio = -G2/(1 + G C)            = -B2 A1 Dc / char                    (11)
    Suo = -C/(1 + G C) = -Q        = -Nc A / char                        (12)
    T   = G C/(1 + G C) = Q G      = Nc B / char   (the loop's complementary sensitivity)
    E/U = (G* - G)/(1 + G C)       = (B* A - B A*) Dc / (A* char)        (23)

To carries the poles of G* itself (the paper: "(9) is neither a tracking problem nor a
regulation problem"); it is judged stable apart from them.

Gain and phase margins of L = C G are defined as python-control's ``margin`` defines them:
the crossing of the negative real axis whose gain margin is closest to 1 (in log), and the
gain crossover with the smallest |phase margin|. For an unstable L a gain margin below 1 is
the factor by which the gain may fall before the loop goes unstable.

Pure: numpy/scipy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize

from dedc_hil.control.design.plants import Plant, Rational
from dedc_hil.control.design.polynomials import (
    AXIS_REL_TOL,
    COINCIDE_REL_TOL,
    frozen,
    is_stable,
    nearest,
    reduce,
    roots,
    strip_zeros,
)

# Peaks: a log grid this dense, refined by a bounded scalar search around its maximum.
PEAK_GRID_POINTS = 4000


@dataclass(frozen=True, eq=False)
class Response:
    """One closed-loop transfer function in minimal form, with its poles and peak."""

    name: str
    equation: str
    num: np.ndarray
    den: np.ndarray
    poles: np.ndarray
    stable: bool
    peak: float | None  # max |H(jw)| over w >= 0; None when unbounded (a pole on the axis)
    peak_rad_s: float | None
    # poles of G* that To keeps on purpose (empty for the others); the rest must be stable
    model_poles: np.ndarray
    stable_except_model_poles: bool

    def at(self, s: complex) -> complex:
        return complex(np.polyval(self.num, s) / np.polyval(self.den, s))


@dataclass(frozen=True)
class Margins:
    gain: float  # inf when L never crosses the negative real axis
    phase_deg: float  # inf when |L| never crosses 1
    phase_crossover_rad_s: float | None
    gain_crossover_rad_s: float | None
    stability_margin: float  # min |1 + L(jw)| = 1/Ms
    all_gains: tuple[float, ...]
    all_phases_deg: tuple[float, ...]

    @property
    def gain_db(self) -> float:
        return float(20.0 * np.log10(self.gain)) if np.isfinite(self.gain) else float("inf")


def responses(plant: Plant, model: Rational, c_num, c_den) -> dict[str, Response]:
    g, g1, g2 = plant.g, plant.g1, plant.g2
    char = np.polyadd(np.polymul(c_den, g.den), np.polymul(c_num, g.num))
    one_plus_model_c = np.polyadd(np.polymul(model.den, c_den), np.polymul(model.num, c_num))
    to_num = np.polymul(g.num, one_plus_model_c)
    return {
        "To": make_response(
            "To",
            "G (1 + G* C)/(1 + G C)  (9)",
            to_num,
            np.polymul(model.den, char),
            model_den=model.den,
        ),
        "So": make_response("So", "-1/(1 + G C)  (10)", -np.polymul(g.den, c_den), char),
        "Sio": make_response(
            "Sio",
            "-G2/(1 + G C)  (11)",
            -np.polymul(np.polymul(g2.num, g1.den), c_den),
            char,
        ),
        "Suo": make_response("Suo", "-C/(1 + G C) = -Q  (12)", -np.polymul(c_num, g.den), char),
        "T": make_response("T", "G C/(1 + G C) = Q G", np.polymul(c_num, g.num), char),
    }


def shaping_error(plant: Plant, model: Rational, c_num, c_den) -> Response | None:
    """E/U of eq. (23); None when the plant is the model (E = 0)."""
    g = plant.g
    if g.same_as(model):
        return None
    diff = np.polysub(np.polymul(model.num, g.den), np.polymul(g.num, model.den))
    char = np.polyadd(np.polymul(c_den, g.den), np.polymul(c_num, g.num))
    return make_response(
        "E/U", "(G* - G)/(1 + G C)  (23)", np.polymul(diff, c_den), np.polymul(model.den, char)
    )


def make_response(name: str, equation: str, num, den, model_den=None) -> Response:
    num, den = reduce(strip_zeros(num), strip_zeros(den))
    lead = den[0]
    num, den = num / lead, den / lead
    poles = roots(den)
    rest = list(poles)
    kept = []
    for p in roots(model_den) if model_den is not None else ():
        i = nearest(p, rest, COINCIDE_REL_TOL)
        if i is not None:
            rest.pop(i)
            kept.append(p)  # G*'s own root, exact: after a cancellation 0 came out -1.2e-9,
            # past AXIS_REL_TOL, and passed for a stable pole (eq. 29's To "stable")
    poles = np.array([*rest, *kept], dtype=complex) if kept else poles
    on_axis = [p for p in kept if p.real == 0.0]
    peak, w_peak = (None, float(abs(on_axis[0].imag))) if on_axis else peak_gain(num, den)
    return Response(
        name=name,
        equation=equation,
        num=frozen(num),
        den=frozen(den),
        poles=frozen(poles),
        stable=all(is_stable(p) for p in poles),
        peak=peak,
        peak_rad_s=w_peak,
        model_poles=frozen(np.array(kept, dtype=complex)),
        stable_except_model_poles=all(is_stable(p) for p in rest),
    )


def frequency_grid(*polys: np.ndarray) -> np.ndarray:
    """Log grid three decades either side of the roots' magnitudes."""
    mags = [abs(r) for p in polys for r in roots(p) if abs(r) > 1e-9]
    lo, hi = (min(mags), max(mags)) if mags else (1.0, 1.0)
    return np.geomspace(lo * 1e-3, hi * 1e3, PEAK_GRID_POINTS)


def peak_gain(num: np.ndarray, den: np.ndarray) -> tuple[float | None, float | None]:
    """max |H(jw)| over w >= 0 and where; (None, w) when a pole sits on the axis."""
    on_axis = [p for p in roots(den) if abs(p.real) <= AXIS_REL_TOL * max(1.0, abs(p))]
    if on_axis:
        return None, float(abs(on_axis[0].imag))

    def gain(w: float) -> float:
        return float(abs(np.polyval(num, 1j * w) / np.polyval(den, 1j * w)))

    w = frequency_grid(num, den)
    values = np.abs(np.polyval(num, 1j * w) / np.polyval(den, 1j * w))
    i = int(np.argmax(values))
    best_w, best = float(w[i]), float(values[i])
    if 0 < i < len(w) - 1:
        res = optimize.minimize_scalar(
            lambda x: -gain(x), bounds=(w[i - 1], w[i + 1]), method="bounded"
        )
        if -res.fun > best:
            best_w, best = float(res.x), float(-res.fun)
    for edge_w, edge in ((0.0, gain(0.0)), (float("inf"), _gain_at_infinity(num, den))):
        if edge > best:
            best_w, best = edge_w, edge
    return best, best_w


def _gain_at_infinity(num: np.ndarray, den: np.ndarray) -> float:
    if len(num) < len(den):
        return 0.0
    return float(abs(num[0] / den[0]))


def loop_margins(c_num, c_den, g: Rational) -> Margins:
    """Gain and phase margins of L = C G from the exact crossings of L(jw)."""
    l_num, l_den = np.polymul(c_num, g.num), np.polymul(c_den, g.den)
    n_iw, d_iw = _at_jw(l_num), _at_jw(l_den)

    def loop(w):
        with np.errstate(divide="ignore", invalid="ignore"):  # a pole at w is infinite gain
            return np.polyval(l_num, 1j * w) / np.polyval(l_den, 1j * w)

    # Im L(jw) = 0: Im(N conj D) = Ni Dr - Nr Di, a real polynomial in w
    im_poly = np.polysub(np.polymul(n_iw.imag, d_iw.real), np.polymul(n_iw.real, d_iw.imag))
    w_180 = [w for w in _real_nonnegative_roots(im_poly) if np.isfinite(abs(loop(w)))]
    w_180 = [w for w in w_180 if np.real(loop(w)) <= 0.0 and abs(loop(w)) > 0]
    gains = [1.0 / abs(loop(w)) for w in w_180]
    # |N|^2 - |D|^2 = 0
    mag_poly = np.polysub(_abs2(n_iw), _abs2(d_iw))
    w_c = [w for w in _real_nonnegative_roots(mag_poly) if w > 0]
    phases = [float(np.remainder(np.angle(loop(w), deg=True), 360.0) - 180.0) for w in w_c]
    if gains:
        i = int(np.argmin([abs(np.log(x)) for x in gains]))
        gain, w_gm = float(gains[i]), float(w_180[i])
    else:
        gain, w_gm = float("inf"), None
    if phases:
        j = int(np.argmin(np.abs(phases)))
        phase, w_pm = float(phases[j]), float(w_c[j])
    else:
        phase, w_pm = float("inf"), None
    s_num = np.polyadd(l_den, l_num)  # 1 + L = (D + N)/D
    inverse_peak, _ = peak_gain(l_den, s_num)
    return Margins(
        gain=gain,
        phase_deg=phase,
        phase_crossover_rad_s=w_gm,
        gain_crossover_rad_s=w_pm,
        stability_margin=float("nan") if inverse_peak is None else 1.0 / inverse_peak,
        all_gains=tuple(float(x) for x in gains),
        all_phases_deg=tuple(phases),
    )


def _at_jw(poly: np.ndarray) -> np.ndarray:
    """Coefficients of poly(jw) as a polynomial in w (complex)."""
    return poly * (1j) ** np.arange(len(poly) - 1, -1, -1)


def _abs2(poly_iw: np.ndarray) -> np.ndarray:
    return np.real(np.polymul(poly_iw, poly_iw.conj()))


def _real_nonnegative_roots(poly: np.ndarray) -> list[float]:
    poly = strip_zeros(poly)
    if not poly.any() or len(poly) < 2:
        return []
    out = []
    for r in np.roots(poly):
        if abs(r.imag) <= 1e-9 * max(1.0, abs(r)) and r.real >= -1e-12:
            out.append(max(float(r.real), 0.0))
    return sorted(out)
