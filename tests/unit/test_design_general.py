"""Section IV in general: unstable and non-minimum-phase plants, sensitivities, margins, CLI.

Closed loops are recomputed here from the raw plant coefficients, and cross-checked with
python-control (the `control` package of the test extra).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from dedc_hil import cli, config
from dedc_hil.control import design as de

ROOT = Path(__file__).resolve().parents[2]
FIG10C = ROOT / "config" / "scenarios" / "fig10c_consensus_de.yaml"
UNSTABLE_SCENARIO = ROOT / "config" / "scenarios" / "fig10_link2_unstable_de.yaml"

# Fig. 10's link 2 (Table II, B from Table I) with its 0.165 kg on 5 cm, linearised at 1 rad.
K2, J2, B2, M2, L2, Q0 = 0.0259, 0.0004, 0.001, 0.165, 0.05, 1.0
STIFF = M2 * 9.80665 * L2 * math.sin(Q0)  # m g l sin q0, N·m/rad
RAW_G_NUM, RAW_G_DEN = [K2], [J2, B2, -STIFF]
UNSTABLE_POLES = [-40.0, -60 + 30j, -60 - 30j]
UNSTABLE_ARGS = [
    "--linearise-at", "1", "--scenario", str(FIG10C), "--link", "2",
    "--cancel", "desirable", "--integrator", "--poles", "-40,-60+30j,-60-30j",
]  # fmt: skip

# Non-minimum phase: G1 = (5 - s)/(s + 5) (a right-half-plane zero at +5), G2 = 1/(s (s + 3)).
NMP_G1, NMP_G2 = (
    de.Rational.of([-1.0, 5.0], [1.0, 5.0], "G1"),
    de.Rational.of([1.0], [1, 3, 0], "G2"),
)
NMP_POLES = [-1.0, -2.0, -3 + 1j, -3 - 1j]


def unstable_design() -> de.DEDesign:
    plant = de.linearised_link(K2, J2, B2, M2, L2, Q0)
    model = de.link_plant(0.0259, 0.0005, 0.001).g  # fig10c's desired_model
    return de.design_de(
        plant, model=model, cancel_desirable=True, fixed_roots=[0.0], poles=UNSTABLE_POLES
    )


def nmp_design() -> de.DEDesign:
    return de.design_de(
        de.Plant(NMP_G1, NMP_G2), cancel_desirable=True, fixed_roots=[0.0], poles=NMP_POLES
    )


def raw_loop_roots(c_num, c_den, g_num, g_den) -> np.ndarray:
    """Roots of 1 + C G from the raw coefficients, independent of the design code."""
    char = np.polyadd(np.polymul(c_den, g_den), np.polymul(c_num, g_num))
    return np.sort_complex(np.roots(char))


def contains(roots, wanted, rel=1e-6) -> bool:
    pool = list(roots)
    for w in wanted:
        i = int(np.argmin([abs(r - w) for r in pool]))
        if abs(pool[i] - w) > rel * max(1.0, abs(w)):
            return False
        pool.pop(i)
    return True


CASES = {
    "unstable": (unstable_design, RAW_G_NUM, RAW_G_DEN, UNSTABLE_POLES),
    "nmp": (nmp_design, np.polymul([-1.0, 5.0], [1.0]), np.polymul([1, 5.0], [1, 3, 0]), NMP_POLES),
}


# --- the plants themselves ----------------------------------------------------------------


def test_loaded_link_at_1_rad_has_a_right_half_plane_pole():
    poles = np.roots(de.linearised_link(K2, J2, B2, M2, L2, Q0).g.den)
    closed_form = (-B2 + math.sqrt(B2**2 + 4 * J2 * STIFF)) / (2 * J2)
    assert max(poles.real) == pytest.approx(closed_form, rel=1e-12)
    assert 11.0 < closed_form < 13.5  # "an unstable pole near +13 rad/s" (issue 18): 11.86


# --- design on unstable and non-minimum-phase plants ---------------------------------------


@pytest.mark.parametrize("case", sorted(CASES))
def test_loop_is_stable_with_the_requested_poles(case):
    make, g_num, g_den, wanted = CASES[case]
    design = make()
    roots = raw_loop_roots(design.num, design.den, g_num, g_den)
    assert all(r.real < 0 for r in roots)
    assert contains(roots, wanted)
    assert len(design.num) <= len(design.den)  # proper


@pytest.mark.parametrize("case", sorted(CASES))
def test_no_undesirable_cancellation(case):
    make, g_num, g_den, _ = CASES[case]
    design = make()
    bad_poles = [p for p in np.roots(g_den) if p.real >= 0]
    bad_zeros = [z for z in np.roots(g_num) if z.real >= 0] if len(g_num) > 1 else []
    assert bad_poles or bad_zeros  # the case has something to protect
    for z in np.roots(design.num):
        assert all(abs(z - p) > 1e-3 * max(1.0, abs(p)) for p in bad_poles)
    for p in np.roots(design.den):
        assert all(abs(p - z) > 1e-3 * max(1.0, abs(z)) for z in bad_zeros)
    assert design.check("Remark 4.1")
    assert all(design.check(f"Theorem 1 ({n})") for n in ("i", "ii", "iii"))


def test_eq29s_to_keeps_the_models_integrator_exactly():
    """G = G* for eq. (29): To = G has the link's integrator. After the cancellation it came
    out at -1.2e-9, past the axis tolerance, and To was reported stable with a 2.14e10 peak;
    the model's own roots are taken as they are: not stable, stable apart from them,
    unbounded at w = 0 (as the same C entered by --E already said)."""
    to = de.paper_eq29_design().sensitivities["To"]
    assert not to.stable and to.stable_except_model_poles
    assert to.peak is None and to.peak_rad_s == 0.0
    assert sorted(complex(p).real for p in to.model_poles) == [-2.0, 0.0]


@pytest.mark.parametrize("case", sorted(CASES))
def test_four_sensitivities_are_stable_and_what_they_say(case):
    design = CASES[case][0]()
    s = design.sensitivities
    for key in ("So", "Sio", "Suo", "T"):
        assert s[key].stable, key
        assert all(p.real < 0 for p in s[key].poles)
    assert s["To"].stable_except_model_poles  # To keeps G*'s own poles (integrator)
    c = lambda x: np.polyval(design.num, x) / np.polyval(design.den, x)  # noqa: E731
    g, g2, gm = design.plant.g, design.plant.g2, design.model
    for x in (0.7j, 3 + 5j, -1 + 20j, 200j):
        loop = 1 + g.at(x) * c(x)
        assert s["So"].at(x) == pytest.approx(-1 / loop, rel=1e-7)
        assert s["Sio"].at(x) == pytest.approx(-g2.at(x) / loop, rel=1e-7)
        assert s["Suo"].at(x) == pytest.approx(-c(x) / loop, rel=1e-7)
        assert s["To"].at(x) == pytest.approx(g.at(x) * (1 + gm.at(x) * c(x)) / loop, rel=1e-7)
    assert s["So"].peak >= 1.0  # Bode's integral: |S| > 1 somewhere
    assert s["So"].peak == pytest.approx(1 / design.margins.stability_margin, rel=1e-6)


def test_nmp_zero_stays_a_zero_of_t():
    design = nmp_design()
    assert abs(design.sensitivities["T"].at(5.0)) < 1e-9  # the RHP zero cannot be moved


def test_shaping_error_for_the_mismatched_plant_is_eq23():
    design = unstable_design()
    error = design.shaping_error
    assert error is not None and error.stable
    g, gm = design.plant.g, design.model
    for x in (0.3j, 2 + 1j, 40j):
        c = np.polyval(design.num, x) / np.polyval(design.den, x)
        assert error.at(x) == pytest.approx((gm.at(x) - g.at(x)) / (1 + g.at(x) * c), rel=1e-7)
    assert nmp_design().shaping_error is None  # matched: E = 0


def test_a_foreign_c_is_judged_eq29_on_the_unstable_link():
    plant = de.linearised_link(K2, J2, B2, M2, L2, Q0)
    checks = {c.name: c for c in de.theorem1_checks(plant, np.array([144.0, 306, 36]),
                                                    np.array([1.0, 150, 0]), 0.0)}  # fmt: skip
    assert not checks["Theorem 1 (i)"].passed  # 1 + C G has poles at +0.30 +- 0.39j
    roots = raw_loop_roots([144.0, 306, 36], [1.0, 150, 0], RAW_G_NUM, RAW_G_DEN)
    assert max(roots.real) > 0


def test_margin_sigma_moves_the_desirable_region():
    plant = de.linearised_link(K2, J2, B2, M2, L2, Q0)
    # with sigma = 20 the stable pole at -14.36 is undesirable: not cancelled, one pole more
    design = de.design_de(
        plant, cancel_desirable=True, fixed_roots=[0.0], poles=[-30, -40, -50, -60],
        margin_sigma=20.0,
    )  # fmt: skip
    assert design.cancelled_poles.size == 0
    assert contains(
        raw_loop_roots(design.num, design.den, RAW_G_NUM, RAW_G_DEN), [-30, -40, -50, -60]
    )
    with pytest.raises(de.DesignError, match=r"Theorem 1 \(i\).*-15"):
        de.design_de(plant, fixed_roots=[0.0], poles=[-15, -40, -50, -60], margin_sigma=20.0)


# --- python-control agrees -----------------------------------------------------------------


@pytest.mark.parametrize("case", [*sorted(CASES), "eq29"])
def test_python_control_agrees_on_poles_and_margins(case):
    import control  # the test extra's (pyproject.toml): missing, the test fails, not skips
    if case == "eq29":
        design, g_num, g_den = de.paper_eq29_design(), [0.0259], [0.0005, 0.001, 0.0]
    else:
        make, g_num, g_den, _ = CASES[case]
        design = make()
    loop = control.tf(list(design.num), list(design.den)) * control.tf(list(g_num), list(g_den))
    theirs = np.sort_complex(control.poles(control.feedback(loop, 1)))
    ours = np.sort_complex(design.closed_loop_poles)
    assert len(theirs) == len(ours)
    for a, b in zip(ours, theirs, strict=True):
        assert abs(a - b) <= 1e-6 * abs(b)
    gm, pm, wcg, wcp = control.margin(loop)
    m = design.margins
    if np.isinf(gm):
        assert np.isinf(m.gain)
    else:
        assert m.gain == pytest.approx(gm, rel=1e-6)
        assert m.phase_crossover_rad_s == pytest.approx(wcg, rel=1e-6)
    assert m.phase_deg == pytest.approx(pm, rel=1e-6)
    assert m.gain_crossover_rad_s == pytest.approx(wcp, rel=1e-6)


def test_the_loop_with_the_pd_is_python_controls(capsys):
    """The unstable link's design with fig10c's PD (the scenario's, for --link 2): the loop
    as the core runs it, each block once (P = kp + kd (1 - 1/z)/T on e = r - y, G* by ZOH on
    its output U, C by Tustin on G* U - y, u = U + D_hat, the ZOH plant), interconnected by
    python-control, has our largest pole at 1000 and at 45 Hz. Its slowest stable rate
    (49.25 Hz) lies above the DE loop's alone (40.98 Hz): with G not G* the loop does not
    factor. `simulate` of fig10_link2_unstable_de agrees (48.08 Hz: 138 cycles at the 8 A
    limit, tracking error 0.079 rad; 50 and 52 Hz: none, 0.05 rad)."""
    import control

    for rate_hz in (1000.0, 45.0):
        code, out, _ = run_main([*UNSTABLE_ARGS, "--rate", str(rate_hz), "--json"], capsys)
        assert code == 0
        report = json.loads(out)
        pd = report["with_pd"]
        assert pd["source"].endswith("fig10c_consensus_de.yaml's controller.pd")
        assert (pd["kp"], pd["kd"]) == (7.722, 0.7336)
        t = 1.0 / rate_hz

        def block(num, den, method, name, inp, outp, t=t):
            tf = control.c2d(control.tf(num, den), t, method)
            return control.ss(tf, name=name, inputs=inp, outputs=outp)

        g1, g2 = report["plant"]["g1"], report["plant"]["g2"]
        plant_num, plant_den = np.polymul(g1["num"], g2["num"]), np.polymul(g1["den"], g2["den"])
        blocks = [
            block(plant_num, plant_den, "zoh", "G", "u", "y"),
            block(report["model"]["num"], report["model"]["den"], "zoh", "S", "U", "m"),
            block(report["C"]["num"], report["C"]["den"], "tustin", "C", "v", "dh"),
            control.ss(
                control.tf([pd["kp"] + pd["kd"] / t, -pd["kd"] / t], [1.0, 0.0], t),
                name="P", inputs="e", outputs="U",
            ),
            control.summing_junction(["r", "-y"], "e", dt=t),
            control.summing_junction(["m", "-y"], "v", dt=t),
            control.summing_junction(["U", "dh"], "u", dt=t),
        ]  # fmt: skip
        loop = control.interconnect(blocks, inplist="r", outlist="y")
        theirs = np.abs(control.poles(loop))
        assert loop.nstates == len(pd["poles"]) == 7
        assert pd["max_abs_z"] == pytest.approx(theirs.max(), rel=1e-6), rate_hz
        assert pd["stable"] == (rate_hz == 1000.0)
        if rate_hz == 1000.0:
            assert pd["slowest_stable_rate_hz"] == pytest.approx(49.25, abs=0.01)
            assert report["slowest_stable_rate"]["rate_hz"] == pytest.approx(40.98, abs=0.01)
        else:  # 45 Hz: the DE loop alone is stable, the run's loop is not
            assert report["discrete"]["stable"] and not pd["stable"]


# --- command line ---------------------------------------------------------------------------


def run_main(argv, capsys) -> tuple[int, str, str]:
    code = cli.main(["design", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_unstable_json_shape(capsys):
    code, out, err = run_main([*UNSTABLE_ARGS, "--json"], capsys)
    assert code == 0 and err == ""
    report = json.loads(out)
    assert report["schema"] == "dedc-hil.design/2"
    assert set(report) >= {
        "C", "closed_loop_poles", "theorem1", "remark41", "margins", "sensitivities",
    }  # fmt: skip
    assert set(report["C"]) == {"num", "den"}
    assert report["theorem1"] == {"i": True, "ii": True, "iii": True}
    assert report["remark41"] is True
    poles = [complex(re, im) for re, im in report["closed_loop_poles"]]
    assert contains(poles, UNSTABLE_POLES) and all(p.real < 0 for p in poles)
    assert set(report["sensitivities"]) == {"To", "So", "Sio", "Suo", "T"}
    assert all(report["sensitivities"][k]["stable"] for k in ("So", "Sio", "Suo", "T"))
    assert 0 < report["margins"]["gain"] < 1  # an unstable open loop: gain may not fall
    assert report["margins"]["phase_deg"] > 30
    assert report["shaping_error"]["stable"] is True


def test_cli_out_writes_a_de_section_the_schema_accepts(tmp_path, capsys):
    out_file = tmp_path / "de.yaml"
    code, _, _ = run_main([*UNSTABLE_ARGS, "--out", str(out_file)], capsys)
    assert code == 0
    section = config.from_mapping(
        config.DisturbanceEstimator, yaml.safe_load(out_file.read_text())["de"]
    )
    design = unstable_design()
    assert section.compensate is True
    assert list(section.C.num) == design.num.tolist()
    assert list(section.C.den) == design.den.tolist()


def test_shipped_unstable_scenario_carries_this_design():
    scenario = config.load_scenario(UNSTABLE_SCENARIO)
    design = unstable_design()
    np.testing.assert_allclose(scenario.controller.de.C.num, design.num, rtol=1e-12)
    np.testing.assert_allclose(scenario.controller.de.C.den, design.den, rtol=1e-12, atol=1e-12)
    link = scenario.plant.links[0]
    assert (link.K, link.J, link.B, link.mass_kg, link.lever_m) == (K2, J2, B2, M2, L2)


def test_cli_plot_writes_a_png(tmp_path, capsys):
    png = tmp_path / "design.png"
    code, _, _ = run_main([*UNSTABLE_ARGS, "--plot", str(png)], capsys)
    assert code == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_design_does_not_import_matplotlib():
    code = (
        "import sys; import dedc_hil.analysis.design_cmd, dedc_hil.control.design; "
        "sys.exit('matplotlib' in sys.modules)"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_cli_general_g1_g2_is_the_nmp_design(capsys):
    code, out, _ = run_main(
        ["--g1", "-1,5/1,5", "--g2", "1/1,3,0", "--cancel", "desirable", "--integrator",
         "--poles", "-1,-2,-3+1j,-3-1j", "--json"],
        capsys,
    )  # fmt: skip
    assert code == 0
    report = json.loads(out)
    design = nmp_design()
    np.testing.assert_allclose(report["C"]["num"], design.num, rtol=1e-12)
    np.testing.assert_allclose(report["C"]["den"], design.den, rtol=1e-12)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        # the unstable pole of the loaded link: Theorem 1 forbids cancelling it
        (["--linearise-at", "1", "--scenario", str(FIG10C), "--link", "2", "--cancel", "11.8557",
          "--integrator", "--poles", "-40,-50,-60"], "Theorem 1 (ii)"),
        # the right-half-plane zero of G1
        (["--g1", "-1,5/1,5", "--g2", "1/1,3,0", "--cancel", "5", "--integrator",
          "--poles", "-1,-2,-3,-4"], "Theorem 1 (i)"),
        # a pole set of the wrong degree: C would be improper
        ([*UNSTABLE_ARGS[:-1], "-40,-60"], "improper controller"),
        (["--g1", "-1,5/1,5", "--g2", "1/1,3,0", "--integrator", "--poles", "-1,-2,-3"],
         "improper controller"),
        # a wanted pole outside the stated margin
        ([*UNSTABLE_ARGS, "--margin", "45"], "Theorem 1 (i)"),
        (["--g1", "1/1", "--K", "1", "--poles", "-1"], "choose one form of the plant"),
        (["--linearise-at", "1", "--poles", "-1,-2,-3"], "--scenario"),
        (["--g2", "1/0", "--poles", "-1"], "--g2"),
    ],
    ids=["cancel-unstable-pole", "cancel-rhp-zero", "too-few-poles", "too-few-poles-nmp",
         "outside-margin", "two-plants", "no-scenario", "bad-g2"],
)  # fmt: skip
def test_cli_requests_that_cannot_be_met_exit_2(argv, needle, capsys):
    code, out, err = run_main(argv, capsys)
    assert code == 2 and out == ""
    lines = err.splitlines()
    assert lines and all(line.startswith("dedc-hil design: ") for line in lines)
    assert any(needle in line for line in lines)


def test_every_failed_condition_is_its_own_line(capsys):
    # an unstable wanted pole and a cancellation Theorem 1 forbids, in one request
    code, _, err = run_main(
        ["--g1", "-1,5/1,5", "--g2", "1/1,3,0", "--cancel", "5", "--integrator",
         "--poles", "0.5,-2,-3,-4"],
        capsys,
    )  # fmt: skip
    assert code == 2
    lines = err.splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("dedc-hil design: Theorem 1 (i): E(s)")
    assert "cannot cancel the zero" in lines[1]


def test_subprocess_exit_code_and_eq29_numbers():
    proc = subprocess.run(
        [sys.executable, "-m", "dedc_hil.cli", "design"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0
    assert "144 s^2 + 306 s + 36" in proc.stdout
    assert "max |z|    : 0.99987469" in proc.stdout
    assert "slowest stable rate: 24.53 Hz" in proc.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "dedc_hil.cli", "design", "--cancel", "0", "--integrator",
         "--poles", "-1,-3,-4"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert bad.returncode == 2 and "Theorem 1 (ii)" in bad.stderr
