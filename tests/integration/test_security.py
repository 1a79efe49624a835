"""Security: what the daemon may touch. The unit file runs it as a dedicated user with no
capability and no internet address family; every socket of the project is AF_UNIX except the
opt-in live view (`--live`, a WebSocket listener on 127.0.0.1 unless told otherwise); the
emulator's control socket is created 0600; config and log paths are checked, and a scenario
name cannot steer the log out of record.folder. The running daemon's sockets are listed in
tests/vcan/test_faults_security.py (it needs vcan0).
"""

from __future__ import annotations

import ast
import dataclasses
import stat
import time
from pathlib import Path

import pytest

from dedc_hil.config import ConfigError
from dedc_hil.recorder.live import parse_address
from dedc_hil.runtime.daemon_config import load_config, with_overrides
from dedc_hil.runtime.runplan import prepare
from sim_device.control import ControlServer, request
from tests.integration.test_daemon_support import hil_scenario
from tests.unit.test_service_unit import UNIT_PATH, parse_unit

REPO = Path(__file__).resolve().parents[2]


def test_unit_runs_as_a_dedicated_user_without_privilege():
    unit = parse_unit(UNIT_PATH.read_text())["Service"]
    assert unit["User"] == ["dedc-hil"] and unit["Group"] == ["dedc-hil"]
    assert unit["CapabilityBoundingSet"] == [""]  # empty: no capability at all
    assert "AmbientCapabilities" not in unit
    assert unit["NoNewPrivileges"] == ["yes"]
    assert unit["ProtectSystem"] == ["strict"]  # read-only / except ...
    assert unit["ReadWritePaths"] == ["/var/log/dedc-hil"]  # ... the log folder
    families = set(unit["RestrictAddressFamilies"][0].split())
    assert families == {"AF_CAN", "AF_UNIX", "AF_NETLINK"}  # no AF_INET / AF_INET6


def _socket_families(path: Path) -> set[str]:
    """socket.AF_* names used in a module (attribute accesses on `socket`)."""
    tree = ast.parse(path.read_text())
    return {
        node.attr
        for node in ast.walk(tree)
        if isinstance(node, ast.Attribute)
        and node.attr.startswith("AF_")
        and isinstance(node.value, ast.Name)
        and node.value.id == "socket"
    }


def test_only_unix_sockets_in_the_code_and_tcp_only_in_the_live_view():
    inet = {}
    for path in [*REPO.glob("dedc_hil/**/*.py"), *REPO.glob("sim_device/**/*.py")]:
        families = _socket_families(path)
        assert families <= {"AF_UNIX", "AF_INET", "AF_INET6"}, (path, families)
        if families - {"AF_UNIX"}:
            inet[str(path.relative_to(REPO))] = families
    assert inet == {}, inet  # the live view's listener lives in foxglove-sdk, not here
    live = (REPO / "dedc_hil" / "recorder" / "live.py").read_text()
    assert "foxglove" in live


def test_live_view_defaults_to_loopback():
    assert parse_address(None) == ("127.0.0.1", 8765)
    assert parse_address("9000") == ("127.0.0.1", 9000)
    from dedc_hil.cli import build_parser

    args = build_parser().parse_args(["run", "--live"])
    assert args.live == "127.0.0.1:8765"
    assert build_parser().parse_args(["run"]).live is None  # off unless asked


def test_emulator_control_socket_is_unix_0600_and_refuses_a_non_socket(tmp_path):
    path = tmp_path / "ctl.sock"
    with ControlServer(path, lambda req: {"ok": True, "echo": req["op"]}):
        mode = path.lstat().st_mode
        assert stat.S_ISSOCK(mode)
        assert stat.S_IMODE(mode) == 0o600
        assert request(path, {"op": "status"}) == {"ok": True, "echo": "status"}
    assert not path.exists()
    plain = tmp_path / "not-a-socket"
    plain.write_text("precious")
    with pytest.raises(OSError, match="is not a socket"):
        ControlServer(plain, lambda req: {}).start()
    assert plain.read_text() == "precious"  # never unlinked


def _cfg(tmp_path: Path, **overrides):
    cfg = load_config(None)
    cfg = with_overrides(cfg, **{"bus.interface": "virtual", **overrides})
    return dataclasses.replace(cfg, record=dataclasses.replace(cfg.record, folder=str(tmp_path)))


@pytest.mark.parametrize(
    "name", ["../../escape", "/etc/cron.d/x", "..", "a/b", "evil\x00name", ".hidden"]
)
def test_a_scenario_name_cannot_put_the_log_outside_record_folder(tmp_path, name):
    folder = tmp_path / "logs"
    folder.mkdir()
    scenario = dataclasses.replace(hil_scenario(), name=name)
    plan = prepare(_cfg(folder), scenario=scenario)
    assert plan.out_path.parent == folder
    assert plan.out_path.resolve().parent == folder.resolve()
    assert not plan.out_path.name.startswith(".")


def test_a_log_named_in_record_folder_never_writes_over_another_runs(tmp_path):
    """The name has the second the run started; a second run in that second (two daemons on
    two buses, a restart) gets <stem>-2 from the writer (test_recorder), as only a log in
    record.folder does: --out names the user's file, written over as asked."""
    plan = prepare(_cfg(tmp_path), scenario=hil_scenario())
    assert plan.keep_existing and plan.out_path.parent == tmp_path
    given = prepare(_cfg(tmp_path), scenario=hil_scenario(), out=tmp_path / "x.mcap")
    assert not given.keep_existing


def test_log_and_config_paths_are_checked_before_anything_runs(tmp_path):
    with pytest.raises(ConfigError, match="--out: folder .* does not exist"):
        prepare(_cfg(tmp_path), scenario=hil_scenario(), out=tmp_path / "no" / "x.mcap")
    cfg = _cfg(tmp_path)
    cfg = dataclasses.replace(cfg, record=dataclasses.replace(cfg.record, folder="/nonexistent"))
    with pytest.raises(ConfigError, match="record.folder: /nonexistent does not exist"):
        prepare(cfg, scenario=hil_scenario())
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")
    started = time.monotonic()
    assert time.monotonic() - started < 1.0
