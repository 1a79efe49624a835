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
