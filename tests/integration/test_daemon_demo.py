"""`dedc-hil demo`: the embedded default is fig9c plus the emulated drives' units."""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest

from dedc_hil.cli import main as cli_main
from dedc_hil.config import load_scenario
from dedc_hil.recorder.reader import read_log
from dedc_hil.runtime.demo import DEMO_DRIVE_UNITS, demo_scenario, embedded_scenario
from tests.integration.test_daemon_support import REPO


@pytest.fixture(autouse=True)
def _logging_back_to_real_stderr():
    """`dedc-hil run/demo` install a handler on the test's captured stderr; after the test it
    would be closed, so later tests get the process's own stderr back."""
    yield
    from dedc_hil.runtime.logsetup import setup_logging

    setup_logging("INFO", stream=sys.__stderr__)


SCENARIOS = REPO / "config" / "scenarios"


def test_embedded_default_is_fig9c_plus_drive_units():
    fig9c = load_scenario(SCENARIOS / "fig9c_consensus_de.yaml")
    embedded = embedded_scenario()
    assert dataclasses.replace(embedded, description="") == dataclasses.replace(
        fig9c, description=""
    )
    scenario, where = demo_scenario(None)
    assert where == "embedded fig9c_consensus_de"
    assert scenario.drive == DEMO_DRIVE_UNITS
    # hil_fig9c states the same units for simulate and dedc-sim.
    hil = load_scenario(SCENARIOS / "hil_fig9c.yaml")
    assert hil.drive == DEMO_DRIVE_UNITS
    assert dataclasses.replace(hil, name=fig9c.name, description="", drive=None) == (
        dataclasses.replace(fig9c, description="")
    )


def test_demo_cli_runs_and_summarises(tmp_path, capsys):
    out = tmp_path / "demo.mcap"
    code = cli_main(["demo", "--out", str(out), "--duration", "1.6"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "demo: fig9c_consensus_de on virtual" in text
    assert "cycles: 1600 (/cycle records), seq 0..1599" in text
    assert "tracking error q_ref - q per link (rad):" in text
    assert "max disagreement max_ij |q_i - q_j|:" in text
    assert "final D_hat per link (A):" in text
    assert "the bus quantises: positions to 1048576 increments/rev" in text
    log = read_log(out)
    assert np.array_equal(log.cycles.seq, np.arange(1600))
    assert log.metadata["scenario"] == "fig9c_consensus_de"


def test_demo_any_scenario_without_drive_units(tmp_path, capsys):
    out = tmp_path / "pd.mcap"
    code = cli_main(
        [
            "demo",
            "--scenario",
            str(SCENARIOS / "fig9a_pd.yaml"),
            "--out",
            str(out),
            "--duration",
            "0.3",
        ]
    )
    text = capsys.readouterr().out
    assert code == 0, text
    assert "demo: fig9a_pd" in text
    assert "cycles: 300" in text


def test_demo_bad_out_folder_is_exit_2(tmp_path, capsys):
    code = cli_main(["demo", "--out", str(tmp_path / "nope" / "demo.mcap")])
    assert code == 2
    assert "--out: folder" in capsys.readouterr().err


def test_demo_of_a_scenario_naming_a_profile_file_runs_its_drive(tmp_path, capsys):
    """A lab tries its own drive: the scenario's drive section names a profile file, whose
    EDS is the emulated drives' and the daemon's both (rated_torque_mismatch's: 0x608F 2^20,
    0x6076 120 mN·m, K_t 0.05 N·m/A: 1000 per-mille is 2.4 A), and the summary gives that
    drive's units. It crashed on them, and ran drive.eds in place of the profile's."""
    import yaml

    scenario = yaml.safe_load((SCENARIOS / "hil_fig9c.yaml").read_text())
    own = REPO / "config" / "drives" / "rated_torque_mismatch.yaml"
    scenario["drive"] = {"profile": str(own)}
    (tmp_path / "own.yaml").write_text(yaml.safe_dump(scenario))
    out = tmp_path / "own.mcap"
    argv = ["demo", "--scenario", str(tmp_path / "own.yaml"), "--out", str(out)]
    code = cli_main([*argv, "--duration", "0.3"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "cycles: 300" in text
    assert "positions to 1048576 increments/rev" in text
    assert "currents to 0.1 % of 2.4 A" in text
    drives = yaml.safe_load(read_log(out).metadata["config"])["drive"]
    assert [d["profile"] for d in drives] == [str(own)] * 3
