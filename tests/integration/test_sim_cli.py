"""`dedc-sim` / `python -m sim_device`: exit codes, one-line errors, signals, control socket.

The process talks on python-can's `virtual` bus here (nothing else can reach it, which is
fine for what is checked); across processes on vcan0: tests/vcan/.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim_device import control
from sim_device.__main__ import main

ROOT = Path(__file__).resolve().parents[2]
SIM = [sys.executable, "-m", "sim_device"]


def run(*args, timeout=30):
    return subprocess.run(
        [*SIM, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout, check=False
    )


def one_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    return lines[0]


def test_runs_for_a_duration_and_exits_0():
    p = run("--interface", "virtual", "--channel", "cli-a", "--duration", "0.5")
    assert p.returncode == 0, p.stderr
    assert "boot-up" in p.stderr and "stopped after" in p.stderr


def test_bad_config_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "sim.yaml"
    bad.write_text("node_ids: [1, 1]\n")
    p = run("--config", str(bad))
    assert p.returncode == 2
    assert one_line(p.stderr) == f"dedc-sim: {bad}: node_ids: node ids must be unique"
    bad.write_text("watchdog: {sync_timeout_s: -1}\n")
    p = run("--config", str(bad))
    assert p.returncode == 2
    assert "watchdog.sync_timeout_s: must be >= 0" in one_line(p.stderr)
    bad.write_text("heartbeat: 10\n")
    assert "heartbeat: unknown key" in one_line(run("--config", str(bad)).stderr)


def test_scenario_that_does_not_fit_the_node_ids(tmp_path):
    scen = tmp_path / "two.yaml"
    scen.write_text(
        "name: two\nperiod_s: 0.001\nduration_s: 1.0\n"
        "plant: {links: [{K: 0.02, J: 0.0004, B: 0.001}, {K: 0.02, J: 0.0004, B: 0.001}]}\n"
        "controller: {desired_model: {K: 0.02, J: 0.0004, B: 0.001}, current_limit_A: 1.0,"
        " open_loop: {current_A: 0.0}}\n"
        "trajectory: {kind: hold}\n"
    )
    p = run("--interface", "virtual", "--scenario", str(scen))
    assert p.returncode == 2
    assert one_line(p.stderr) == (
        f"dedc-sim: {scen}: plant.links: has 2 links for 3 node ids [1, 2, 3]"
    )
    p = run("--scenario", str(tmp_path / "missing.yaml"))
    assert p.returncode == 2 and "cannot read" in one_line(p.stderr)


def test_bad_usage_exit_2():
    p = run("--mode", "sometimes")
    assert p.returncode == 2 and "invalid choice" in one_line(p.stderr)
    p = run("--duration", "-1", "--interface", "virtual")
    assert p.returncode == 2 and "--duration" in one_line(p.stderr)


def test_bus_that_cannot_be_opened_is_exit_1():
    p = run("--interface", "no-such-interface", "--channel", "x")
    assert p.returncode == 1
    assert one_line(p.stderr).startswith("dedc-sim: cannot open no-such-interface channel x")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_is_a_clean_stop(sig):
    p = subprocess.Popen(
        [*SIM, "--interface", "virtual", "--channel", "cli-b"],
        cwd=ROOT,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for_line(p, "boot-up")
        p.send_signal(sig)
        assert p.wait(10) == 0
    finally:
        p.kill()


def test_control_socket_and_signals(tmp_path):
    sock = tmp_path / "ctl.sock"
    cfg = tmp_path / "sim.yaml"
    cfg.write_text(
        f"eds: {ROOT / 'config' / 'drive.eds'}\n"
        "faults:\n  on_sigusr1: [{kind: silent, nodes: [2]}]\n"
    )
    p = subprocess.Popen(
        [*SIM, "--config", str(cfg), "--interface", "virtual", "--control-socket", str(sock)],
        cwd=ROOT,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for_line(p, "control socket at")
        assert oct(os.stat(sock).st_mode & 0o777) == "0o600"
        reply = control.request(
            sock, {"op": "inject", "fault": {"kind": "drop_tpdo", "probability": 0.5}}
        )
        assert reply["ok"] and reply["id"] == 1
        p.send_signal(signal.SIGUSR1)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            faults = control.request(sock, {"op": "list"})["faults"]
            if len(faults) == 2:
                break
            time.sleep(0.05)
        assert [f["kind"] for f in faults] == ["drop_tpdo", "silent"]
        assert faults[1]["nodes"] == [2]
        # node 2 goes silent at the emulator's next tick (windows are applied between SYNCs)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            nodes = control.request(sock, {"op": "status"})["nodes"]
            if nodes["2"]["silent"]:
                break
            time.sleep(0.05)
        assert {n: v["silent"] for n, v in nodes.items()} == {"1": False, "2": True, "3": False}
        p.send_signal(signal.SIGUSR2)
        deadline = time.monotonic() + 5
        while control.request(sock, {"op": "list"})["faults"] and time.monotonic() < deadline:
            time.sleep(0.05)
        assert control.request(sock, {"op": "list"})["faults"] == []
        assert control.request(sock, {"op": "stop"}) == {"ok": True}
        assert p.wait(10) == 0
        assert not sock.exists()
    finally:
        p.kill()


def test_truth_file_from_the_command_line(tmp_path):
    out = tmp_path / "truth.mcap"
    p = run("--interface", "virtual", "--truth", str(out), "--duration", "0.3")
    assert p.returncode == 0, p.stderr
    assert out.exists() and out.stat().st_size > 0  # no SYNC, so no period: a valid empty log
    p = run("--interface", "virtual", "--truth", str(tmp_path / "no" / "dir.mcap"))
    assert p.returncode == 2 and "--truth" in one_line(p.stderr)


def test_main_in_process_returns_2_on_bad_config(tmp_path, capsys):
    bad = tmp_path / "sim.yaml"
    bad.write_text("mode: sideways\n")
    assert main(["--config", str(bad)]) == 2
    assert "mode: expected one of 'lockstep' or 'realtime'" in capsys.readouterr().err


def _wait_for_line(p: subprocess.Popen, text: str, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline:
        line = p.stderr.readline()
        if not line:
            if p.poll() is not None:
                break
            continue
        seen.append(line)
        if text in line:
            return
    raise AssertionError(f"{text!r} not seen; stderr: {''.join(seen)}")


def test_the_defaults_are_the_shipped_sim_yaml_from_any_folder(tmp_path, monkeypatch):
    """Outside the checkout dedc-sim took the schema's defaults instead: an in-process
    `virtual` bus ("on Virtual bus channel vcan0", exit 0, nobody to talk to) where the
    shipped config/sim.yaml, the installed wheel's, and the daemon say socketcan."""
    from dedc_hil.resources import shipped
    from sim_device.__main__ import _load, build_parser
    from sim_device.config import default_config, load_sim_config

    monkeypatch.chdir(tmp_path)
    cfg, _ = _load(build_parser().parse_args([]))
    assert cfg == load_sim_config(shipped("sim.yaml"))
    assert cfg.interface == "socketcan" == default_config().interface  # the schema's agrees
    cfg, _ = _load(build_parser().parse_args(["--interface", "virtual"]))
    assert cfg.interface == "virtual"
    # As a process from that folder: SocketCAN (no such interface here: exit 1, one line) ...
    p = subprocess.run(
        [*SIM, "--channel", "dedc-absent0", "--duration", "0.3"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert p.returncode == 1
    assert one_line(p.stderr).startswith("dedc-sim: cannot open socketcan channel dedc-absent0")
    # ... and an explicit virtual bus still works from anywhere
    p = subprocess.run(
        [*SIM, "--interface", "virtual", "--channel", "cli-c", "--duration", "0.3"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert p.returncode == 0 and "boot-up" in p.stderr, p.stderr
