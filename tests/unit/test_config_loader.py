"""The shared YAML loader: a binary or non-UTF-8 file is one line naming the file, exit 2 (for
every file the project loads: scenario, daemon config, emulator config); floats as YAML 1.2
writes them (``1e-9``) are numbers."""

from __future__ import annotations

import pytest

from dedc_hil.cli import main as hil_main
from dedc_hil.config import ConfigError, load_scenario, parse_yaml
from sim_device.__main__ import main as sim_main
from tests.unit.helpers import SCENARIOS

BINARY = bytes(range(256)) * 4  # not UTF-8 (0x80 is a continuation byte with no lead)
CONTROL = b"name: x\x00\x01\x02period_s: 0.001\n"  # UTF-8, but no YAML text (NUL)
LATIN_1 = "name: caf\u00e9\nperiod_s: 0.001\n".encode("latin-1")


@pytest.mark.parametrize(
    ("data", "problem"),
    [
        (BINARY, "not a UTF-8 text file (byte 0x80 at offset 128)"),
        (LATIN_1, "not a UTF-8 text file (byte 0xe9 at offset 9)"),
        (CONTROL, "not a YAML text file (control character U+0000 at offset 7)"),
    ],
    ids=["binary", "latin-1", "control characters"],
)
@pytest.mark.parametrize("command", ["simulate", "run", "dedc-sim"])
def test_a_file_that_is_not_yaml_text_is_one_line_exit_2(tmp_path, capsys, data, problem, command):
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(data)
    if command == "simulate":
        code = hil_main(["simulate", str(bad), "--out", str(tmp_path / "o.mcap")])
    elif command == "run":
        code = hil_main(["run", "--config", str(bad), "--out", str(tmp_path / "o.mcap")])
    else:
        code = sim_main(["--config", str(bad)])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert f"{bad}: {problem}" in lines[0]
    assert not (tmp_path / "o.mcap").exists()


def test_the_scenario_given_to_run_is_checked_the_same_way(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(BINARY)
    code = hil_main(["run", "--scenario", str(bad), "--out", str(tmp_path / "o.mcap")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert f"{bad}: not a UTF-8 text file" in err


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("1e-9", 1e-9),
        ("1E3", 1000.0),
        ("-2.5e-3", -2.5e-3),
        ("+1e2", 100.0),
        ("1.5e3", 1500.0),  # YAML 1.1 needs a signed exponent too
        (".5e3", 500.0),
        ("0.001", 0.001),
        (".inf", float("inf")),
    ],
)
def test_floats_as_yaml_1_2_writes_them_are_numbers(text, value):
    got = parse_yaml(f"x: {text}")["x"]
    assert type(got) is float and got == value


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("10", 10),
        ("0x1F", 31),  # the EDS-style hex the daemon config uses (device_type)
        ("1_000", 1000),
        ("1e", "1e"),
        ("e3", "e3"),
        ("1.2.3", "1.2.3"),
        ("yes", True),  # the rest is safe_load's, YAML 1.1 booleans included
        ("'1e-9'", "1e-9"),  # quoted stays a string
    ],
)
def test_everything_else_is_safe_loads(text, value):
    got = parse_yaml(f"x: {text}")["x"]
    assert type(got) is type(value) and got == value


def test_object_tags_are_still_refused():
    with pytest.raises(Exception, match="could not determine a constructor"):
        parse_yaml("x: !!python/object/apply:os.system ['true']")


def test_period_s_in_exponent_notation_is_read_as_a_number(tmp_path):
    text = (SCENARIOS / "fig9c_consensus_de.yaml").read_text()
    assert "period_s: 0.001" in text
    path = tmp_path / "exp.yaml"
    path.write_text(text.replace("period_s: 0.001", "period_s: 1e-3"))
    assert load_scenario(path).period_s == 1e-3
    path.write_text(text.replace("period_s: 0.001", "period_s: 2E-4"))
    assert load_scenario(path).period_s == 2e-4
    path.write_text(text.replace("period_s: 0.001", "period_s: 2e0"))
    with pytest.raises(ConfigError, match=r"period_s: must be <= 1.0, got 2.0"):
        load_scenario(path)  # a number, refused by its range (not "expected a number")
