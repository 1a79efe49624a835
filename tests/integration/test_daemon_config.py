"""Bad config: one clear line on stderr, exit code 2, and not a single frame on the bus.

Every case runs `dedc-hil run` in-process with a listener on the same virtual channel.
"""

from __future__ import annotations

import dataclasses
import sys

import can
import pytest
import yaml

from dedc_hil.cli import main as cli_main
from dedc_hil.config import load_scenario
from sim_device.config import default_config
from sim_device.emulator import Emulator
from tests.integration.test_daemon_support import HIL_FIG9C, REPO, fresh_channel


@pytest.fixture(autouse=True)
def _logging_back_to_real_stderr():
    """`dedc-hil run/demo` install a handler on the test's captured stderr; after the test it
    would be closed, so later tests get the process's own stderr back."""
    yield
    from dedc_hil.runtime.logsetup import setup_logging

    setup_logging("INFO", stream=sys.__stderr__)


EDS = REPO / "config" / "drive.eds"
# What only a master sends: NMT, SYNC, RPDOs, SDO requests.
MASTER_IDS = {0x000, 0x080} | set(range(0x201, 0x280)) | set(range(0x601, 0x680))


def _config(tmp_path, **sections) -> str:
    data = {"scenario": str(HIL_FIG9C), "drives": {"eds": str(EDS)}, "record": {}}
    for key, value in sections.items():
        if isinstance(value, dict):
            data.setdefault(key, {}).update(value)
        else:
            data[key] = value
    path = tmp_path / "dedc-hil.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def _run(capsys, channel, *args) -> tuple[int, list[str]]:
    code = cli_main(["run", "--interface", "virtual", "--channel", channel, *args])
    err = capsys.readouterr().err
    # The in-process emulator logs to the same stderr; the daemon's own lines are the rest.
    return code, [ln for ln in err.splitlines() if ln.strip() and " sim_device: " not in ln]


def _master_frames(listener: can.BusABC) -> list[can.Message]:
    frames = []
    while (msg := listener.recv(0.05)) is not None:
        if msg.arbitration_id in MASTER_IDS:
            frames.append(msg)
    return frames


def _log_to_this_tests_stderr():
    """`dedc-hil run` installs a stderr handler; an earlier test's writes to a closed capture
    (and one set up in a fixture to the setup phase's): install this test's first."""
    from dedc_hil.runtime.logsetup import setup_logging

    setup_logging("INFO", stream=sys.stderr)


@pytest.fixture
def listener():
    channel = fresh_channel()
    bus = can.Bus(interface="virtual", channel=channel)
    yield channel, bus
    bus.shutdown()


def _eds_without(section: str, tmp_path) -> str:
    text = EDS.read_text()
    start = text.index(f"[{section}]")
    end = text.index("\n[", start + 1)
    path = tmp_path / "other.eds"
    path.write_text(text[:start] + text[end + 1 :])
    return str(path)


CASES = {
    "node id out of range": (
        {"drives": {"node_ids": [1, 2, 200]}},
        (),
        "drives.node_ids: must be <= 127, got 200",
    ),
    "node ids repeated": (
        {"drives": {"node_ids": [1, 2, 2]}},
        (),
        "drives.node_ids: must be distinct, got [1, 2, 2]",
    ),
    "wrong number of drives": (
        {"drives": {"node_ids": [1, 2]}},
        (),
        "drives.node_ids: 2 drives [1, 2] for 3 links of scenario hil_fig9c",
    ),
    "missing log folder": (
        {"record": {"folder": "does-not-exist"}},
        (),
        "record.folder: ",
    ),
    "missing --out folder": ({}, ("--out", "nope/run.mcap"), "--out: folder nope does not exist"),
    "EDS missing": ({"drives": {"eds": "nowhere.eds"}}, (), "nowhere.eds: EDS file not found"),
    "unknown interface": ({"bus": {"interface": "nosuchcan"}}, (), "bus.interface: unknown"),
    "period of 0": ({}, ("--scenario", "PERIOD0"), "period_s: must be > 0, got 0"),
    "negative duration": ({}, ("--duration", "-1"), "--duration: must be >= 0"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_config_one_line_exit_2_nothing_sent(tmp_path, capsys, listener, case, monkeypatch):
    channel, bus = listener
    sections, extra, expect = CASES[case]
    monkeypatch.chdir(tmp_path)
    if "PERIOD0" in extra:
        bad = tmp_path / "period0.yaml"
        bad.write_text(HIL_FIG9C.read_text().replace("period_s: 0.001", "period_s: 0"))
        extra = ("--scenario", str(bad))
    if "--out" not in extra:
        extra = (*extra, "--out", str(tmp_path / "run.mcap"))
        if case == "missing log folder":
            extra = ()
    config = _config(tmp_path, **sections)
    if case == "unknown interface":
        code = cli_main(["run", "--config", config, "--out", str(tmp_path / "run.mcap")])
        lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    else:
        code, lines = _run(capsys, channel, "--config", config, *extra)
    assert code == 2
    assert len(lines) == 1, lines
    assert lines[0].startswith("dedc-hil run: ")
    assert expect in lines[0]
    assert bus.recv(0.1) is None  # not one frame: the bus was not even opened
    assert not (tmp_path / "run.mcap").exists()


@pytest.mark.parametrize(
    ("variant", "expect"),
    [
        ("lacks 6071", "cst_default.yaml: 0x6071: RPDO1: missing from the EDS"),
        ("garbage", "not a readable EDS"),
        ("device type", "0x1000 device type: EDS says 0x00020191, the config expects 0x00020192"),
    ],
)
def test_wrong_eds(tmp_path, capsys, listener, variant, expect):
    channel, bus = listener
    if variant == "lacks 6071":
        eds = _eds_without("6071", tmp_path)
    elif variant == "garbage":
        eds = str(tmp_path / "garbage.eds")
        (tmp_path / "garbage.eds").write_text("this is not an EDS\n\x00\x01")
    else:
        eds = str(tmp_path / "other.eds")
        (tmp_path / "other.eds").write_text(
            EDS.read_text().replace("DefaultValue=0x00020192", "DefaultValue=0x00020191")
        )
    config = _config(tmp_path, drives={"eds": eds})
    code, lines = _run(capsys, channel, "--config", config, "--out", str(tmp_path / "r.mcap"))
    assert code == 2
    assert len(lines) == 1, lines
    assert expect in lines[0]
    assert bus.recv(0.1) is None


def test_unknown_drive_id_is_found_by_listening_first(tmp_path, capsys, listener):
    """Drives 1..3 are on the bus and heartbeat; a config naming node 4 is refused before
    the daemon sends anything (no NMT reset of a node that is not there)."""
    channel, bus = listener
    _log_to_this_tests_stderr()
    scenario = load_scenario(HIL_FIG9C)
    sim_cfg = dataclasses.replace(default_config(), interface="virtual", channel=channel)
    emulator_bus = can.Bus(interface="virtual", channel=channel)
    try:
        with Emulator(sim_cfg, scenario, emulator_bus):
            checks = {"max_following_error_rad": 0.5, "max_saturated_s": 0.5}  # no warning
            config = _config(tmp_path, drives={"node_ids": [1, 2, 4]}, faults=checks)
            code, lines = _run(
                capsys, channel, "--config", config, "--out", str(tmp_path / "r.mcap")
            )
    finally:
        emulator_bus.shutdown()
    assert code == 2
    assert lines == [
        f"dedc-hil run: {config}: drives.node_ids: node 4 not on the bus (heard node 1, 2 "
        "within 0.5 s; asked node 4 by one SDO read of 0x1000 each (0x600+id): no answer "
        "within 0.5 s); nothing else was sent"
    ]
    # Node 4 was asked once whether it is there (an SDO upload of 0x1000:00); nothing else.
    sent = [(m.arbitration_id, bytes(m.data)) for m in _master_frames(bus)]
    assert sent == [(0x604, bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]))]


def test_a_silent_drive_that_answers_sdo_is_on_the_bus(tmp_path, caplog):
    """Drive 2 was power-cycled since the last run: its 0x1017 is CiA 301's default 0, so it
    says nothing while drives 1 and 3 still heartbeat. Asked by an SDO read of 0x1000 it
    answers: not a wrong node id; bring-up configures it with the others and the run ends
    OK (before: refused, exit 2, "node 2 not on the bus")."""
    from dedc_hil.config import ExitCode
    from tests.integration.test_daemon_support import hil_scenario, run_hil

    with caplog.at_level("INFO", logger="dedc_hil.daemon"):
        run = run_hil(tmp_path, hil_scenario(duration_s=0.2), sim={"heartbeat_off_nodes": (2,)})
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    assert run.report.cycles == 200
    said = [r.getMessage() for r in caplog.records if "SDO read" in r.getMessage()]
    assert said == [
        "node 2 silent within 0.50 s (heartbeat off?) but answered an SDO read of 0x1000: "
        "on the bus"
    ]


def test_a_drive_that_never_boots_is_a_runtime_fault_naming_it(tmp_path, capsys, listener):
    """With nobody heard (heartbeats off), the reset goes out and the boot-up timeout names
    the drive and the step: exit 1, not 2."""
    channel, bus = listener
    config = _config(tmp_path, drives={"boot_timeout_s": 0.2, "presence_check_s": 0.05})
    code, lines = _run(capsys, channel, "--config", config, "--out", str(tmp_path / "r.mcap"))
    assert code == 1
    assert (
        "fault: drive node 1: NMT reset -> boot-up: no boot-up message (0x701) within 0.2 s"
        in (lines[-1])
    )
    nmt = [m for m in _master_frames(bus) if m.arbitration_id == 0]
    assert [bytes(m.data) for m in nmt[:3]] == [b"\x81\x01", b"\x81\x02", b"\x81\x03"]


def test_the_no_drive_heard_warning_names_its_bus(caplog):
    """With several buses every line about a bus's drives starts with `bus CHANNEL: `, the
    presence check's warning too (before: bare, then a fault naming the bus)."""
    from types import SimpleNamespace

    from dedc_hil.runtime.daemon_config import DrivesCfg
    from dedc_hil.runtime.startup import presence_check

    silent = SimpleNamespace(recv=lambda timeout_s: None)
    with caplog.at_level("WARNING", logger="dedc_hil"):
        d = DrivesCfg(presence_check_s=0.01)
        presence_check(silent, d, "config", "buses[1]", "bus vcan1: ")
    assert [r.getMessage() for r in caplog.records] == [
        "bus vcan1: no drive heard within 0.01 s (heartbeats off?); going on with NMT reset"
    ]


def test_a_config_with_the_control_checks_off_is_warned_of():
    """The schema's default leaves both loss-of-control checks off (a frozen encoder pinned
    the command at 65.5 A for a whole run, exit 0, with the built-in config): the daemon
    says so in the journal and /events; the shipped config sets them and is not warned."""
    from dedc_hil.runtime.daemon_config import control_checks_off, load_config

    assert control_checks_off(load_config(None)) == (
        "faults.max_following_error_rad and faults.max_saturated_s null: a frozen or jumping "
        "encoder is not caught by these checks (config/dedc-hil.yaml sets 0.5 rad and 0.5 s)"
    )
    assert control_checks_off(load_config(REPO / "config" / "dedc-hil.yaml")) is None
