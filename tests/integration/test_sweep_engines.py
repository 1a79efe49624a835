"""A sweep's rows are `simulate` + `inspect --json` of each member's printed scenario, bit for
bit, whichever engine ran them: the batched pass in-process, a process pool, a Dask cluster."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
import yaml

from dedc_hil.analysis.inspect import inspect_log
from dedc_hil.analysis.sweep import engines, members
from dedc_hil.analysis.sweep.spec import load_spec, member_scenario
from dedc_hil.cli import main
from dedc_hil.resources import shipped

pytest.importorskip("pyarrow")

# fig9c (ideal measurement, a d_in step) and fig10c (drive units: counts and per-mille,
# gravity loads, a current limit that saturates), shortened, J, K, loads and gains varied.
SPECS = {
    "fig9c": (
        "fig9c_consensus_de.yaml",
        2.0,
        """\
        vary:
          - {name: J, path: "plant.links[*].J", scale: true, each: true,
             distribution: {kind: loguniform, low: 0.5, high: 2.0}}
          - {name: K, path: "plant.links[*].K", scale: true, each: true,
             distribution: {kind: loguniform, low: 0.5, high: 2.0}}
          - {path: "disturbances[0].value[1]",
             distribution: {kind: normal, mean: 0.09, sigma: 0.03}}
        runs: 10
        seed: 3
        metrics: {after_s: 1.5}
        """,
    ),
    "fig10c": (
        "fig10c_consensus_de.yaml",
        1.5,
        """\
        vary:
          - {name: m, path: "plant.links[2].mass_kg", range: {start: 0.1, stop: 0.6, num: 3}}
          - {name: J, path: "plant.links[*].J", scale: true, values: [0.5, 1.0, 2.0]}
          - {path: controller.pd.kp, values: [7.722]}
        metrics: {after_s: 1.0}
        """,
    ),
}


@pytest.fixture(scope="module", params=sorted(SPECS))
def spec(request, tmp_path_factory):
    name, duration, text = SPECS[request.param]
    tmp = tmp_path_factory.mktemp(request.param)
    base = yaml.safe_load(shipped(f"scenarios/{name}").read_text())
    base["duration_s"] = duration
    (tmp / "base.yaml").write_text(yaml.safe_dump(base))
    import textwrap

    (tmp / "spec.yaml").write_text("base: base.yaml\n" + textwrap.dedent(text))
    return load_spec(tmp / "spec.yaml")


@pytest.fixture(scope="module")
def in_process_rows(spec):
    ids = list(range(spec.n_members))
    rows = [r for chunk in engines.in_process(spec, engines.chunks(ids, 4), 4) for r in chunk]
    return {r["member"]: r for r in rows}


def same(a: dict, b: dict) -> bool:
    """Equal bits, NaN equal to NaN."""
    if a.keys() != b.keys():
        return False
    return all(
        x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))
        for x, y in ((a[k], b[k]) for k in a)
    )


def test_batched_rows_equal_one_simulate_each(spec, in_process_rows):
    for k in random.Random(1).sample(range(spec.n_members), 3):
        assert same(in_process_rows[k], members.run_member(spec, k)), k


def test_rows_equal_simulate_and_inspect_of_the_printed_scenario(spec, in_process_rows, tmp_path,
                                                                 capsys):
    for k in random.Random(2).sample(range(spec.n_members), 2):
        capsys.readouterr()
        assert main(["sweep", spec.source, "--member", str(k), "--print-scenario"]) == 0
        scenario_path = tmp_path / f"m{k}.yaml"
        scenario_path.write_text(capsys.readouterr().out)
        log = tmp_path / f"m{k}.mcap"
        assert main(["simulate", str(scenario_path), "--out", str(log)]) == 0
        report = inspect_log([log], after_s=spec.metrics.after_s)
        c = report["control"]
        links = c["per_link"]
        row = in_process_rows[k]
        assert row["tracking_after_max_rad"] == max(p["tracking_after_max_rad"] for p in links)
        assert row["tracking_after_rms_rad"] == max(p["tracking_after_rms_rad"] for p in links)
        assert row["tracking_max_rad"] == max(p["tracking_max_rad"] for p in links)
        assert row["saturated_s"] == max(p["saturated_s"] for p in links)
        assert row["disagreement_after_max_rad"] == c["disagreement_after_max_rad"]
        d_true = members.input_disturbance_A(
            member_scenario(spec, k), np.array(report["truth"]["q_final_rad"])
        )
        d_hat = np.array([p["d_hat_final_A"] for p in links])
        assert row["d_hat_error_final_A"] == float(np.max(np.abs(d_hat - d_true)))
        assert row["diverged"] is (row["tracking_max_rad"] > spec.metrics.diverged_rad)


def test_the_estimate_meets_the_true_disturbance(spec, in_process_rows):
    # the DE's figure is against the right quantity (A, sign): fig10c's gravity loads act
    # from t = 0 and the 1.5 s runs settle on them; fig9c's shortened runs end 0.5 s after
    # the d_in step, so its estimate is only part of the way: nearer than no estimate at all
    # (D_hat = 0, an error of |D_in / K| on the link the error is taken at, >= the smallest)
    for k, r in in_process_rows.items():
        if "fig10c" in spec.base_path:
            assert 0 <= r["d_hat_error_final_A"] < 0.05, k
        else:
            s = member_scenario(spec, k)
            d = np.array(s.disturbances[0].value) / np.array([x.K for x in s.plant.links])
            assert 0 <= r["d_hat_error_final_A"] < np.abs(d).min(), k


def test_process_pool_rows_equal_in_process(spec, in_process_rows):
    ids = list(range(spec.n_members))
    rows = [r for c in engines.process_pool(spec, engines.chunks(ids, 5), 5, 2) for r in c]
    assert sorted(r["member"] for r in rows) == ids
    assert all(same(r, in_process_rows[r["member"]]) for r in rows)


def test_dask_local_cluster_rows_equal_in_process(spec, in_process_rows):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        host="127.0.0.1", n_workers=2, threads_per_worker=1, processes=True,
        dashboard_address=None,
    ) as cluster, distributed.Client(cluster) as client:
        ids = list(range(spec.n_members))
        rows = [r for c in engines.dask_cluster(spec, engines.chunks(ids, 3), 3, client)
                for r in c]
    assert sorted(r["member"] for r in rows) == ids
    assert all(same(r, in_process_rows[r["member"]]) for r in rows)
