"""`dedc-hil design`: DE controller design by affine parameterisation (PAPER.md Section IV).

Without any plant or design option it designs the paper's eq. (29) case. The plant G = G1 G2
comes from ``--g1/--g2`` (NUM/DEN comma lists, highest power first), the link family
(``--K --J --B``) or a scenario link linearised at ``--linearise-at Q0``; the desired model G*
from ``--model-g1/--model-g2``, the scenario's ``controller.desired_model``, or the plant.
Bad requests print one line per failed condition, ``dedc-hil design: <problem>``, on stderr
and return 2.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dedc_hil.analysis.design_args import UsageError, fail
from dedc_hil.config import ExitCode
from dedc_hil.config.outputs import check_output_file, output_errors
from dedc_hil.control import design as de

JSON_SCHEMA = "dedc-hil.design/2"

# The options that describe a design; if none is given the paper's eq. (29) case is used.
_DESIGN_OPTIONS = (
    "K",
    "J",
    "B",
    "g1",
    "g2",
    "model_g1",
    "model_g2",
    "linearise_at",
    "scenario",
    "link",
    "cancel",
    "integrator",
    "Ac",
    "poles",
    "char_poly",
    "margin",
)


def run(args: argparse.Namespace) -> int:
    from dedc_hil.config import ConfigError

    try:
        for option, path in (("--out", args.out), ("--plot", args.plot)):
            if path:
                check_output_file(path, option)  # before the design and the slowest-rate scan
        request = _request_from_args(args)
        design = de.design_de(
            request["plant"],
            model=request["model"],
            cancel=request["cancel"],
            cancel_desirable=request["cancel_desirable"],
            fixed_roots=request["fixed_roots"],
            a_c=request["a_c"],
            poles=request["poles"],
            char_poly=request["char_poly"],
            margin_sigma=request["margin"],
        )
        rate_hz = _positive(args.rate, "--rate")
        min_rate_hz = _positive(args.min_rate, "--min-rate")
        if min_rate_hz >= rate_hz:
            raise UsageError(f"--min-rate ({min_rate_hz:g} Hz) must be below --rate")
        discrete = design.discrete(rate_hz)
        slowest = design.slowest_stable_rate(rate_hz, low_hz=min_rate_hz)
        pd = _pd_gains(args)
        if pd is not None:
            kp, kd, _ = pd
            pd = (*pd, design.with_pd(kp, kd, rate_hz), design.slowest_with_pd(
                kp, kd, rate_hz, min_rate_hz
            ))
        if args.out:
            write_de_section(Path(args.out), design, request["case"])
        if args.plot:
            plot_design(design, Path(args.plot))
    except de.DesignError as exc:
        return fail(*exc.problems)
    except (UsageError, ConfigError) as exc:
        return fail(str(exc))
    if args.json:
        print(json.dumps(as_json(request, design, discrete, slowest, pd), indent=2))
    else:
        print(_as_text(request, design, discrete, slowest, pd))
    return ExitCode.OK


def _pd_gains(args: argparse.Namespace) -> tuple[float, float, str] | None:
    """(kp, kd, where from): --pd, else the --scenario's controller.pd for --link, else None."""
    if args.pd is not None:
        values = _real_list(args.pd, "--pd")
        if len(values) != 2 or not all(0 <= v < math.inf for v in values) or values[0] == 0:
            raise UsageError(f"--pd: expected KP,KD with KP > 0 and KD >= 0, got {args.pd!r}")
        return values[0], values[1], "--pd"
    if args.scenario is None:
        return None
    from dedc_hil.config import load_scenario

    pd = load_scenario(args.scenario).controller.pd
    if pd is None:
        return None
    n = _link_number(args)
    pick = [v[n - 1] if isinstance(v, tuple) else v for v in (pd.kp, pd.kd)]
    return float(pick[0]), float(pick[1]), f"{args.scenario}'s controller.pd"


# ---------------------------------------------------------------------------------------------
# request parsing


def _request_from_args(args: argparse.Namespace) -> dict:
    if not any(getattr(args, name) not in (None, False) for name in _DESIGN_OPTIONS):
        return {
            "case": "paper eq. (29): Table I link, cancel s = -2, integrator, paper E(s)",
            "plant": de.link_plant(
                de.TABLE_I_K_NM_PER_A, de.TABLE_I_J_KGM2, de.TABLE_I_B_NMS_PER_RAD
            ),
            "model": None,
            "cancel": list(de.PAPER_EQ29_CANCEL),
            "cancel_desirable": False,
            "fixed_roots": [0.0],
            "a_c": None,
            "poles": None,
            "char_poly": list(de.PAPER_EQ29_CHAR_POLY),
            "margin": 0.0,
        }
    if args.poles is None and args.char_poly is None:
        raise UsageError("give the wanted closed-loop poles with --poles or --E (--char-poly)")
    case, plant, scenario_model = _plant_from_args(args)
    model = _model_from_args(args)
    cancel_items = [item for text in args.cancel or () for item in text.split(",") if item.strip()]
    wants_desirable = [item for item in cancel_items if item.strip().lower() == "desirable"]
    return {
        "case": case,
        "plant": plant,
        "model": model if model is not None else scenario_model,
        "cancel": [
            _complex(item, "--cancel") for item in cancel_items if item not in wants_desirable
        ],
        "cancel_desirable": bool(wants_desirable),
        "fixed_roots": [0.0] if args.integrator else [],
        "a_c": None if args.Ac is None else _real_list(args.Ac, "--Ac"),
        "poles": None if args.poles is None else _complex_list(args.poles, "--poles"),
        "char_poly": None if args.char_poly is None else _real_list(args.char_poly, "--E"),
        "margin": 0.0 if args.margin is None else _non_negative(args.margin, "--margin"),
    }


def _plant_from_args(args) -> tuple[str, de.Plant, de.Rational | None]:
    forms = [
        name
        for name, given in (
            ("--g1/--g2", args.g1 is not None or args.g2 is not None),
            ("--K/--J/--B", any(getattr(args, n) is not None for n in ("K", "J", "B"))),
            ("--linearise-at", args.linearise_at is not None),
        )
        if given
    ]
    if len(forms) > 1:
        raise UsageError(f"choose one form of the plant, not {' and '.join(forms)}")
    if (args.scenario is not None or args.link is not None) and args.linearise_at is None:
        raise UsageError("--scenario and --link go with --linearise-at Q0")
    if forms == ["--g1/--g2"]:
        plant = de.Plant(_rational(args.g1 or "1/1", "--g1"), _rational(args.g2 or "1/1", "--g2"))
        return "command line: G1, G2 given", plant, None
    if forms == ["--linearise-at"]:
        return _linearised_scenario_link(args)
    k = _number(args.K, "--K", de.TABLE_I_K_NM_PER_A)
    j = _number(args.J, "--J", de.TABLE_I_J_KGM2)
    b = _number(args.B, "--B", de.TABLE_I_B_NMS_PER_RAD)
    return f"command line: link K = {k:g}, J = {j:g}, B = {b:g}", de.link_plant(k, j, b), None


def _linearised_scenario_link(args) -> tuple[str, de.Plant, de.Rational]:
    from dedc_hil.config import load_scenario

    if args.scenario is None:
        raise UsageError("--linearise-at needs --scenario FILE (and --link N)")
    q0_rad = _real(_complex(args.linearise_at, "--linearise-at"), "--linearise-at")
    scenario = load_scenario(args.scenario)
    n = _link_number(args)
    if not 1 <= n <= scenario.n_links:
        raise UsageError(f"--link {n}: {args.scenario} has links 1..{scenario.n_links}")
    link = scenario.plant.links[n - 1]
    plant = de.linearised_link(link.K, link.J, link.B, link.mass_kg, link.lever_m, q0_rad)
    desired = scenario.controller.desired_model
    desired = desired[n - 1] if isinstance(desired, tuple) else desired
    model = de.link_plant(desired.K, desired.J, desired.B, "desired model G*").g
    case = (
        f"{args.scenario} link {n} (K = {link.K:g}, J = {link.J:g}, B = {link.B:g}, "
        f"{link.mass_kg:g} kg on {link.lever_m:g} m) linearised at q0 = {q0_rad:g} rad; "
        f"G* = its desired_model (K = {desired.K:g}, J = {desired.J:g}, B = {desired.B:g})"
    )
    return case, plant, model


def _link_number(args) -> int:
    """--link, 1-based (default 1)."""
    return 1 if args.link is None else int(_real(_complex(args.link, "--link"), "--link"))


def _model_from_args(args) -> de.Rational | None:
    if args.model_g1 is None and args.model_g2 is None:
        return None
    g1 = _rational(args.model_g1 or "1/1", "--model-g1")
    g2 = _rational(args.model_g2 or "1/1", "--model-g2")
    return g1 * g2


def _rational(text: str, option: str) -> de.Rational:
    num_text, slash, den_text = text.partition("/")
    num = _real_list(num_text, option)
    den = _real_list(den_text, option) if slash else [1.0]
    try:
        return de.Rational.of(num, den, option)
    except de.DesignError as exc:
        raise UsageError(str(exc)) from None


def _real_list(text: str, option: str) -> list[float]:
    return [_real(c, option) for c in _complex_list(text, option)]


def _non_negative(text: str, option: str) -> float:
    value = _real(_complex(str(text), option), option)
    if not (np.isfinite(value) and value >= 0):
        raise UsageError(f"{option} must be a number >= 0, got {text!r}")
    return value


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


# ---------------------------------------------------------------------------------------------
# output


def _as_text(request, design: de.DEDesign, discrete, slowest, pd=None) -> str:
    zeros, poles, gain = design.zpk()
    plant = design.plant
    g = plant.g
    lines = [
        "DE controller design by affine parameterisation (paper Section IV)",
        f"case             : {request['case']}",
        f"plant G1(s)      : {format_ratio(plant.g1)}",
        f"plant G2(s)      : {format_ratio(plant.g2)}",
        "plant G(s)       : "
        + format_factored(design.plant_num[0], de_roots(g.num), de_roots(g.den)),
        "model G*(s)      : "
        + ("= G (matched)" if design.shaping_error is None else format_ratio(design.model)),
        f"desirable region : {de.region_text(design.margin_sigma)}",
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
        f"Q(s) = C/(1+G C) : ({format_poly(design.q_num)}) / ({format_poly(design.q_den)})",
        f"closed-loop poles of 1 + C G (continuous): {format_roots(design.closed_loop_poles)}",
        "",
        "checks (roots coincide within "
        f"{de.COINCIDE_REL_TOL:g} relative; on the boundary within {de.AXIS_REL_TOL:g}):",
    ]
    lines += [f"  [{'pass' if c.passed else 'FAIL'}] {c.name}: {c.detail}" for c in design.checks]
    lines += ["", "sensitivities (poles; peak over w >= 0):"]
    for key, r in design.sensitivities.items():
        lines.append(f"  {key:4}= {r.equation}: {_stability_text(r)}; peak {_peak_text(r)}")
        lines.append(f"        poles {format_roots(r.poles) or 'none'}")
    m = design.margins
    lines += [
        "",
        "margins of the loop C G:",
        f"  gain margin  : {_gain_margin_text(m)}",
        f"  phase margin : {_phase_margin_text(m)}",
        f"  min |1 + C G|: {m.stability_margin:.4g} (= 1/Ms)",
        "",
        "shaping error (23) E/U = (G* - G)/(1 + G C): " + _shaping_text(design.shaping_error),
        "",
        f"discrete at {discrete.rate_hz:g} Hz (C by Tustin, G by exact ZOH):",
        f"  poles in z : {format_roots(discrete.poles, digits=8)}",
        f"  max |z|    : {discrete.max_abs_z:.8f}",
        f"  stable     : {'yes' if discrete.stable else 'no'}",
        f"slowest stable rate: {format_slowest(slowest)}",
    ]
    if pd is None:
        lines.append(
            "  (of the DE loop 1 + C G alone; the loop a run closes has the PD around it: "
            "--pd KP,KD or --scenario checks that one too)"
        )
        return "\n".join(lines)
    kp, kd, source, loop, loop_slowest = pd
    lines += [
        "",
        f"with the PD kp {kp:g} A/rad, kd {kd:g} A s/rad ({source}): the loop a run closes, "
        "1 + G ((1 + C G*) P + C), P = kp + kd (1 - 1/z) / T:",
        f"  max |z| at {loop.rate_hz:g} Hz: {loop.max_abs_z:.8f}",
        f"  stable     : {'yes' if loop.stable else 'no'}",
        f"slowest stable rate with the PD: {format_slowest(loop_slowest)}",
    ]
    return "\n".join(lines)


def de_roots(poly) -> np.ndarray:
    return np.roots(poly) if len(poly) > 1 else np.zeros(0)


def format_ratio(r: de.Rational) -> str:
    num, den = format_poly(r.num), format_poly(r.den)
    if len(r.den) == 1 and r.den[0] == 1.0:
        return num
    return f"{num if len(r.num) == 1 else f'({num})'} / ({den})"


def _stability_text(r: de.Response) -> str:
    if r.stable:
        return "stable"
    if r.model_poles.size and r.stable_except_model_poles:
        return f"stable apart from the poles of G* ({format_roots(r.model_poles)})"
    return "NOT stable"


def _peak_text(r: de.Response) -> str:
    if r.peak is None:
        return f"unbounded (pole at w = {r.peak_rad_s:g} rad/s)"
    where = "w -> inf" if r.peak_rad_s == float("inf") else f"w = {r.peak_rad_s:.4g} rad/s"
    return f"{r.peak:.4g} ({20 * np.log10(r.peak):.2f} dB) at {where}"


def _gain_margin_text(m: de.Margins) -> str:
    if not np.isfinite(m.gain):
        return "inf (C G never crosses the negative real axis)"
    return f"{m.gain:.4g} ({m.gain_db:.2f} dB) at {m.phase_crossover_rad_s:.4g} rad/s" + (
        " (below 1: the loop goes unstable if the gain falls by this factor)" if m.gain < 1 else ""
    )


def _phase_margin_text(m: de.Margins) -> str:
    if not np.isfinite(m.phase_deg):
        return "inf (|C G| never crosses 1)"
    return f"{m.phase_deg:.2f} deg at {m.gain_crossover_rad_s:.4g} rad/s"


def _shaping_text(e: de.Response | None) -> str:
    if e is None:
        return "0 (G = G*)"
    dc = e.at(0.0) if e.stable else None
    return (
        f"{_stability_text(e)}, peak {_peak_text(e)}"
        + (f", step response settles at {dc.real:.4g}" if dc is not None else "")
        + f"; poles {format_roots(e.poles)}"
    )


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
    if abs(z) <= 1e-9:
        return "0"  # a computed integrator (1e-12 from rounding) reads as what it is
    if abs(z.imag) <= 1e-9 * max(1.0, abs(z)):
        return f"{z.real:.{digits}g}"
    sign = "+" if z.imag >= 0 else "-"
    return f"{z.real:.{digits}g}{sign}{abs(z.imag):.{digits}g}j"


def _pairs(roots) -> list[list[float]]:
    return [[float(r.real), float(r.imag)] for r in np.asarray(roots, dtype=complex)]


def _number_or_inf(x: float | None):
    """JSON has no infinity: write it as the string "inf" (null stays null)."""
    if x is None:
        return None
    return float(x) if np.isfinite(x) else "inf"


def _response_json(r: de.Response) -> dict:
    return {
        "equation": r.equation,
        "num": r.num.tolist(),
        "den": r.den.tolist(),
        "poles": _pairs(r.poles),
        "stable": r.stable,
        "model_poles": _pairs(r.model_poles),
        "stable_except_model_poles": r.stable_except_model_poles,
        "peak": _number_or_inf(r.peak),
        "peak_rad_s": _number_or_inf(r.peak_rad_s),
    }


def as_json(request, design: de.DEDesign, discrete, slowest, pd=None) -> dict:
    zeros, poles, gain = design.zpk()
    checks = {c.name: c.passed for c in design.checks}
    m = design.margins
    return {
        "schema": JSON_SCHEMA,
        "C": {"num": design.num.tolist(), "den": design.den.tolist()},
        "closed_loop_poles": _pairs(design.closed_loop_poles),
        "theorem1": {
            "i": checks["Theorem 1 (i)"],
            "ii": checks["Theorem 1 (ii)"],
            "iii": checks["Theorem 1 (iii)"],
        },
        "remark41": checks["Remark 4.1"],
        "margins": {
            "gain": _number_or_inf(m.gain),
            "gain_db": _number_or_inf(m.gain_db),
            "phase_crossover_rad_s": m.phase_crossover_rad_s,
            "phase_deg": _number_or_inf(m.phase_deg),
            "gain_crossover_rad_s": m.gain_crossover_rad_s,
            "stability_margin": m.stability_margin,
            "all_gains": list(m.all_gains),
            "all_phases_deg": list(m.all_phases_deg),
        },
        "sensitivities": {k: _response_json(r) for k, r in design.sensitivities.items()},
        "shaping_error": None
        if design.shaping_error is None
        else _response_json(design.shaping_error),
        "case": request["case"],
        "complex_format": "[re, im]",
        "plant": {
            "g1": {"num": design.plant.g1.num.tolist(), "den": design.plant.g1.den.tolist()},
            "g2": {"num": design.plant.g2.num.tolist(), "den": design.plant.g2.den.tolist()},
            "poles": _pairs(de_roots(design.plant_den)),
            "zeros": _pairs(de_roots(design.plant_num)),
        },
        "model": {"num": design.model.num.tolist(), "den": design.model.den.tolist()},
        "margin_sigma": design.margin_sigma,
        "tolerances": {
            "coincide_rel": de.COINCIDE_REL_TOL,
            "boundary_rel": de.AXIS_REL_TOL,
            "identity_rel": de.IDENTITY_REL_TOL,
            "cancel_match_rel": de.MATCH_REL_TOL,
        },
        "cancelled_poles": _pairs(design.cancelled_poles),
        "cancelled_zeros": _pairs(design.cancelled_zeros),
        "A_c": design.a_c.tolist(),
        "wanted_poles": _pairs(design.wanted_poles),
        "E": design.e_poly.tolist(),
        "L": design.l_poly.tolist(),
        "P": design.p_poly.tolist(),
        "C_gain": gain,
        "C_zeros": _pairs(zeros),
        "C_poles": _pairs(poles),
        "C_factored": format_factored(gain, zeros, poles),
        "Q": {"num": design.q_num.tolist(), "den": design.q_den.tolist()},
        "checks": [{"name": c.name, "passed": c.passed, "detail": c.detail} for c in design.checks],
        "discrete": {
            "rate_hz": discrete.rate_hz,
            "c_num": discrete.c_num.tolist(),
            "c_den": discrete.c_den.tolist(),
            "plant_num": discrete.plant_num.tolist(),
            "plant_den": discrete.plant_den.tolist(),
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
        "with_pd": None if pd is None else _with_pd_json(*pd),
    }


def _with_pd_json(kp, kd, source, loop, loop_slowest) -> dict:
    return {
        "kp": kp,
        "kd": kd,
        "source": source,
        "poles": _pairs(loop.poles),
        "max_abs_z": loop.max_abs_z,
        "stable": loop.stable,
        "slowest_stable_rate_hz": loop_slowest.rate_hz,
    }


# ---------------------------------------------------------------------------------------------
# files: the scenario section and the plot


def write_de_section(path: Path, design: de.DEDesign, case: str) -> None:
    """``de: {compensate: true, C: {num, den}}`` as config/scenarios/*.yaml write it."""
    zeros, poles, gain = design.zpk()
    num = ", ".join(repr(float(c)) for c in design.num)
    den = ", ".join(repr(float(c)) for c in design.den)
    text = (
        "# controller.de of a scenario (paste under controller:), written by dedc-hil design\n"
        f"# case: {case}\n"
        f"# closed-loop poles of 1 + C G: {format_roots(design.closed_loop_poles)}\n"
        "de:\n"
        "  compensate: true       # U' = U + D_hat\n"
        f"  C: {{num: [{num}], den: [{den}]}}"
        f"   # {format_factored(gain, zeros, poles)}\n"
    )
    with output_errors(path, "--out"):
        path.write_text(text)


def plot_design(design: de.DEDesign, path: Path) -> None:
    """Bode magnitudes of S, T and C G; the step response of the shaping error (23)."""
    from matplotlib.figure import Figure  # lazily: the service never draws
    from scipy import signal

    g = design.plant.g
    loop_num, loop_den = np.polymul(design.num, g.num), np.polymul(design.den, g.den)
    w = de.sensitivities.frequency_grid(loop_num, loop_den)
    fig = Figure(figsize=(10, 4.5), layout="constrained")
    bode, step = fig.subplots(1, 2)
    curves = (
        ("|S| = |1/(1 + C G)|", design.sensitivities["So"].num, design.sensitivities["So"].den),
        ("|T| = |C G/(1 + C G)|", design.sensitivities["T"].num, design.sensitivities["T"].den),
        ("|C G|", loop_num, loop_den),
    )
    for label, num, den in curves:
        with np.errstate(divide="ignore"):
            mag = 20 * np.log10(np.abs(np.polyval(num, 1j * w) / np.polyval(den, 1j * w)))
        bode.semilogx(w, mag, label=label)
    bode.axhline(0.0, color="0.6", lw=0.8)
    bode.set(xlabel="w (rad/s)", ylabel="dB", title="DE loop 1 + C G")
    bode.legend()
    error = design.shaping_error
    if error is None:
        step.text(0.5, 0.5, "G = G*: no shaping error", ha="center", va="center")
        step.set_axis_off()
    else:
        slowest = min((abs(p.real) for p in error.poles if p.real < 0), default=1.0)
        t = np.linspace(0.0, min(10.0 / slowest, 1e3), 2000)
        t, y = signal.step((error.num, error.den), T=t)
        step.plot(t, y)
        step.set(xlabel="t (s)", ylabel="E (rad) per unit step of U", title="shaping error (23)")
    with output_errors(path, "--plot"):
        fig.savefig(path, dpi=110)
