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
from tests.unit.helpers import scenario_dict, unwritable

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


# -- the log commands, design and dedc-sim: refused before the work, one line during it --------

SWEEP_SPEC = """\
base: base.yaml
vary:
  - {name: J, path: "plant.links[*].J", scale: true,
     distribution: {kind: uniform, low: 0.8, high: 1.2}}
runs: 2
seed: 1
"""


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A short simulate log and a two-member sweep spec: what the commands read."""
    folder = tmp_path_factory.mktemp("inputs")
    base = scenario_dict("fig9c_consensus_de")
    base["duration_s"] = 0.05
    (folder / "base.yaml").write_text(yaml.safe_dump(base))
    log = folder / "log.mcap"
    assert cli_main(["simulate", str(folder / "base.yaml"), "--out", str(log)]) == 0
    (folder / "spec.yaml").write_text(SWEEP_SPEC)
    return {"LOG": str(log), "SPEC": str(folder / "spec.yaml")}


# command line (OUT: the folder that takes no file), the option named, what does the work
REFUSED_BEFORE = {
    "plot": (["plot", "LOG", "-o", "OUT/p.png"], "--out", "dedc_hil.analysis.plot.plot_logs"),
    "identify": (
        ["identify", "LOG", "--out", "OUT/plant.yaml"],
        "--out",
        "dedc_hil.analysis.identify.identify_log",
    ),
    "export --csv into": (["export", "LOG", "--csv", "OUT"], "--csv", "EXPORT.export_csv"),
    "export --csv new": (["export", "LOG", "--csv", "OUT/csv"], "--csv", "EXPORT.export_csv"),
    "export --candump": (
        ["export", "LOG", "--candump", "OUT/can.log"],
        "--candump",
        "EXPORT.export_candump",
    ),
    "sweep into": (["sweep", "SPEC", "--out", "OUT"], "--out", "SWEEP.in_process"),
    "sweep new": (["sweep", "SPEC", "--out", "OUT/sweep"], "--out", "SWEEP.in_process"),
    "design --out": (["design", "--out", "OUT/de.yaml"], "--out", "DESIGN.design_de"),
    "design --plot": (["design", "--plot", "OUT/de.png"], "--plot", "DESIGN.design_de"),
    "dedc-sim --truth": (
        ["dedc-sim", "--interface", "virtual", "--truth", "OUT/truth.mcap"],
        "--truth",
        "can.Bus",
    ),
}
MODULES = {
    "EXPORT": "dedc_hil.analysis.export",
    "SWEEP": "dedc_hil.analysis.sweep.engines",
    "DESIGN": "dedc_hil.control.design",
}


def _main(argv: list[str]) -> tuple[int, str]:
    """The exit code, and the prefix of its error lines."""
    if argv[0] == "dedc-sim":
        from sim_device.__main__ import main as sim_main

        return sim_main(argv[1:]), "dedc-sim: "
    return cli_main(argv), f"dedc-hil {argv[0]}: "


def _argv(command: list[str], inputs: dict, out) -> list[str]:
    return [
        a.replace("OUT", str(out)) if "OUT" in a else inputs.get(a, a) for a in command
    ]


@pytest.mark.parametrize("case", sorted(REFUSED_BEFORE))
def test_an_output_that_takes_no_file_is_refused_before_the_work(
    tmp_path, capsys, monkeypatch, inputs, case
):
    """Before: identify, sweep and plot found it once the fit, the members or the figure were
    done (minutes), dedc-sim once the bus was open (a traceback, exit 1)."""
    command, where, work = REFUSED_BEFORE[case]
    if command[0] == "sweep":
        pytest.importorskip("pyarrow")
    if command[0] in ("plot", "design"):
        pytest.importorskip("matplotlib")
    module, _, name = work.rpartition(".")

    def started(*args, **kwargs):
        raise AssertionError(f"{work} ran before the output was proved")

    monkeypatch.setattr(f"{MODULES.get(module, module)}.{name}", started)
    out = tmp_path / "out"
    out.mkdir()
    with unwritable(out):
        code, prefix = _main(_argv(command, inputs, out))
        assert list(out.iterdir()) == []
    line = _one_line(capsys)
    assert code == 2
    assert line.startswith(f"{prefix}{where}: cannot create a file in {out}: "), line
    assert _refused(line), line


@pytest.mark.parametrize(
    "command",
    [["plot", "LOG", "-o", "OUT/p.png"], ["design", "--plot", "OUT/p.png"]],
    ids=["plot", "design --plot"],
)
def test_a_full_disk_under_the_figure_is_one_line_exit_2(
    tmp_path, capsys, monkeypatch, inputs, command
):
    pytest.importorskip("matplotlib")
    from matplotlib.figure import Figure

    def full(self, fname, *args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Figure, "savefig", full)
    code, prefix = _main(_argv(command, inputs, tmp_path))
    where = "--out" if command[0] == "plot" else "--plot"
    assert code == 2
    line = _one_line(capsys)
    assert line == f"{prefix}{where}: {tmp_path / 'p.png'}: No space left on device (ENOSPC)"


class _FullDisk:
    """A file on a full disk: what was written was buffered, the flush at close fails."""

    def __init__(self, *args, **kwargs):
        pass

    def write(self, data):
        return len(data)

    def close(self):
        raise OSError(28, "No space left on device")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@pytest.mark.parametrize("option", ["--csv", "--candump"])
def test_export_onto_a_full_disk_is_one_line_exit_2(tmp_path, capsys, monkeypatch, inputs, option):
    from dedc_hil.analysis import export

    monkeypatch.setattr(export, "open", _FullDisk, raising=False)  # the export's files only
    out = tmp_path / ("csv" if option == "--csv" else "can.log")
    assert cli_main(["export", inputs["LOG"], option, str(out)]) == 2
    assert _one_line(capsys) == (
        f"dedc-hil export: {option}: {out}: No space left on device (ENOSPC)"
    )


def test_identify_out_that_became_a_folder_during_the_fit_is_one_line_exit_2(
    tmp_path, capsys, monkeypatch, inputs
):
    """Before: an IsADirectoryError traceback (exit 1) after the fit."""
    from types import SimpleNamespace

    from dedc_hil.analysis import identify

    out = tmp_path / "plant.yaml"

    def fit(*args, **kwargs):
        out.mkdir()  # the path changed while the fit ran
        return SimpleNamespace(ok=True, links=[], as_dict=lambda: {})

    monkeypatch.setattr(identify, "identify_log", fit)
    monkeypatch.setattr(identify, "plant_fragment", lambda result: "plant: {}\n")
    assert cli_main(["identify", inputs["LOG"], "--json", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == f"dedc-hil identify: --out: {out}: Is a directory (EISDIR)\n"


def test_sweep_onto_a_full_disk_is_one_line_exit_2(tmp_path, capsys, monkeypatch, inputs):
    """Before: an OSError traceback when the first part was saved."""
    pytest.importorskip("pyarrow")
    from dedc_hil.analysis.sweep import engines, results

    def rows(spec, work, batch):
        for ids in work:
            yield [{"member": k} for k in ids]

    def full(table, path):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(engines, "in_process", rows)
    monkeypatch.setattr(results, "_write_atomic", full)
    out = tmp_path / "sweep"
    assert cli_main(["sweep", inputs["SPEC"], "--out", str(out)]) == 2
    line = _one_line(capsys)
    assert line == f"dedc-hil sweep: --out: {out}: No space left on device (ENOSPC)"
    assert (out / "sweep.yaml").is_file()  # what it did write is kept


def test_dedc_sim_truth_that_fails_while_written_is_exit_2_naming_it(
    tmp_path, capsys, monkeypatch
):
    """The emulation runs on (the writer thread keeps the error from it); the exit code and
    the last line say so. Before: an ERROR log line and exit 0."""
    from dedc_hil.recorder.writer import McapLog
    from sim_device.__main__ import main as sim_main

    def full(self):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(McapLog, "_close_file", full)
    out = tmp_path / "truth.mcap"
    argv = ["--interface", "virtual", "--channel", "outputs-truth", "--truth", str(out)]
    assert sim_main([*argv, "--duration", "0.2"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last == f"dedc-sim: --truth: {out}: No space left on device (ENOSPC)"
