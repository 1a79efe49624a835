"""DE controller design (paper Section IV): eq. (29), Theorem 1 errors, discrete check, CLI."""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
import pytest

from dedc_hil.analysis import design_args
from dedc_hil.control import design as de

K, J, B = de.TABLE_I_K_NM_PER_A, de.TABLE_I_J_KGM2, de.TABLE_I_B_NMS_PER_RAD
EQ29_NUM = np.polymul([1.8 * 80, 1.8 * 10], [1, 2])  # 1.8 (80 s + 10)(s + 2)
EQ29_DEN = np.array([1.0, 150.0, 0.0])  # s (s + 150)
ROUNDED_POLES = [-0.1253, -74.94 + 42.72j, -74.94 - 42.72j]
EXACT_CHAR_POLY = [1.0, 150.0, 7459.2, 932.4]


def eq29_from(**wanted) -> de.DEDesign:
    return de.design_link_de(K, J, B, cancel=[-2.0], integrator=True, **wanted)


def loop_poles(c_num, c_den) -> np.ndarray:
    """Poles of 1 + C G* computed from the raw link model, independent of the design code."""
    g_num, g_den = [K], [J, B, 0.0]
    char = np.polyadd(np.polymul(c_den, g_den), np.polymul(c_num, g_num))
    return np.sort_complex(np.roots(char))


# --- eq. (29) --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "wanted", [{"poles": ROUNDED_POLES}, {"char_poly": EXACT_CHAR_POLY}], ids=["poles", "char"]
)
def test_eq29_reproduced_to_0p01_percent(wanted):
    design = eq29_from(**wanted)
    assert design.num == pytest.approx(EQ29_NUM, rel=1e-4)
    assert design.den == pytest.approx(EQ29_DEN, rel=1e-4, abs=1e-9)
    assert EQ29_NUM == pytest.approx([144.0, 306.0, 36.0])


def test_exact_char_poly_gives_eq29_to_rounding():
    design = de.paper_eq29_design()
    np.testing.assert_allclose(design.num, EQ29_NUM, rtol=1e-12)
    np.testing.assert_allclose(design.den, EQ29_DEN, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "wanted", [{"poles": ROUNDED_POLES}, {"char_poly": EXACT_CHAR_POLY}], ids=["poles", "char"]
)
def test_closed_loop_poles_are_wanted_plus_cancelled(wanted):
    design = eq29_from(**wanted)
    expected = np.sort_complex(np.append(design.wanted_poles, -2.0))
    np.testing.assert_allclose(loop_poles(design.num, design.den), expected, rtol=1e-8)
    np.testing.assert_allclose(np.sort_complex(design.closed_loop_poles), expected, rtol=1e-8)


def test_paper_poles_are_those_of_the_paper_char_poly():
    np.testing.assert_allclose(
        np.sort_complex(de.paper_eq29_design().wanted_poles),
        np.sort_complex(ROUNDED_POLES),
        rtol=1e-3,
    )


def test_every_check_passes_for_eq29():
    checks = {c.name: c.passed for c in de.paper_eq29_design().checks}
    assert set(checks) >= {
        "Theorem 1 (i)",
        "Theorem 1 (ii)",
        "Theorem 1 (iii)",
        "C(s) proper",
        "closed-loop poles",
        "Remark 4.1",
    }
    assert all(checks.values())


def test_q_is_c_over_one_plus_gc():
    design = de.paper_eq29_design()
    for s in (0.3j, 1 + 2j, -5 + 40j, 300.0):
        c = np.polyval(design.num, s) / np.polyval(design.den, s)
        g = K / np.polyval([J, B, 0.0], s)
        q = np.polyval(design.q_num, s) / np.polyval(design.q_den, s)
        assert q == pytest.approx(c / (1 + g * c), rel=1e-10)


def test_degree_rules_more_poles_give_strictly_proper_c():
    design = eq29_from(poles=[-1.0, -20.0, -30.0, -40.0])
    assert len(design.num) < len(design.den)
    expected = np.sort_complex(np.array([-1.0, -20.0, -30.0, -40.0, -2.0], dtype=complex))
    np.testing.assert_allclose(loop_poles(design.num, design.den), expected, rtol=1e-7)


def test_without_cancellation_or_integrator():
    design = de.design_link_de(K, J, B, poles=[-10.0, -20.0, -30.0])
    assert len(design.num) <= len(design.den)
    np.testing.assert_allclose(loop_poles(design.num, design.den), [-30.0, -20.0, -10.0], rtol=1e-8)


def test_stable_zero_can_be_cancelled_and_stays_a_loop_pole():
    model_num, model_den = [1.0, 1.0], np.polymul([1.0, 0.0], [1.0, 2.0])  # (s+1)/(s(s+2))
    design = de.design_de_controller(
        model_num, model_den, cancel=[-1.0], fixed_roots=[0.0], poles=[-5.0, -6.0, -7.0]
    )
    char = np.polyadd(np.polymul(design.den, model_den), np.polymul(design.num, model_num))
    np.testing.assert_allclose(np.sort_complex(np.roots(char)), [-7.0, -6.0, -5.0, -1.0], rtol=1e-7)


def test_design_is_frozen():
    design = de.paper_eq29_design()
    with pytest.raises(dataclasses.FrozenInstanceError):
        design.num = np.zeros(3)
    with pytest.raises(ValueError):
        design.num[0] = 1.0


# --- Theorem 1 and properness errors --------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "names"),
    [
        ({"cancel": [-2.0], "integrator": True, "poles": [0.5, -1.0, -3.0]}, "Theorem 1 (i)"),
        ({"cancel": [-2.0], "integrator": True, "poles": [0.0, -1.0, -3.0]}, "Theorem 1 (i)"),
        ({"cancel": [0.0], "integrator": True, "poles": [-1.0, -3.0, -4.0]}, "Theorem 1 (ii)"),
        ({"cancel": [-3.0], "integrator": True, "poles": [-1.0, -3.0, -4.0]}, "not a factor"),
        ({"cancel": [-2.0, -2.0], "integrator": True, "poles": [-1.0, -3.0]}, "not a factor"),
        ({"cancel": [-2.0], "integrator": True, "poles": [-1.0, -3.0]}, "at least 3"),
        ({"poles": [-1.0, -3.0]}, "at least 3"),
        ({"cancel": [-2.0], "integrator": True, "poles": [-1.0, -2 + 1j, -3.0]}, "conjugate"),
    ],
    ids=[
        "unstable-pole",
        "pole-on-axis",
        "cancel-unstable",
        "cancel-missing",
        "cancel-twice",
        "too-few-poles",
        "too-few-poles-plain",
        "no-conjugate",
    ],
)
def test_design_errors_name_the_condition(kwargs, names):
    with pytest.raises(de.DesignError, match=names.replace("(", r"\(").replace(")", r"\)")):
        de.design_link_de(K, J, B, **kwargs)


def test_improper_message_says_improper():
    with pytest.raises(de.DesignError, match="improper"):
        eq29_from(poles=[-1.0, -3.0])


def test_cancelling_unstable_zero_is_refused():
    model_num, model_den = [1.0, -1.0], np.polymul([1.0, 1.0], [1.0, 3.0])  # (s-1)/((s+1)(s+3))
    with pytest.raises(de.DesignError, match=r"Theorem 1 \(i\).*zero.*Remark 4.1"):
        de.design_de_controller(model_num, model_den, cancel=[1.0], poles=[-1.0, -2.0, -3.0])


def test_fixed_factor_on_a_model_zero_is_refused():
    model_num, model_den = [1.0, 0.0], np.polymul([1.0, 1.0], [1.0, 3.0])  # s/((s+1)(s+3))
    with pytest.raises(de.DesignError, match="share the root"):
        de.design_de_controller(model_num, model_den, fixed_roots=[0.0], poles=[-1, -2, -3, -4])


def test_design_error_is_a_value_error():
    assert issubclass(de.DesignError, ValueError)


# --- discrete check -------------------------------------------------------------------------


def test_eq29_stable_at_1khz_and_unstable_at_10hz():
    design = de.paper_eq29_design()
    at_1khz = design.discrete(1000.0)
    assert at_1khz.stable and at_1khz.max_abs_z < 1.0
    assert at_1khz.max_abs_z == pytest.approx(np.exp(-0.1253e-3), abs=1e-6)
    assert not design.discrete(10.0).stable


def test_zoh_model_has_the_exact_discrete_poles():
    check = de.paper_eq29_design().discrete(1000.0)
    np.testing.assert_allclose(
        np.sort(np.roots(check.plant_den).real), [np.exp(-2.0 * 1e-3), 1.0], rtol=1e-12
    )


def test_slowest_stable_rate_brackets_the_transition():
    design = de.paper_eq29_design()
    slowest = design.slowest_stable_rate(1000.0)
    r = slowest.rate_hz
    assert r is not None and 1.0 < r < 1000.0
    assert design.discrete(1.02 * r).stable
    assert not design.discrete(0.98 * r).stable
    lo, hi = slowest.bracket_hz
    assert hi / lo - 1.0 <= 1e-2


def test_slowest_rate_takes_the_last_transition_when_not_monotone():
    def islands(rate_hz: float) -> bool:
        return 2.0 <= rate_hz <= 3.0 or rate_hz >= 50.0

    slowest = de.slowest_stable_rate(islands, 1000.0, low_hz=1.0)
    assert slowest.rate_hz == pytest.approx(50.0, rel=1e-2)
    assert slowest.stable_islands_below


def test_slowest_rate_none_when_unstable_at_the_rate():
    assert de.paper_eq29_design().slowest_stable_rate(10.0, low_hz=1.0).rate_hz is None


def test_bad_rate_is_a_design_error():
    with pytest.raises(de.DesignError, match="rate"):
        de.paper_eq29_design().discrete(0.0)


# --- CLI ------------------------------------------------------------------------------------


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="dedc-hil")
    design_args.register(parser.add_subparsers(dest="command"))
    return parser.parse_args(["design", *argv])


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    args = parse(argv)
    code = args.func(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_default_prints_eq29(capsys):
    code, out, err = run_cli([], capsys)
    assert code == 0 and err == ""
    assert "144 s^2 + 306 s + 36" in out
    assert "s^2 + 150 s" in out
    assert "(s + 2)" in out and "s (s + 150)" in out
    assert "stable     : yes" in out
    assert "slowest stable rate" in out
    assert "[FAIL]" not in out and out.count("[pass]") == 6


def test_cli_full_command_line(capsys):
    code, out, _ = run_cli(
        [
            "--K",
            "0.0259",
            "--J",
            "0.0005",
            "--B",
            "0.001",
            "--cancel",
            "-2",
            "--integrator",
            "--poles",
            "-0.1253,-74.94+42.72j,-74.94-42.72j",
            "--rate",
            "1000",
        ],
        capsys,
    )
    assert code == 0
    assert "144.011 s^2 + 306.022 s + 35.9984" in out


def test_cli_json(capsys):
    code, out, _ = run_cli(
        ["--cancel", "-2", "--integrator", "--char-poly", "1,150,7459.2,932.4", "--json"], capsys
    )
    assert code == 0
    report = json.loads(out)
    assert report["schema"] == "dedc-hil.design/2"
    assert report["C"]["num"] == pytest.approx([144.0, 306.0, 36.0])
    assert report["C"]["den"] == pytest.approx([1.0, 150.0, 0.0])
    assert report["theorem1"] == {"i": True, "ii": True, "iii": True}
    assert report["remark41"] is True
    assert report["discrete"]["stable"] is True
    assert 1.0 < report["slowest_stable_rate"]["rate_hz"] < 1000.0
    assert all(check["passed"] for check in report["checks"])


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--cancel", "-2", "--integrator", "--poles", "0.5,-1,-3"], "Theorem 1 (i)"),
        (["--cancel", "0", "--integrator", "--poles", "-1,-3,-4"], "Theorem 1 (ii)"),
        (["--cancel", "-3", "--integrator", "--poles", "-1,-3,-4"], "not a factor"),
        (["--cancel", "-2", "--integrator", "--poles", "-1,-3"], "at least 3"),
        (["--K", "abc", "--poles", "-1,-2,-3"], "--K"),
        (["--J", "-1", "--poles", "-1,-2,-3"], "plant: J must be > 0"),  # not "model:"
        (["--pd", "0,1"], "--pd: expected KP,KD with KP > 0"),
        (["--integrator"], "--poles or --E"),
        (["--rate", "-5"], "--rate"),
    ],
)
def test_cli_bad_input_one_line_exit_2(argv, needle, capsys):
    code, out, err = run_cli(argv, capsys)
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("dedc-hil design: ")
    assert needle in err


def test_cli_argparse_errors_are_one_line_exit_2(capsys):
    with pytest.raises(SystemExit) as exit_info:
        parse(["--rate"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("dedc-hil design: ")
