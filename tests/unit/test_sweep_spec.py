"""Sweep specs: members are deterministic, a member's printed scenario loads, and every bad
spec is one line naming the key, exit 2, with nothing computed (no output folder)."""

from __future__ import annotations

import textwrap

import pytest
import yaml

from dedc_hil.analysis.sweep.spec import load_spec, member_plain, member_values
from dedc_hil.cli import main
from dedc_hil.config import Scenario, from_mapping, load_scenario
from dedc_hil.resources import shipped

GOOD = """\
base: fig9c_consensus_de
vary:
  - name: J
    path: plant.links[*].J
    scale: true
    range: {start: 0.5, stop: 2.0, num: 3, spacing: log}
  - path: controller.pd.kp
    values: [5.0, 7.722]
  - name: load
    path: disturbances[0].value[1]
    distribution: {kind: uniform, low: 0.0, high: 0.1}
runs: 4
seed: 7
metrics: {after_s: 1.5}
"""


def write(tmp_path, text: str):
    path = tmp_path / "spec.yaml"
    path.write_text(textwrap.dedent(text))
    return path


def test_members_are_the_grid_times_the_draws(tmp_path):
    spec = load_spec(write(tmp_path, GOOD))
    assert spec.n_members == 3 * 2 * 4
    values = [member_values(spec, k) for k in range(spec.n_members)]
    # the first axis slowest, draws fastest; the same draw index gives the same draw
    assert values[0]["J"] == pytest.approx(0.5) and values[-1]["J"] == pytest.approx(2.0)
    assert [v["controller.pd.kp"] for v in values[:8]] == [5.0] * 4 + [7.722] * 4
    assert values[1]["load"] == values[5]["load"] != values[2]["load"]
    assert values == [member_values(load_spec(write(tmp_path, GOOD)), k) for k in range(24)]


def test_member_scenario_is_the_base_with_the_values(tmp_path):
    spec = load_spec(write(tmp_path, GOOD))
    base = load_scenario(shipped("scenarios/fig9c_consensus_de.yaml"))
    k = 23
    v = member_values(spec, k)
    s = from_mapping(Scenario, member_plain(spec, k))
    assert [link.J for link in s.plant.links] == [link.J * v["J"] for link in base.plant.links]
    assert s.controller.pd.kp == v["controller.pd.kp"]
    assert s.disturbances[0].value[1] == v["load"]
    assert s.disturbances[0].value[0] == base.disturbances[0].value[0]
    assert s.trajectory == base.trajectory


def test_print_scenario_is_loadable(tmp_path, capsys):
    spec_path = write(tmp_path, GOOD)
    assert main(["sweep", str(spec_path), "--member", "5", "--print-scenario"]) == 0
    out = capsys.readouterr().out
    scenario_path = tmp_path / "m5.yaml"
    scenario_path.write_text(out)
    s = load_scenario(scenario_path)
    assert s == from_mapping(Scenario, member_plain(load_spec(spec_path), 5))
    assert yaml.safe_load(out)["name"].endswith("~5")


BAD = [
    ("plant.links[*].Jx", "range: {start: 1, stop: 2, num: 2}", "unknown key 'Jx'"),
    ("plant.links[5].J", "values: [1.0]", "no element [5]"),
    ("plant.links[*].J", "range: {start: 1, stop: 2, num: 0}", "vary[0].range.num"),
    ("plant.links[*].J", "values: []", "vary[0].values"),
    ("plant.links[*].J", "values: [fast]", "vary[0].values[0]"),
    ("trajectory.kind", "values: [1.0]", "not a number"),
    ("plant.links[*].J", "distribution: {kind: normal, mean: 1, sigma: 0}", "sigma"),
    ("plant.links[*].J", "distribution: {kind: loguniform, low: 0, high: 2}", "low"),
    ("plant.links[*].J", "distribution: {kind: uniform, low: 2, high: 1}", "high"),
    ("plant.links[*].J", "distribution: {kind: cauchy, low: 2, high: 1}", "kind"),
    ("drive.encoder_counts_per_rev", "values: [4096]", "drive"),
    ("plant.links[*].J", "values: [-1.0]", "plant.links[0].J: must be > 0"),
]


@pytest.mark.parametrize(("path", "kind", "needle"), BAD)
def test_bad_spec_is_one_line_and_exit_2(tmp_path, capsys, path, kind, needle):
    spec = write(tmp_path, f"base: fig9c_consensus_de\nvary:\n  - path: {path}\n    {kind}\n")
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and needle in err and str(spec) in err, err
    assert not out.exists()  # nothing computed


def test_a_member_the_loader_refuses_stops_the_sweep_before_it_runs(tmp_path, capsys):
    # one draw in 5 gives a negative J: the whole sweep is refused up front
    spec = write(
        tmp_path,
        """\
        base: fig9c_consensus_de
        vary:
          - {path: "plant.links[0].J", distribution: {kind: normal, mean: 0.0005, sigma: 0.0005}}
        runs: 50
        """,
    )
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "plant.links[0].J: must be > 0" in err and "member" in err
    assert not out.exists()


BAD_SPECS = {  # each once crashed after the whole sweep ran, ran wrong, or ate the machine
    "a metric no row has": (
        "vary:\n  - {path: controller.pd.kp, values: [5.0, 7.0]}\n"
        "plot: {line: controller.pd.kp, metric: tracking_rad}\n",
        "plot.metric: expected one of tracking_after_max_rad, ",
    ),
    "after_s past the run": (
        "vary:\n  - {path: controller.pd.kp, values: [5.0]}\nmetrics: {after_s: 100}\n",
        "metrics.after_s: 100 s is not within the run's duration_s 5 s",
    ),
    "two axes on one element": (
        "vary:\n  - {name: a, path: 'plant.links[*].J', scale: true, values: [1.0, 1.1]}\n"
        "  - {name: b, path: 'plant.links[0].J', values: [0.0004]}\n",
        "vary: axes 'a' and 'b' both set plant.links[0].J",
    ),
    "1e11 grid points": (
        "vary:\n  - {path: controller.pd.kp, range: {start: 1, stop: 2, num: 100000000000}}\n",
        "vary[0].range.num: 1e+11 values, more than the 1e+07 members a sweep takes",
    ),
    "1e10 members of two axes": (
        "vary:\n  - {path: controller.pd.kp, range: {start: 1, stop: 2, num: 100000}}\n"
        "  - {path: controller.pd.kd, range: {start: 1, stop: 2, num: 100000}}\n",
        "= 1e+10 members, more than the 1e+07 a sweep takes",
    ),
}


@pytest.mark.parametrize("case", BAD_SPECS)
def test_a_spec_that_would_run_wrong_is_refused_before_anything_runs(tmp_path, capsys, case):
    body, needle = BAD_SPECS[case]
    spec = write(tmp_path, "base: fig9c_consensus_de\n" + body)
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and needle in err, err
    assert not out.exists()


def test_a_scheduler_that_does_not_answer_is_one_line_before_anything_is_written(
    tmp_path, capsys, monkeypatch
):
    """Before: an OSError traceback after 30 s, with sweep.yaml written into --out."""
    from dedc_hil.analysis.sweep import engines

    monkeypatch.setattr(engines, "CONNECT_TIMEOUT_S", 1.0)
    spec = write(tmp_path, GOOD)
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--scheduler", "tcp://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dedc-hil sweep: --scheduler tcp://127.0.0.1:1: no Dask scheduler ")
    assert err.count("\n") == 1 and not out.exists()


def test_resume_compares_what_the_folder_recorded(tmp_path):
    """A folder's sweep.yaml against the spec resumed into it: equal, None; another seed,
    named; a folder of before 2026-12-24 has no base_scenario: not compared, not refused."""
    from dedc_hil.analysis.sweep import results

    spec = load_spec(write(tmp_path, GOOD))
    out = tmp_path / "out"
    out.mkdir()
    results.write_sweep_yaml(spec, out, "in-process, batch 200")
    assert results.resume_problem(spec, out) is None
    reseeded = load_spec(write(tmp_path, GOOD.replace("seed: 7", "seed: 8")))
    assert "the spec differs, seed 7 there, 8 now" in results.resume_problem(reseeded, out)
    # the base as a file of the lab's: a new description changes no row, a new gain does
    base = yaml.safe_load(shipped("scenarios/fig9c_consensus_de.yaml").read_text())
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(base))
    own = GOOD.replace("base: fig9c_consensus_de", "base: base.yaml")
    results.write_sweep_yaml(load_spec(write(tmp_path, own)), out, "in-process, batch 200")
    (tmp_path / "base.yaml").write_text(yaml.safe_dump({**base, "description": "retold"}))
    assert results.resume_problem(load_spec(write(tmp_path, own)), out) is None
    base["controller"]["pd"]["kd"] = 0.5
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(base))
    assert "the base scenario's controller.pd.kd differs" in results.resume_problem(
        load_spec(write(tmp_path, own)), out
    )
    record = yaml.safe_load((out / "sweep.yaml").read_text())
    del record["base_scenario"]
    (out / "sweep.yaml").write_text(yaml.safe_dump(record))
    assert results.resume_problem(load_spec(write(tmp_path, own)), out) is None
