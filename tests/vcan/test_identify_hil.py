"""Identification through the bus: dedc-sim and `dedc-hil run` as two processes on vcan0,
lockstep, identify_table2; the fit of the HIL log is judged against the emulator's truth
with the same bounds as the offline one (tests/integration/test_identify_sim.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from dedc_hil.config import load_scenario
from dedc_hil.recorder import read_log
from tests.integration.test_identify_sim import IDENTIFY_TABLE2, check_against_truth
from tests.vcan.test_faults_support import (
    PATIENT_SYNC_TIMEOUT_S,
    REPO,
    Daemon,
    Sim,
    daemon_config,
)


def test_identify_table2_from_a_lockstep_hil_run(tmp_path):
    scenario = load_scenario(IDENTIFY_TABLE2)
    config = daemon_config(tmp_path, cycle={"lockstep_timeout_s": 3.0}, record={"can": False})
    sim = Sim(tmp_path, IDENTIFY_TABLE2, watchdog={"sync_timeout_s": PATIENT_SYNC_TIMEOUT_S})
    try:
        daemon = Daemon(
            tmp_path,
            config,
            IDENTIFY_TABLE2,
            "--mode",
            "lockstep",
            "--duration",
            str(scenario.duration_s),
        )
        assert daemon.wait(300) == 0, daemon.stderr()
    finally:
        assert sim.stop() == 0, sim.log_text()
    c = read_log(daemon.out).cycles
    assert np.array_equal(c.seq, np.arange(scenario.n_cycles)) and c.missed is None
    r = subprocess.run(
        [sys.executable, "-m", "dedc_hil.cli", "identify", str(daemon.out), "--json"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    for fit, link in zip(report["links"], scenario.plant.links, strict=True):
        check_against_truth(fit, link)
        print(
            f"\nvcan identify link {fit['link']}: K/J {fit['K_over_J']:.4f}, B/J "
            f"{fit['B_over_J']:.4f}, mgl/J {fit['gravity_over_J']:.3f}, nrmse {fit['nrmse']:.2e}"
        )
