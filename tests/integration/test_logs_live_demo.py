"""`dedc-hil demo --live`: a Foxglove WebSocket client subscribed to /cycle during a demo run
receives cycles byte-identical to the demo's log.

Skipped until the daemon's `demo` command has the `--live` option (docs/NOTES-live.md describes
the integration); tests/unit/test_live.py covers the same path with a simulate run.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("foxglove")

from tests.unit.test_live import FoxgloveClient, log_payloads  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def connect_when_up(port: int, process: subprocess.Popen, timeout_s: float = 20.0):
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return FoxgloveClient("127.0.0.1", port)
        except (ConnectionRefusedError, AssertionError, ConnectionError):
            if process.poll() is not None or time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def test_demo_live_cycles_match_the_log(tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "demo.mcap"
    process = subprocess.Popen(
        # Lockstep: no realtime faults on a loaded machine, and every cycle is in the log.
        [sys.executable, "-m", "dedc_hil.cli", "demo", "--out", str(out), "--duration", "4"]
        + ["--mode", "lockstep", "--live", f"127.0.0.1:{port}"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        client = connect_when_up(port, process)
        client.wait_for_channels({"/cycle"})
        client.subscribe("/cycle", 3)
        got = client.messages(lambda m: process.poll() is not None, timeout_s=30)
        client.close()
    finally:
        stdout, stderr = process.communicate(timeout=30)
    assert process.returncode == 0, stderr
    assert len(got) >= 100, (len(got), stdout)
    expected = log_payloads(out, "/cycle")
    print(f"live: received {len(got)} of the log's {len(expected)} cycles")
    for _, log_time, payload in got:
        seq = json.loads(payload)["seq"]
        assert (log_time, payload) == expected[seq]
