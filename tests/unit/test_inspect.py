"""`dedc-hil inspect`: every figure of --json against the same figure computed from the arrays."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dedc_hil.analysis.inspect import REPORT_FORMAT, LogHistogram, inspect_log, logged_scenario
from dedc_hil.cli import main
from dedc_hil.recorder.reader import read_log
from dedc_hil.recorder.schemas import LogLevel
from dedc_hil.recorder.writer import McapLog
from tests.unit.helpers import SCENARIOS
from tests.unit.many_links import scenario_file

PAPER = (
    "fig7a_estimation",
    "fig7b_compensation",
    "fig7c_shaping",
    "fig9a_pd",
    "fig9b_consensus",
    "fig9c_consensus_de",
)
MANY = ("fig9c_x2", "sim_12links")  # 6 links (fig9c's repeated, tests/unit/many_links.py), 12
META = {"version": "test", "config": "", "scenario": "synthetic", "mode": "realtime"}


def inspect_json(path: Path | str, *args: str, capsys: Any) -> dict[str, Any]:
    assert main(["inspect", str(path), "--json", *args]) == 0
    out = capsys.readouterr().out
    report = json.loads(out)
    assert report["format"] == REPORT_FORMAT
    return report


def close(a: float | None, b: float, rel: float = 1e-12) -> bool:
    return a is not None and abs(a - b) <= rel * max(abs(b), 1e-300)


def assert_same_tree(a: Any, b: Any, where: str = "") -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for key in a:
            assert_same_tree(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same_tree(x, y, f"{where}[{k}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert close(a, b, 1e-12), where
    else:
        assert a == b, where


@pytest.fixture(scope="module")
def paper_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("paper")
    logs = {}
    for name in PAPER + MANY:
        out = folder / f"{name}.mcap"
        source = SCENARIOS / f"{name}.yaml"
        if not source.exists():
            source = scenario_file(folder, 6)
        assert main(["simulate", str(source), "--out", str(out)]) == 0
        logs[name] = out
    return logs


@pytest.mark.parametrize("name", PAPER + MANY)
def test_inspect_json_matches_figures_from_the_arrays(name, paper_logs, capsys) -> None:
    path = paper_logs[name]
    report = inspect_json(path, capsys=capsys)
    data = read_log(path)
    c, tr = data.cycles, data.truth
    scenario = logged_scenario(data.metadata)  # the YAML as run
    assert scenario.name == name
    period = scenario.period_s
    n, links = len(c), c.n_links

    assert report["truncated"] is False and report["files"][0]["complete"]
    assert report["metadata"] == {"version": "0.1.0", "scenario": name, "mode": "simulate"}
    # /events: the run, where the reference started, done
    assert report["topics"] == {"/cycle": n, "/sim/truth": len(tr), "/events": 3, "/can": 0}
    cy = report["cycles"]
    assert (cy["count"], cy["recovered"], cy["n_links"]) == (n, n, links)
    assert (cy["first_seq"], cy["last_seq"]) == (int(c.seq[0]), int(c.seq[-1]))
    assert close(cy["duration_s"], float(c.t[-1] - c.t[0]) + period)
    rate = report["rate"]
    assert rate["period_s"] == period and close(rate["nominal_hz"], 1 / period)
    span_s = (c.log_time_ns[-1] - c.log_time_ns[0]) / 1e9
    assert close(rate["measured_hz"], (n - 1) / span_s) and rate["log_time"] == "nominal"
    assert report["timing"] is None
    assert report["seq_gaps"] == {"count": 0, "missing_cycles": 0, "backwards": 0, "first": []}
    assert report["missed_tpdo"] == {"cycles": 0, "per_link": [0] * links}
    assert report["events"]["count"] == 3 and report["events"]["faults"] == 0

    ctl = report["control"]
    after = scenario.trajectory.t1_s if scenario.trajectory.kind == "min_jerk" else 0.0
    assert ctl["after_s"] == after
    err = c.q_ref - c.q
    late = err[c.t >= after]
    for j, p in enumerate(ctl["per_link"]):
        assert p["link"] == j + 1
        assert p["tracking_max_rad"] == np.abs(err[:, j]).max()
        assert close(p["tracking_rms_rad"], float(np.sqrt(np.mean(err[:, j] ** 2))), 1e-9)
        assert p["tracking_after_max_rad"] == np.abs(late[:, j]).max()
        assert close(p["tracking_after_rms_rad"], float(np.sqrt(np.mean(late[:, j] ** 2))), 1e-9)
        assert p["d_hat_final_A"] == c.d_hat[-1, j]
        assert p["u_max_A"] == np.abs(c.u[:, j]).max()
        sat = int(c.saturated[:, j].sum())
        assert p["saturated_cycles"] == sat and close(p["saturated_s"], sat * period)
        assert p["saturated_fraction"] == sat / n
    pairs = [(i, j) for i in range(links) for j in range(i + 1, links)]
    assert [p["links"] for p in ctl["pairs"]] == [[i + 1, j + 1] for i, j in pairs]
    for p, (i, j) in zip(ctl["pairs"], pairs, strict=True):
        d = np.abs(c.q[:, i] - c.q[:, j])
        assert p["max_rad"] == d.max() and p["final_rad"] == d[-1]
        assert close(p["rms_rad"], float(np.sqrt(np.mean(d**2))), 1e-9)
    if pairs:
        assert ctl["disagreement_max_rad"] == max(p["max_rad"] for p in ctl["pairs"])
    else:
        assert ctl["disagreement_max_rad"] is None

    t = report["truth"]
    assert t["count"] == len(tr) and t["n_links"] == links
    assert t["q_final_rad"] == tr.q[-1].tolist()
    assert t["i_max_A"] == np.abs(tr.i).max(axis=0).tolist()
    assert t["d_in_max_Nm"] == np.abs(tr.d_in).max(axis=0).tolist()


def test_after_option_and_table(paper_logs, capsys) -> None:
    path = paper_logs["fig9c_consensus_de"]
    report = inspect_json(path, "--after", "2.5", capsys=capsys)
    c = read_log(path).cycles
    err = (c.q_ref - c.q)[c.t >= 2.5]
    assert report["control"]["after_s"] == 2.5
    assert report["control"]["per_link"][1]["tracking_after_max_rad"] == np.abs(err[:, 1]).max()
    assert main(["inspect", str(path)]) == 0
    table = capsys.readouterr().out
    for text in ("fig9c_consensus_de", "5000 (seq 0..4999), 3 links", "1-2", "D_hat final"):
        assert text in table
    assert main(["inspect", str(path), "--after", "nan"]) == 2  # before: accepted, NaN figures
    assert capsys.readouterr().err == (
        "dedc-hil inspect: --after: must be a finite number of seconds, got nan\n"
    )


def test_table_lists_every_pair_up_to_six_links_and_groups_beyond(paper_logs, capsys) -> None:
    assert main(["inspect", str(paper_logs["fig9c_x2"])]) == 0
    table = capsys.readouterr().out
    assert "5000 (seq 0..4999), 6 links" in table and "group" not in table
    pair_rows = [
        line.split()[0]
        for line in table.splitlines()
        if line.startswith("  ") and "-" in line.split()[0]
    ]
    assert pair_rows == [f"{i}-{j}" for i in range(1, 7) for j in range(i + 1, 7)]
    assert "final q 1, 1, 1, 1, 1, 1 rad" in table

    report = inspect_log(paper_logs["sim_12links"])
    assert main(["inspect", str(paper_logs["sim_12links"])]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any("5000 (seq 0..4999), 12 links" in line for line in lines)
    link_rows = [line.split()[0] for line in lines if line[2:4].strip().isdigit()]
    assert link_rows == [str(j) for j in range(1, 13)]  # one row per link
    # The pairs: the six largest by max, in order, then where the other 60 are.
    largest = sorted(report["control"]["pairs"], key=lambda p: -p["max_rad"])[:6]
    start = lines.index("  pair   disagree max        rms      final  (|q_i - q_j|, rad)")
    shown = [line.split()[0] for line in lines[start + 1 : start + 7]]
    assert shown == [f"{p['links'][0]}-{p['links'][1]}" for p in largest]
    assert lines[start + 7] == "  ... the 6 largest of 66 pairs; all of them in --json"
    # One line per group of three: its worst after-move tracking error and within-group pair.
    groups = [line for line in lines if line.startswith("  links ")]
    assert [g.split()[1] for g in groups] == ["1-3", "4-6", "7-9", "10-12"]
    per_link = report["control"]["per_link"]
    for g, line in enumerate(groups):
        worst = max(p["tracking_after_max_rad"] for p in per_link[3 * g : 3 * g + 3])
        assert line.split()[2] == f"{worst:.4g}"


def write_realtime_log(path: Path, n: int, n_links: int, seed: int = 0) -> dict[str, Any]:
    """A realtime-like log: lateness, execution times, held TPDOs, skips and events."""
    rng = np.random.default_rng(seed)
    skipped = {100, 101, 102, 500}
    late = rng.gamma(2.0, 15.0, n)
    execs = rng.gamma(6.0, 20.0, n)
    execs[::97] += 1000.0  # some cycles finish after the next deadline
    missed = rng.random((n, n_links)) < 0.01
    kept: dict[str, list[Any]] = {"seq": [], "late": [], "exec": [], "missed": [], "sat": []}
    with McapLog(path, META) as log:
        log.write_event(LogLevel.INFO, "start", 0)
        for k in range(n):
            if k in skipped:
                if k == 100 or k == 500:
                    log.write_event(LogLevel.WARNING, "overrun: skipped", k * 1_000_000)
                continue
            sat = rng.random(n_links) < 0.05
            rec: dict[str, Any] = {"seq": k, "t": k * 1e-3}
            for name in ("q", "dq", "q_ref", "dq_ref", "u_pd", "u_cons", "u_outer", "d_hat", "u"):
                rec[name] = rng.standard_normal(n_links)
            rec["saturated"] = sat
            rec["late_us"] = float(late[k])
            rec["exec_us"] = float(execs[k])
            if missed[k].any():
                rec["missed"] = missed[k]
            log.write_cycle(rec, 1_700_000_000_000_000_000 + k * 1_000_000 + int(late[k] * 1e3))
            kept["seq"].append(k)
            kept["late"].append(late[k])
            kept["exec"].append(execs[k])
            kept["missed"].append(missed[k])
            kept["sat"].append(sat)
        log.write_event(LogLevel.ERROR, "drive node 2: fault", n * 1_000_000, name="daemon")
    return {key: np.array(v) for key, v in kept.items()}


@pytest.mark.parametrize("n_links", [1, 7])
def test_realtime_timing_gaps_missed_and_events(tmp_path: Path, capsys, n_links: int) -> None:
    path = tmp_path / "rt.mcap"
    kept = write_realtime_log(path, 3000, n_links)
    report = inspect_json(path, capsys=capsys)
    n = kept["seq"].size
    assert report["cycles"]["count"] == n
    assert report["rate"]["log_time"] == "wall" and report["rate"]["period_s"] is not None
    for key, values in (("late_us", kept["late"]), ("exec_us", kept["exec"])):
        s = report["timing"][key]
        assert s["count"] == n and s["max"] == values.max()
        assert close(s["mean"], float(values.mean()), 1e-9)
        for p in (50, 99):
            exact = float(np.percentile(values, p, method="inverted_cdf"))
            assert abs(s[f"p{p}"] - exact) <= 1e-3 * exact, (key, p)
    o = report["timing"]["overruns"]
    period_us = report["rate"]["period_s"] * 1e6
    assert o == {
        "events": 2,
        "skipped_cycles": 4,
        "exec_over_period": int((kept["exec"] > period_us).sum()),
    }
    g = report["seq_gaps"]
    assert (g["count"], g["missing_cycles"], g["backwards"]) == (2, 4, 0)
    assert g["first"] == [{"after_seq": 99, "next_seq": 103}, {"after_seq": 499, "next_seq": 501}]
    # the table: cycles skipped in gaps; the warnings, which the daemon rate-limits, apart
    # (before: "overruns 2 events", read as 2 overruns where a demo had 189)
    assert main(["inspect", str(path)]) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("overruns"))
    assert line.startswith("overruns   4 cycles skipped in 2 seq gaps (2 overrun warnings: ")
    m = report["missed_tpdo"]
    assert m["cycles"] == int(kept["missed"].any(axis=1).sum())
    assert m["per_link"] == kept["missed"].sum(axis=0).tolist()
    ev = report["events"]
    assert ev["count"] == 4 and ev["faults"] == 1
    assert ev["by_level"] == {"INFO": 1, "WARNING": 2, "ERROR": 1}
    assert [e["level"] for e in ev["listed"]] == ["WARNING", "WARNING", "ERROR"]
    per_link = report["control"]["per_link"]
    assert [p["saturated_cycles"] for p in per_link] == kept["sat"].sum(axis=0).tolist()
    assert len(report["control"]["pairs"]) == n_links * (n_links - 1) // 2
    # The same figures however the log is cut into batches (sums to rounding).
    assert_same_tree(inspect_log(path, batch=7), inspect_log(path))


def test_truth_only_recording(tmp_path: Path, capsys) -> None:
    # What the emulator's `--truth FILE.mcap` writes: /sim/truth with seq, nothing else.
    path = tmp_path / "truth.mcap"
    rng = np.random.default_rng(1)
    q = rng.standard_normal((200, 3))
    with McapLog(path, {**META, "mode": "lockstep", "scenario": "emulator"}) as log:
        for k in range(200):
            rec = {"seq": k, "t": k * 1e-3, "q": q[k]}
            rec.update({name: rng.standard_normal(3) for name in ("dq", "i", "d_in", "d_out")})
            log.write_truth(rec, k * 1_000_000)
    report = inspect_json(path, capsys=capsys)
    assert report["cycles"]["count"] == 0 and report["control"] is None
    assert report["truth"]["count"] == 200 and report["truth"]["q_final_rad"] == q[-1].tolist()
    assert main(["inspect", str(path)]) == 0
    assert "cycles     none" in capsys.readouterr().out


def test_histogram_percentiles_to_a_tenth_of_a_percent() -> None:
    rng = np.random.default_rng(5)
    values = np.concatenate([rng.lognormal(3.0, 1.0, 20000), [0.0, -1.0, 1e-9, 5e5]])
    h = LogHistogram()
    for part in np.array_split(values, 13):
        h.add(part)
    for p in (1, 50, 90, 99, 99.9):
        exact = float(np.percentile(values, p, method="inverted_cdf"))
        assert abs(h.percentile(p) - exact) <= 1e-3 * max(exact, 1e-3)
    assert h.max == 5e5 and h.n == values.size
    assert LogHistogram().summary()["p50"] is None


def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys) -> None:
    assert main(["inspect", str(tmp_path / "missing.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no MCAP log" in err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not mcap")
    assert main(["inspect", str(junk), "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "magic" in err


def test_decoding_processes_give_the_same_report(paper_logs) -> None:
    path = paper_logs["fig9c_consensus_de"]
    serial = inspect_log(path, workers=0, batch=1000)
    assert inspect_log(path, workers=2, batch=1000) == serial
