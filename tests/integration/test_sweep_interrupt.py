"""Ctrl-C leaves a valid partial result; --resume completes it to the rows of an
uninterrupted run, and refuses nothing it already has."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
import yaml

from dedc_hil.resources import shipped

pq = pytest.importorskip("pyarrow.parquet")

SPEC = """\
base: base.yaml
vary:
  - {name: J, path: "plant.links[*].J", scale: true, each: true,
     distribution: {kind: uniform, low: 0.7, high: 1.4}}
runs: 24
seed: 5
metrics: {after_s: 0.5}
plot: {line: J}
"""


def sweep(*args: str) -> list[str]:
    return [sys.executable, "-m", "dedc_hil.cli", "sweep", *args]


@pytest.fixture
def spec(tmp_path):
    base = yaml.safe_load(shipped("scenarios/fig9c_consensus_de.yaml").read_text())
    base["duration_s"] = 1.0
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(base))
    path = tmp_path / "spec.yaml"
    path.write_text(textwrap.dedent(SPEC))
    return path


def rows(out) -> list[dict]:
    return pq.read_table(out / "results.parquet").to_pylist()


def wait_for(predicate, proc, timeout_s=300.0):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert proc.poll() is None, "the sweep ended before the event"
        assert time.monotonic() < deadline, "timed out waiting"
        time.sleep(0.05)


def test_sigint_then_resume_equals_an_uninterrupted_run(spec, tmp_path):
    whole = tmp_path / "whole"
    subprocess.run(sweep(str(spec), "--out", str(whole), "--batch", "2"), check=True,
                   capture_output=True)
    part = tmp_path / "part"
    proc = subprocess.Popen(
        sweep(str(spec), "--out", str(part), "--batch", "2"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    wait_for(lambda: any((part / "parts").glob("part-*.parquet")), proc)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    partial = rows(part)
    assert 0 < len(partial) < 24, "interrupted mid-way"
    # the partial rows are the whole run's rows for those members
    whole_rows = rows(whole)
    assert partial == [whole_rows[r["member"]] for r in partial]
    assert "PARTIAL" in (part / "summary.txt").read_text()
    refused = subprocess.run(sweep(str(spec), "--out", str(part)), capture_output=True, text=True)
    assert refused.returncode == 2 and "--resume" in refused.stderr
    resumed = subprocess.run(
        sweep(str(spec), "--out", str(part), "--resume", "--batch", "2"),
        capture_output=True, text=True, check=True,
    )
    assert f"({len(partial)} done before)" in resumed.stderr
    assert rows(part) == whole_rows
    assert not list((part / "parts").glob("*.parquet"))
    assert "PARTIAL" not in (part / "summary.txt").read_text()
    assert os.path.isfile(part / "line_J.png") and os.path.isfile(part / "sweep.yaml")


def _killed(spec, out, sig) -> subprocess.Popen:
    """A sweep of ``spec`` into ``out`` stopped by ``sig`` once a part is saved."""
    proc = subprocess.Popen(
        sweep(str(spec), "--out", str(out), "--batch", "2"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    wait_for(lambda: any((out / "parts").glob("part-*.parquet")), proc)
    proc.send_signal(sig)
    proc.communicate(timeout=300)
    return proc


def test_a_killed_sweep_is_completed_only_by_resume_of_the_same_sweep(spec, tmp_path):
    """SIGKILL (an OOM kill) leaves parts and no results.parquet: running again without
    --resume is refused (before: 320 rows of 300 members, 20 twice, exit 0), and so is a
    --resume with other --runs or another seed (before: rows of two sweeps, "24 of 24");
    the same sweep resumed gives the uninterrupted run's rows. SIGTERM stops as Ctrl-C does."""
    whole = tmp_path / "whole"
    subprocess.run(sweep(str(spec), "--out", str(whole), "--batch", "2"), check=True,
                   capture_output=True)
    part = tmp_path / "part"
    assert _killed(spec, part, signal.SIGKILL).returncode == -signal.SIGKILL
    assert not (part / "results.parquet").exists()
    refused = subprocess.run(sweep(str(spec), "--out", str(part)), capture_output=True, text=True)
    assert refused.returncode == 2 and "holds a sweep already (--resume" in refused.stderr
    other_runs = subprocess.run(
        sweep(str(spec), "--out", str(part), "--resume", "--runs", "30"),
        capture_output=True, text=True,
    )
    assert other_runs.returncode == 2
    assert "holds rows of another sweep (runs 24 there, 30 now, members 24 there, 30 now" in (
        other_runs.stderr
    )
    reseeded = tmp_path / "reseeded.yaml"
    reseeded.write_text(spec.read_text().replace("seed: 5", "seed: 6"))
    other_seed = subprocess.run(
        sweep(str(reseeded), "--out", str(part), "--resume"), capture_output=True, text=True
    )
    assert other_seed.returncode == 2 and "the spec differs, seed 5 there, 6 now" in (
        other_seed.stderr
    )
    subprocess.run(sweep(str(spec), "--out", str(part), "--resume", "--batch", "2"),
                   capture_output=True, check=True)
    assert rows(part) == rows(whole)

    term = tmp_path / "term"
    assert _killed(spec, term, signal.SIGTERM).returncode == 143
    partial = rows(term)
    assert 0 < len(partial) < 24 and "PARTIAL" in (term / "summary.txt").read_text()
