"""`dedc-hil design`: DE controller design by affine parameterisation (PAPER.md Section IV).

Without any model or design option it designs the paper's eq. (29) case. Bad requests print
one line ``dedc-hil design: <problem>`` on stderr and return 2.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Sequence

import numpy as np

from dedc_hil.config import ExitCode
from dedc_hil.control import design as de

PROG = "dedc-hil design"
DEFAULT_RATE_HZ = 1000.0
DEFAULT_MIN_RATE_HZ = 1.0

# The options that describe a design; if none is given the paper's eq. (29) case is used.
_DESIGN_OPTIONS = ("K", "J", "B", "cancel", "integrator", "poles", "char_poly")


class UsageError(Exception):
    """A bad command line; reported as one line with exit code 2."""


def register(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "design",
        help="DE controller design by affine parameterisation (paper Section IV)",
        description=(
            "Design C(s) of the disturbance estimator for G* = K/(s (J s + B)) by pole placement "
            "(Diophantine equation, Theorem 1). With no model option: the paper's eq. (29)."
        ),
    )
    parser.add_argument("--K", help="torque constant of the desired model, Nm/A (Table I)")
    parser.add_argument("--J", help="inertia of the desired model, kg m^2 (Table I)")
    parser.add_argument("--B", help="viscous friction of the desired model, Nm s/rad (Table I)")
    parser.add_argument(
        "--cancel",
        action="append",
        help="stable pole(s) of G* that C cancels, e.g. -2 (comma list or repeated)",
    )
    parser.add_argument(
        "--integrator", action="store_true", help="put an integrator in A_c (C has a pole at 0)"
    )
    wanted = parser.add_mutually_exclusive_group()
    wanted.add_argument(
        "--poles", help='wanted closed-loop poles, e.g. "-0.1253,-74.94+42.72j,-74.94-42.72j"'
    )
    wanted.add_argument(
        "--char-poly", help='wanted E(s), highest power first, e.g. "1,150,7459.2,932.4"'
    )
    parser.add_argument(
        "--rate", default=str(DEFAULT_RATE_HZ), help="cycle rate for the discrete check, Hz"
    )
    parser.add_argument(
        "--min-rate",
        default=str(DEFAULT_MIN_RATE_HZ),
        help="low bound of the slowest-stable-rate scan, Hz",
    )
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.set_defaults(func=run)
    # argparse takes "-0.1253,-74.94+42.72j" for an unknown option because only plain
    # numbers count as negative numbers; let anything starting "-<digit>" be a value.
    parser._negative_number_matcher = re.compile(r"^-\.?\d")
    # One line and exit 2 instead of usage + message, as every dedc-hil usage error.
    parser.error = _argparse_error
    return parser


def run(args: argparse.Namespace) -> int:
    try:
        request = _request_from_args(args)
        design = de.design_link_de(
            request["K"],
            request["J"],
            request["B"],
            cancel=request["cancel"],
            integrator=request["integrator"],
            poles=request["poles"],
            char_poly=request["char_poly"],
        )
        rate_hz = _positive(args.rate, "--rate")
        min_rate_hz = _positive(args.min_rate, "--min-rate")
        if min_rate_hz >= rate_hz:
            raise UsageError(f"--min-rate ({min_rate_hz:g} Hz) must be below --rate")
        discrete = design.discrete(rate_hz)
        slowest = design.slowest_stable_rate(rate_hz, low_hz=min_rate_hz)
    except (UsageError, de.DesignError) as exc:
        return _fail(str(exc))
    if args.json:
        print(json.dumps(_as_json(request, design, discrete, slowest), indent=2))
    else:
        print(_as_text(request, design, discrete, slowest))
    return ExitCode.OK


# ---------------------------------------------------------------------------------------------
# request parsing


def _request_from_args(args: argparse.Namespace) -> dict:
    if not any(getattr(args, name) not in (None, False) for name in _DESIGN_OPTIONS):
        return {
            "case": "paper eq. (29): Table I link, cancel s = -2, integrator, paper E(s)",
            "K": de.TABLE_I_K_NM_PER_A,
            "J": de.TABLE_I_J_KGM2,
            "B": de.TABLE_I_B_NMS_PER_RAD,
            "cancel": list(de.PAPER_EQ29_CANCEL),
            "integrator": True,
            "poles": None,
            "char_poly": list(de.PAPER_EQ29_CHAR_POLY),
        }
    if args.poles is None and args.char_poly is None:
        raise UsageError("give the wanted closed-loop poles with --poles or --char-poly")
    return {
        "case": "command line",
        "K": _number(args.K, "--K", de.TABLE_I_K_NM_PER_A),
        "J": _number(args.J, "--J", de.TABLE_I_J_KGM2),
        "B": _number(args.B, "--B", de.TABLE_I_B_NMS_PER_RAD),
        "cancel": [c for text in args.cancel or () for c in _complex_list(text, "--cancel")],
        "integrator": bool(args.integrator),
        "poles": None if args.poles is None else _complex_list(args.poles, "--poles"),
        "char_poly": None
        if args.char_poly is None
        else [_real(c, "--char-poly") for c in _complex_list(args.char_poly, "--char-poly")],
    }


def _number(text: str | None, option: str, default: float) -> float:
    if text is None:
        return default
    return _real(_complex(text, option), option)


def _positive(text: str, option: str) -> float:
    value = _real(_complex(str(text), option), option)
    if not (np.isfinite(value) and value > 0):
        raise UsageError(f"{option} must be a positive number, got {text!r}")
    return value


def _complex_list(text: str, option: str) -> list[complex]:
    items = [item for item in text.split(",") if item.strip()]
    if not items:
        raise UsageError(f"{option}: empty list")
    return [_complex(item, option) for item in items]


def _complex(text: str, option: str) -> complex:
    cleaned = re.sub(r"\s+", "", text).replace("i", "j")
    try:
        return complex(cleaned)
    except ValueError:
        raise UsageError(f"{option}: {text.strip()!r} is not a number") from None


def _real(value: complex, option: str) -> float:
    if value.imag != 0:
        raise UsageError(f"{option}: {value} must be real")
    return value.real


def _argparse_error(message: str):
    sys.exit(_fail(message))


def _fail(problem: str) -> int:
    print(f"{PROG}: {problem}", file=sys.stderr)
    return ExitCode.USAGE


# ---------------------------------------------------------------------------------------------
# output


def _as_text(request, design: de.DEDesign, discrete, slowest) -> str:
    k, j, b = request["K"], request["J"], request["B"]
    zeros, poles, gain = design.zpk()
    lines = [
        "DE controller design by affine parameterisation (paper Section IV)",
        f"case             : {request['case']}",
        f"model G*(s)      : {k:g} / ({format_poly([j, b, 0.0])})"
        f" = {format_factored(design.model_num[0], [], np.roots(design.model_den))}",
        f"wanted E(s)      : {format_poly(design.e_poly)}",
        f"wanted poles     : {format_roots(design.wanted_poles)}",
        f"cancelled        : {format_roots(design.cancelled_poles) or 'none'}"
        + (
            f" (zeros: {format_roots(design.cancelled_zeros)})"
            if design.cancelled_zeros.size
            else ""
        ),
        f"fixed A_c roots  : {format_roots(design.fixed_roots) or 'none'}",
        "",
        f"C(s) numerator   : {format_poly(design.num)}",
        f"C(s) denominator : {format_poly(design.den)}",
        f"C(s) factored    : {format_factored(gain, zeros, poles)}",
        f"Q(s) = C/(1+G*C) : ({format_poly(design.q_num)}) / ({format_poly(design.q_den)})",
        f"closed-loop poles of 1 + C G* (continuous): {format_roots(design.closed_loop_poles)}",
        "",
        "checks:",
    ]
    lines += [f"  [{'pass' if c.passed else 'FAIL'}] {c.name}: {c.detail}" for c in design.checks]
    lines += [
        "",
        f"discrete at {discrete.rate_hz:g} Hz (C by Tustin, G* by exact ZOH):",
        f"  poles in z : {format_roots(discrete.poles, digits=8)}",
        f"  max |z|    : {discrete.max_abs_z:.8f}",
        f"  stable     : {'yes' if discrete.stable else 'no'}",
        f"slowest stable rate: {format_slowest(slowest)}",
    ]
    return "\n".join(lines)


def format_slowest(slowest: de.SlowestStableRate) -> str:
    if slowest.rate_hz is None:
        return f"none (unstable at {slowest.high_hz:g} Hz)"
    if slowest.stable_at_low_bound:
        return f"below {slowest.low_hz:g} Hz (stable over the whole scan)"
    lo, hi = slowest.bracket_hz
    text = (
        f"{slowest.rate_hz:.4g} Hz (unstable at {lo:.4g} Hz;"
        f" scanned {slowest.low_hz:g}..{slowest.high_hz:g} Hz)"
    )
    if slowest.stable_islands_below:
        text += "; note: also stable at some lower rates (not monotone)"
    return text


def format_poly(coeffs: Sequence[float], var: str = "s") -> str:
    """Polynomial, highest power first, as '144 s^2 + 306 s + 36'."""
    coeffs = list(np.asarray(coeffs, dtype=float))
    degree = len(coeffs) - 1
    terms = []
    for i, c in enumerate(coeffs):
        if c == 0:
            continue
        power = degree - i
        magnitude = abs(c)
        mono = "" if power == 0 else (var if power == 1 else f"{var}^{power}")
        number = "" if (magnitude == 1 and mono) else f"{magnitude:.6g}"
        body = f"{number} {mono}".strip()
        sign = "-" if c < 0 else "+"
        terms.append((sign, body))
    if not terms:
        return "0"
    first_sign, first = terms[0]
    text = ("-" if first_sign == "-" else "") + first
    return text + "".join(f" {sign} {body}" for sign, body in terms[1:])


def format_factored(gain: float, zeros, poles) -> str:
    """'144 (s + 0.125) (s + 2) / (s (s + 150))': real roots as (s - r), pairs as quadratics."""
    num = " ".join(_factors(zeros))
    den = " ".join(_factors(poles))
    text = f"{gain:.6g}" + (f" {num}" if num else "")
    if den:
        text += f" / ({den})" if len(_factors(poles)) > 1 else f" / {den}"
    return text


def _factors(roots) -> list[str]:
    roots = sorted(np.asarray(roots, dtype=complex), key=lambda r: (-r.real, abs(r.imag)))
    factors = []
    for r in roots:
        if r.imag < -1e-9 * max(1.0, abs(r)):
            continue  # drawn with its conjugate
        if abs(r.imag) <= 1e-9 * max(1.0, abs(r)):
            factors.append(
                "s" if r.real == 0 or abs(r.real) < 1e-12 else f"({format_poly([1, -r.real])})"
            )
        else:
            factors.append(f"({format_poly([1.0, -2 * r.real, abs(r) ** 2])})")
    return factors


def format_roots(roots, digits: int = 6) -> str:
    roots = sorted(np.asarray(roots, dtype=complex), key=lambda r: (-r.real, -r.imag))
    return ", ".join(_format_complex(r, digits) for r in roots)


def _format_complex(z: complex, digits: int) -> str:
    if abs(z.imag) <= 1e-9 * max(1.0, abs(z)):
        return f"{z.real:.{digits}g}"
    sign = "+" if z.imag >= 0 else "-"
    return f"{z.real:.{digits}g}{sign}{abs(z.imag):.{digits}g}j"


def _pairs(roots) -> list[list[float]]:
    return [[float(r.real), float(r.imag)] for r in np.asarray(roots, dtype=complex)]


def _as_json(request, design: de.DEDesign, discrete, slowest) -> dict:
    zeros, poles, gain = design.zpk()
    return {
        "case": request["case"],
        "model": {"K": request["K"], "J": request["J"], "B": request["B"]},
        "complex_format": "[re, im]",
        "cancelled_poles": _pairs(design.cancelled_poles),
        "cancelled_zeros": _pairs(design.cancelled_zeros),
        "fixed_roots": _pairs(design.fixed_roots),
        "wanted_poles": _pairs(design.wanted_poles),
        "e_poly": design.e_poly.tolist(),
        "c_num": design.num.tolist(),
        "c_den": design.den.tolist(),
        "c_gain": gain,
        "c_zeros": _pairs(zeros),
        "c_poles": _pairs(poles),
        "c_factored": format_factored(gain, zeros, poles),
        "q_num": design.q_num.tolist(),
        "q_den": design.q_den.tolist(),
        "closed_loop_poles": _pairs(design.closed_loop_poles),
        "checks": [{"name": c.name, "passed": c.passed, "detail": c.detail} for c in design.checks],
        "discrete": {
            "rate_hz": discrete.rate_hz,
            "c_num": discrete.c_num.tolist(),
            "c_den": discrete.c_den.tolist(),
            "model_num": discrete.model_num.tolist(),
            "model_den": discrete.model_den.tolist(),
            "poles": _pairs(discrete.poles),
            "max_abs_z": discrete.max_abs_z,
            "stable": discrete.stable,
        },
        "slowest_stable_rate": {
            "rate_hz": slowest.rate_hz,
            "low_hz": slowest.low_hz,
            "high_hz": slowest.high_hz,
            "bracket_hz": list(slowest.bracket_hz) if slowest.bracket_hz else None,
            "stable_at_low_bound": slowest.stable_at_low_bound,
            "stable_islands_below": slowest.stable_islands_below,
        },
    }
