"""`dedc-hil identify` against the emulator's truth: identify_table2 through simulate (with
the bus quantisation), seeded random plants, and the refusals, through the command line."""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from dedc_hil import simulate
from dedc_hil.analysis import identify as idf
from dedc_hil.config import Plant, Scenario, from_mapping, load_scenario
from tests.unit.helpers import ROOT, SCENARIOS

G = 9.80665
IDENTIFY_TABLE2 = SCENARIOS / "identify_table2.yaml"
# the bounds of issue 16, relative to the truth
BOUNDS = {"K_over_J": 0.02, "B_over_J": 0.10, "gravity_over_J": 0.05}


def truth(link) -> dict[str, float]:
    return {
        "K_over_J": link.K / link.J,
        "B_over_J": link.B / link.J,
        "coulomb_over_J": link.coulomb_Nm / link.J,
        "gravity_over_J": link.mass_kg * G * link.lever_m / link.J,
    }


def check_against_truth(fit: dict, link) -> None:
    """Each bound of the issue, and each truth inside its reported 95 % interval."""
    for name, true in truth(link).items():
        lo, hi = fit["ci95"][name]
        assert lo <= true <= hi, (fit["link"], name, true, fit["ci95"][name])
        if name in BOUNDS and true != 0.0:
            assert abs(fit[name] / true - 1) < BOUNDS[name], (fit["link"], name, fit[name], true)


def dedc_hil(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dedc_hil.cli", *args], cwd=ROOT, capture_output=True, text=True
    )


@pytest.fixture(scope="module")
def table2_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("identify") / "sim.mcap"
    r = dedc_hil("simulate", str(IDENTIFY_TABLE2), "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


def test_identify_table2_from_simulate_within_the_bounds(table2_log, tmp_path):
    scenario = load_scenario(IDENTIFY_TABLE2)
    assert scenario.drive is not None  # positions and currents quantised as on the bus
    plant_yaml = tmp_path / "plant.yaml"
    r = dedc_hil("identify", str(table2_log), "--json", "--out", str(plant_yaml))
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["schema"] == "dedc-hil.identify/1"
    assert [f["link"] for f in report["links"]] == [1, 2, 3]
    for fit, link in zip(report["links"], scenario.plant.links, strict=True):
        check_against_truth(fit, link)
        assert fit["nrmse"] < 0.05, fit
        assert fit["physical"]["K_source"].startswith("the log's scenario")
    # the fragment is a plant a scenario can use, and its links carry the truth back
    data = yaml.safe_load(plant_yaml.read_text())
    plant = from_mapping(Plant, data["plant"], "plant")
    for got, want in zip(plant.links, scenario.plant.links, strict=True):
        assert got.K == want.K and got.lever_m == want.lever_m
        assert got.J == pytest.approx(want.J, rel=0.02)
        assert got.B == pytest.approx(want.B, rel=0.10)
        assert got.mass_kg == pytest.approx(want.mass_kg, rel=0.05, abs=1e-3)


def test_identify_table_output_and_given_k(table2_log):
    r = dedc_hil("identify", str(table2_log), "--K", "0.0159,0.0259,0.0459", "--after", "0.5")
    assert r.returncode == 0, r.stderr
    assert "fit 0.500-" in r.stdout and "with K = 0.0259 N·m/A from --K" in r.stdout
    bad = dedc_hil("identify", str(table2_log), "--K", "0.1,0.2")
    assert bad.returncode == 2 and "--K: give 1 or 3 values" in bad.stderr


def _random_plant_scenario(rng) -> dict:
    """identify_table2 with random links in a physical range; the weight kept under 4 A."""
    data = copy.deepcopy(yaml.safe_load(IDENTIFY_TABLE2.read_text()))
    links = []
    for _ in range(3):
        K = float(rng.uniform(0.01, 0.08))
        mass = min(float(rng.uniform(0.0, 0.3)), 4.0 * K / (G * 0.05))
        links.append(
            {
                "K": K,
                "J": float(rng.uniform(1e-4, 1e-3)),
                "B": float(rng.uniform(5e-4, 5e-3)),
                "mass_kg": mass,
                "lever_m": 0.05,
                "current_limit_A": 10.0,
                "q0_rad": -0.6,
            }
        )
    data["plant"]["links"] = links
    data["name"] = "identify_random"
    return data


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_identify_random_plants_within_the_bounds(seed):
    scenario = from_mapping(Scenario, _random_plant_scenario(np.random.default_rng(seed)))
    trace = simulate.run(scenario, keep_trace=True)
    c = trace.cycle
    n = trace.t.shape[0]
    result = idf.identify_arrays(np.arange(n), c["q"], c["u"], c["saturated"], None, 0.001)
    assert result.ok, [f.problem for f in result.links]
    for fit, link in zip(result.as_dict()["links"], scenario.plant.links, strict=True):
        check_against_truth(fit, link)


def _bad_log(tmp_path, name: str, change) -> str:
    data = copy.deepcopy(yaml.safe_load(IDENTIFY_TABLE2.read_text()))
    data["duration_s"] = 4.0
    change(data)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / f"{name}.mcap"
    r = dedc_hil("simulate", str(path), "--out", str(out))
    assert r.returncode == 0, r.stderr
    return str(out)


def test_refusals_one_line_per_link_exit_1_no_numbers(tmp_path):
    def hold(d):
        d["trajectory"] = {"kind": "hold", "q0_rad": -0.6}

    def saturating(d):
        d["controller"]["current_limit_A"] = 2.0  # links 2 and 3 carry about 3 A of weight

    def stuck(d):
        d["plant"]["links"][1]["coulomb_Nm"] = 1.0  # link 2 cannot break away

    def drive_clips(d):  # link 2's drive clips at 2.5 A under the controller's 8 A: u is not i
        d["plant"]["links"][1]["current_limit_A"] = 2.5

    cases = {
        "hold": (hold, ["link 1: never moved", "link 2: not excited", "link 3: not excited"]),
        "saturated": (saturating, [None, "link 2: current saturated", "link 3: current saturated"]),
        # before: exit 0, K/J 0.987 for 64.75 and a plant of J 0.026 for 4e-4 written
        "drive clips": (drive_clips, [None, "link 2: current saturated", None]),
        "stuck": (stuck, [None, "link 2: never moved", None]),
    }
    for name, (change, expected) in cases.items():
        r = dedc_hil("identify", _bad_log(tmp_path, name, change), "--json")
        assert r.returncode == 1, (name, r.stderr)
        links = json.loads(r.stdout)["links"]
        errors = r.stderr.strip().splitlines()
        assert len(errors) == sum(e is not None for e in expected), errors
        for fit, want in zip(links, expected, strict=True):
            if want is None:
                assert "problem" not in fit and fit["K_over_J"] > 0
            else:
                assert fit["problem"].startswith(want), (name, fit["problem"])
                assert all(fit[p] is None for p in idf.PARAMS)
                assert any(line.endswith(fit["problem"]) for line in errors)


def test_the_shortest_window_keeps_the_bounds_and_a_shorter_one_is_refused(table2_log):
    """30 periods is the floor: there the issue's bounds hold (the links hold at -0.6 rad, and
    where they hold no longer leaks into the fit through the trapezoid sums); 20 periods are
    refused in one line, as is a fit part past the log's end or an infinite K."""
    scenario = load_scenario(IDENTIFY_TABLE2)
    r = dedc_hil("identify", str(table2_log), "--json", "--window", "0.03")
    assert r.returncode == 0, r.stderr
    for fit, link in zip(json.loads(r.stdout)["links"], scenario.plant.links, strict=True):
        for name, true in truth(link).items():
            if name in BOUNDS and true != 0.0:
                assert abs(fit[name] / true - 1) < BOUNDS[name], (fit["link"], name, fit[name])
    refused = {
        ("--window", "0.02"): "--window 0.02 s is 20 periods at 1000 Hz: a window needs at "
        "least 30 (0.03 s) for its integrals to hold",
        ("--after", "20"): "--after 20 s is past the log's last cycle, at 10.499 s",
        ("--K", "inf"): "--K: must be finite and > 0, got inf",
        ("--after", "nan"): "--after: must be a finite number of seconds, got nan",
    }
    for args, line in refused.items():
        r = dedc_hil("identify", str(table2_log), *args)
        assert (r.returncode, r.stdout, r.stderr) == (2, "", f"dedc-hil identify: {line}\n")


def test_the_default_window_is_fifty_periods_at_least(tmp_path):
    """At 200 Hz 0.2 s would be 40 periods: the default takes 50 (0.25 s), within the bounds
    (a review found the 1 kHz default refused every log under 250 Hz)."""
    data = yaml.safe_load(IDENTIFY_TABLE2.read_text())
    data["period_s"] = 0.005
    path = tmp_path / "at200.yaml"
    path.write_text(yaml.safe_dump(data))
    log = tmp_path / "at200.mcap"
    assert dedc_hil("simulate", str(path), "--out", str(log)).returncode == 0
    r = dedc_hil("identify", str(log), "--json")
    assert r.returncode == 0, r.stderr
    fits = json.loads(r.stdout)["links"]
    for fit, link in zip(fits, load_scenario(path).plant.links, strict=True):
        for name, true in truth(link).items():
            if name in BOUNDS and true != 0.0:
                assert abs(fit[name] / true - 1) < BOUNDS[name], (fit["link"], name, fit[name])
