"""The shipped configuration as package data: found through importlib.resources, every file
of config/ covered by the wheel's package-data globs, exported for editing."""

from __future__ import annotations

import dataclasses
import fnmatch
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from dedc_hil.cli import main
from dedc_hil.config import ConfigError, DriveUnits, load_scenario
from dedc_hil.resources import config_dir, export_config, shipped, shipped_files
from dedc_hil.runtime.daemon_config import load_config
from dedc_hil.runtime.runplan import node_profiles, prepare

REPO = Path(__file__).resolve().parents[2]


def test_shipped_files_are_the_checkouts_config_folder():
    # The dev venv is an editable install: the package must resolve to this checkout's config/.
    assert config_dir().resolve() == (REPO / "config").resolve()
    names = {str(p) for p in shipped_files()}
    shipped = ("dedc-hil.yaml", "sim.yaml", "drive.eds", "drive.dbc", "dedc-hil.service")
    for expected in (*shipped, "60-dedc-hil.rules"):
        assert expected in names
    assert "scenarios/hil_fig9c.yaml" in names
    assert not any("__init__" in n or "__pycache__" in n for n in names)


def test_every_tracked_config_file_is_in_the_wheels_package_data():
    globs = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"
    ]["dedc_hil_config"]
    tracked = subprocess.run(
        ["git", "ls-files", "config"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.split()
    assert tracked
    missing = [
        path
        for path in tracked
        if not path.endswith("__init__.py")
        and not any(fnmatch.fnmatch(path.removeprefix("config/"), g) for g in globs)
    ]
    assert missing == [], f"not shipped in the wheel: {missing}"


def test_export_writes_a_config_that_loads_and_refuses_to_overwrite(tmp_path):
    written = export_config(tmp_path)
    assert sorted(p.relative_to(tmp_path) for p in written) == shipped_files()
    assert (tmp_path / "drive.eds").read_bytes() == shipped("drive.eds").read_bytes()
    cfg = load_config(tmp_path / "dedc-hil.yaml")
    # Relative paths in the exported daemon config point into the export, not the package.
    assert cfg.drives.eds is None  # each node's object dictionary is its drive profile's
    assert Path(cfg.scenario).is_file() and Path(cfg.scenario).is_relative_to(tmp_path)
    # A profile name means the export's own drives/NAME.yaml (the user may edit it), for the
    # config's and for the scenario's drive section alike.
    exported = tmp_path / "drives" / "cst_default.yaml"
    exported.write_text(exported.read_text().replace("name: cst_default", "name: edited"))
    scenario = dataclasses.replace(
        load_scenario(cfg.scenario), drive=DriveUnits(profile="cst_default")
    )
    plan = prepare(cfg, scenario=scenario, out=tmp_path / "run.mcap")
    assert [p.name for p in plan.profiles] == ["edited"] * len(cfg.drives.node_ids)
    assert all(Path(p.eds).is_relative_to(tmp_path) for p in plan.profiles)
    assert {d.profile for d in plan.scenario.drive_units()} == {str(exported)}
    assert all(p.name == "edited" for p in node_profiles(cfg, plan.scenario))

    edited = tmp_path / "dedc-hil.yaml"
    edited.write_text(edited.read_text() + "# edited\n")
    with pytest.raises(ConfigError, match=r"exists; use --force"):
        export_config(tmp_path)
    assert edited.read_text().endswith("# edited\n")
    export_config(tmp_path, force=True)
    assert edited.read_text() == shipped("dedc-hil.yaml").read_text()


def test_config_export_cli_exit_codes(tmp_path, capsys):
    assert main(["config", "export", str(tmp_path / "etc")]) == 0
    assert main(["config", "export", str(tmp_path / "etc")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dedc-hil config: ") and "--force" in err[0]
    assert main(["config", "export", "--force", str(tmp_path / "etc")]) == 0


def test_plot_without_matplotlib_says_which_extra(tmp_path):
    """matplotlib is the `plot` extra: blocked here, `plot` fails in one line with exit 2."""
    code = (
        "import sys; sys.modules['matplotlib'] = None\n"
        "from dedc_hil.cli import main\n"
        f"sys.exit(main(['plot', {str(tmp_path / 'x.mcap')!r}, '-o', {str(tmp_path / 'x.png')!r}]))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == (
        "dedc-hil plot: matplotlib is not installed: pip install 'dedc-hil[plot]'"
    )
