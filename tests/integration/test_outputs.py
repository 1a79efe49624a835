"""Outputs that cannot be written: one line naming the path and the OS error, exit 2, for every
command that writes one, and for `run` before any bus is opened (before, a traceback and exit
1 after the drives were reset and configured: under systemd a restart, and the drives reset
again, in a loop).

The folders are made to refuse new files with chattr +i where the tests run as root (root
passes any mode), with mode 0555 otherwise (`helpers.unwritable`).
"""

from __future__ import annotations

import pytest
import yaml

from dedc_hil.cli import main as cli_main
from dedc_hil.config import ConfigError
from dedc_hil.config.outputs import PROBE_PREFIX, file_problem, folder_problem, output_errors
from tests.integration.test_daemon_config import (  # noqa: F401 - fixtures
    _logging_back_to_real_stderr,
    _master_frames,
    _run,
    listener,
)
from tests.integration.test_daemon_support import (
    HIL_FIG9C,
    REPO,
    Bench,
    enabling_frames,
    hil_scenario,
)
from tests.unit.helpers import unwritable

REFUSED = ("(EPERM)", "(EACCES)")  # root meets the immutable flag, a user the mode


def _refused(line: str) -> bool:
    return any(r in line for r in REFUSED)


def test_the_folder_is_proved_by_a_file_made_and_removed(tmp_path):
    assert folder_problem(tmp_path) is None
    assert list(tmp_path.iterdir()) == []  # the probe is gone
    assert folder_problem(tmp_path / "no") == f"{tmp_path / 'no'} does not exist"
    (tmp_path / "f").write_text("")
    assert folder_problem(tmp_path / "f") == f"{tmp_path / 'f'} is not a folder"
    (tmp_path / "logs").mkdir()
    with unwritable(tmp_path / "logs") as folder:
        problem = folder_problem(folder)
        assert problem is not None and problem.startswith(f"cannot create a file in {folder}: ")
        assert _refused(problem), problem
        assert not any(p.name.startswith(PROBE_PREFIX) for p in folder.iterdir())


def test_an_output_file_is_its_folder_and_itself(tmp_path):
    assert file_problem(tmp_path / "x.mcap") is None
    assert file_problem(tmp_path / "no" / "x.mcap") == f"folder {tmp_path / 'no'} does not exist"
    (tmp_path / "d").mkdir()
    assert file_problem(tmp_path / "d") == f"{tmp_path / 'd'} is a folder"
    kept = tmp_path / "kept.mcap"
    kept.write_bytes(b"old")
    assert file_problem(kept) is None and kept.read_bytes() == b"old"  # proved, not touched


def test_an_oserror_while_writing_is_one_line_naming_the_path(tmp_path):
    with pytest.raises(ConfigError) as err, output_errors(tmp_path / "x.mcap", "--out"):
        raise OSError(28, "No space left on device")
    assert str(err.value) == f"--out: {tmp_path / 'x.mcap'}: No space left on device (ENOSPC)"


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    return lines[0]


@pytest.mark.parametrize(
    "command",
    [
        ["simulate", str(REPO / "config" / "scenarios" / "fig7a_estimation.yaml"), "--out"],
        ["demo", "--out"],
        ["check", "--config", "CONFIG", "--out"],
    ],
)
def test_an_out_file_in_a_folder_that_takes_none_is_one_line_exit_2(tmp_path, capsys, command):
    logs = tmp_path / "logs"
    logs.mkdir()
    config = tmp_path / "dedc-hil.yaml"
    config.write_text(yaml.safe_dump({"scenario": str(HIL_FIG9C)}))
    args = [str(config) if a == "CONFIG" else a for a in command]
    with unwritable(logs):
        assert cli_main([*args, str(logs / "x.mcap")]) == 2
    line = _one_line(capsys)
    assert f"--out: cannot create a file in {logs}: " in line and _refused(line), line
    assert list(logs.iterdir()) == []


@pytest.mark.parametrize("where", ["record.folder", "--out"])
def test_run_refuses_a_log_folder_that_takes_no_file_before_the_bus(
    tmp_path, capsys, listener, where  # noqa: F811
):
    channel, bus = listener
    logs = tmp_path / "logs"
    logs.mkdir()
    config = tmp_path / "dedc-hil.yaml"
    config.write_text(yaml.safe_dump({"scenario": str(HIL_FIG9C), "record": {"folder": str(logs)}}))
    out = () if where == "record.folder" else ("--out", str(logs / "run.mcap"))
    with unwritable(logs):
        code, lines = _run(capsys, channel, "--config", str(config), *out)
        assert cli_main(["check", "--config", str(config), *out]) == 2  # check says the same
        check_line = _one_line(capsys)
    assert code == 2
    assert len(lines) == 1, lines
    prefix = f"{config}: record.folder: " if where == "record.folder" else "--out: "
    assert lines[0].startswith(f"dedc-hil run: {prefix}cannot create a file in {logs}: ")
    assert _refused(lines[0])
    assert lines[0] == f"dedc-hil run: {check_line}"
    assert bus.recv(0.1) is None and _master_frames(bus) == []  # no drive was touched


def test_a_folder_that_stops_taking_files_after_prepare_is_exit_2_nothing_enabled(tmp_path):
    """The log opens after bring-up; a folder changed since `prepare` is the same bad output
    (ConfigError, exit 2: not restarted), the drives configured but never enabled, left
    pre-operational."""
    logs = tmp_path / "logs"
    logs.mkdir()
    bench = Bench(logs, hil_scenario())
    try:
        daemon = bench.daemon(hil_scenario(duration_s=0.2))
        with unwritable(logs), pytest.raises(ConfigError) as err:
            daemon.run()
        text = str(err.value)
        assert "\n" not in text and _refused(text)
        assert text.startswith(f"MCAP log: {logs / 'run1.mcap'}: "), text
        assert any(0x601 <= m.arbitration_id <= 0x603 for m in bench.frames)  # configured
        assert enabling_frames(bench.frames) == []
        for node in bench.emulator.status()["nodes"].values():
            assert node["nmt"] == "PRE_OPERATIONAL" and node["applied_per_mille"] == 0
        assert all(u.bus.raw is None for u in daemon.units)  # the buses closed
    finally:
        bench.close()


def test_config_export_into_a_folder_that_takes_no_file_or_onto_a_file(tmp_path, capsys):
    etc = tmp_path / "etc"
    etc.mkdir()
    with unwritable(etc):
        assert cli_main(["config", "export", str(etc)]) == 2
        line = _one_line(capsys)
        assert line.startswith(f"dedc-hil config: export: cannot create a file in {etc}: ")
        assert _refused(line)
        assert cli_main(["config", "export", str(etc / "sub")]) == 2  # mkdir refused
        line = _one_line(capsys)
        assert line.startswith(f"dedc-hil config: export: {etc / 'sub'}: ") and _refused(line)
    assert list(etc.iterdir()) == []  # nothing written
    a_file = tmp_path / "file"
    a_file.write_text("mine")
    assert cli_main(["config", "export", str(a_file)]) == 2
    assert _one_line(capsys) == f"dedc-hil config: export: {a_file} exists and is not a folder"
    assert a_file.read_text() == "mine"
