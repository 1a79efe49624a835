"""Bad scenario files stop with one line naming file, field and problem, exit 2, no traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from dedc_hil.compose import controller_params
from dedc_hil.config import (
    ConfigError,
    DriveUnits,
    load_controller_part,
    load_plant_part,
    load_scenario,
)
from dedc_hil.resources import TABLE_II_SCENARIO, shipped, table_ii_plant
from sim_device.config import build_scenario, default_config
from tests.unit.helpers import SCENARIOS, scenario_dict


def _write(tmp_path, data, name="bad.yaml"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def _mutated(change):
    data = scenario_dict("fig9c_consensus_de")
    change(data)
    return data


BAD = {
    "unknown key": (
        lambda d: d["controller"].update(gain_schedule=1),
        "controller.gain_schedule: unknown key",
    ),
    "wrong type": (
        lambda d: d.update(period_s="fast"),
        "period_s: expected a number, got str 'fast'",
    ),
    "negative inertia": (
        lambda d: d["plant"]["links"][1].update(J=-0.0004),
        "plant.links[1].J: must be > 0, got -0.0004",
    ),
    "non-square adjacency": (
        lambda d: d["controller"]["consensus"].update(graph=[[0, 1, 1], [1, 0], [1, 1, 0]]),
        "controller.consensus.graph: adjacency matrix must be square",
    ),
    "adjacency for the wrong number of links": (
        lambda d: d["controller"]["consensus"].update(graph=[[0, 1], [1, 0]]),
        "controller.consensus.graph: adjacency matrix is 2x2 for 3 links",
    ),
    "missing field": (
        lambda d: d["plant"]["links"][0].pop("K"),
        "plant.links[0].K: missing field",
    ),
    "per-link list of the wrong length": (
        lambda d: d["disturbances"][0].update(value=[0.02, 0.09]),
        "disturbances[0].value: has 2 entries for 3 links",
    ),
    "unknown graph name": (
        lambda d: d["controller"]["consensus"].update(graph="star"),
        "controller.consensus.graph: expected",
    ),
    "zero period": (lambda d: d.update(period_s=0), "period_s: must be > 0, got 0"),
    "not finite": (lambda d: d.update(duration_s=float("inf")), "duration_s: must be finite"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenario_names_file_field_and_problem(tmp_path, case):
    change, expected = BAD[case]
    path = _write(tmp_path, _mutated(change))
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    text = str(err.value)
    assert "\n" not in text
    assert text.startswith(f"{path}: ")
    assert expected in text


def test_bad_yaml_and_object_tags_are_rejected(tmp_path):
    path = _write(tmp_path, "name: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML at line"):
        load_scenario(path)
    # safe_load only: a tag that would construct a Python object is an error, never run.
    path = _write(tmp_path, "name: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_scenario(path)
    with pytest.raises(ConfigError, match="cannot read"):
        load_scenario(tmp_path / "missing.yaml")


def test_every_shipped_scenario_loads():
    for path in sorted(SCENARIOS.glob("*.yaml")):
        scenario = load_scenario(path)
        assert scenario.name == path.stem


def test_cli_bad_scenario_exits_2_with_one_line(tmp_path):
    path = _write(tmp_path, _mutated(lambda d: d["plant"]["links"][1].update(J=-1.0)))
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dedc_hil.cli",
            "simulate",
            str(path),
            "--out",
            str(tmp_path / "o.mcap"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert f"{path}: plant.links[1].J: must be > 0" in lines[0]
    assert not (tmp_path / "o.mcap").exists()


# --- the parts: each reader loads the part it needs -------------------------------------------

DRIVE = {"encoder_counts_per_rev": 4096, "rated_current_A": 2.0}


def test_every_shipped_scenario_loads_the_same_for_each_side():
    for path in sorted(SCENARIOS.glob("*.yaml")):
        whole = load_scenario(path)
        assert load_controller_part(path) == whole
        assert load_plant_part(path) == whole
        n = len(whole.plant.links)
        assert whole.controller_part().n_links == whole.plant_part().n_links == n


def test_a_scenario_without_plant_loads_for_the_controller_side(tmp_path):
    data = _mutated(lambda d: d.pop("plant"))
    data["disturbances"] = []
    data["drive"] = [dict(DRIVE, rated_current_A=a) for a in (1.0, 2.0, 3.0)]
    path = _write(tmp_path, data)
    scenario = load_controller_part(path)
    assert scenario.plant is None and scenario.n_links == 3  # the count from drive's list
    params = controller_params(scenario)
    assert params.n_links == 3
    assert list(params.rated_current_A) == [1.0, 2.0, 3.0]
    with pytest.raises(ConfigError, match=r"has no plant part"):
        scenario.plant_part()
    with pytest.raises(ConfigError) as err:
        load_scenario(path)  # simulate needs both parts
    assert str(err.value) == f"{path}: plant: missing field"


def test_a_scenario_without_plant_needs_a_per_link_list_for_the_link_count(tmp_path):
    data = _mutated(lambda d: d.pop("plant"))
    data["disturbances"] = []
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError) as err:
        load_controller_part(path)
    assert str(err.value).startswith(f"{path}: plant: missing field (without a plant")
    data["controller"]["current_limit_A"] = [5.0, 5.0]  # a list in the controller counts too
    assert load_controller_part(_write(tmp_path, data)).n_links == 2
    # Lists that disagree: the drive's list gives the count, the other is named.
    with pytest.raises(ConfigError) as err:
        load_controller_part(_write(tmp_path, dict(data, drive=[DRIVE] * 3)))
    assert str(err.value).endswith("controller.current_limit_A: has 2 entries for 3 links")


def test_a_scenario_without_controller_loads_for_the_plant_side(tmp_path):
    data = _mutated(lambda d: [d.pop("controller"), d.pop("trajectory")])
    path = _write(tmp_path, data)
    scenario = load_plant_part(path)
    assert scenario.controller is None and scenario.trajectory is None
    assert scenario.plant_part().plant == load_scenario(SCENARIOS / "fig9c_consensus_de.yaml").plant
    with pytest.raises(ConfigError, match=r"has no controller part"):
        controller_params(scenario)
    emulated = build_scenario(default_config(), path)  # the emulator reads it as it is
    assert emulated.controller is None and emulated.drive == default_config().drive
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    assert str(err.value) == f"{path}: controller: missing field"
    # A part its reader needs may not be null either, as before the split.
    path = _write(tmp_path, _mutated(lambda d: d.update(plant=None)))
    with pytest.raises(ConfigError) as err:
        load_plant_part(path)
    assert str(err.value) == f"{path}: plant: expected a mapping, got null"


def test_the_emulator_default_has_no_controller_and_the_table_ii_links_of_fig9a():
    scenario = build_scenario(default_config())
    assert scenario.controller is None
    assert scenario.plant == table_ii_plant() == load_scenario(shipped(TABLE_II_SCENARIO)).plant


def test_drive_units_one_for_all_or_one_per_link(tmp_path):
    one = load_scenario(_write(tmp_path, _mutated(lambda d: d.update(drive=DRIVE)), "one.yaml"))
    per_link = [dict(DRIVE, encoder_counts_per_rev=c) for c in (4096, 8192, 1 << 20)]
    each = load_scenario(
        _write(tmp_path, _mutated(lambda d: d.update(drive=per_link)), "each.yaml")
    )
    assert one.drive_units() == (DriveUnits(**DRIVE),) * 3
    assert [d.encoder_counts_per_rev for d in each.drive_units()] == [4096, 8192, 1 << 20]
    assert each.controller_part().drive == each.plant_part().drive == each.drive_units()
    # The single form gives the core the same numbers as before (compare.py checks the runs).
    assert list(controller_params(one).rated_current_A) == [2.0, 2.0, 2.0]


DRIVE_BAD = {
    "one mapping, bad value": (
        DRIVE | {"rated_current_A": -1.0},
        "drive.rated_current_A: must be > 0",
    ),
    "one mapping, unknown key": (DRIVE | {"gear": 2}, "drive.gear: unknown key"),
    "list, bad entry": (
        [DRIVE, DRIVE | {"encoder_counts_per_rev": 0}, DRIVE],
        "drive[1].encoder_counts_per_rev: must be > 0, got 0",
    ),
    "list, wrong length": ([DRIVE, DRIVE], "drive: has 2 entries for 3 links"),
    "neither": ("4096", "drive: expected mapping or list of mapping or null, got str '4096'"),
}


@pytest.mark.parametrize("case", sorted(DRIVE_BAD))
def test_bad_drive_units_name_the_field(tmp_path, case):
    value, expected = DRIVE_BAD[case]
    path = _write(tmp_path, _mutated(lambda d: d.update(drive=value)))
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    assert str(err.value).startswith(f"{path}: {expected}")


def test_the_schema_knows_the_excitations_the_core_generates():
    # config and control import nothing of each other, so each names the kinds; a kind added
    # to one only would load and then fail in the core (or be refused while the core has it).
    from dedc_hil.config import scenario as schema
    from dedc_hil.control import trajectory

    assert schema.EXCITATIONS == trajectory.EXCITATIONS
