"""A safe start on vcan0, dedc-sim and `dedc-hil run` as two processes: the first run leaves
the links at 1 rad; the second, whose trajectory says q0 = 0, starts its reference where they
are and exits 0; one that demands q0 (start.require_q0) refuses with one line, exit 2, and
nothing enabled: no NMT start, no controlword 0x0F on the bus."""

from __future__ import annotations

import re
import threading

import can
import numpy as np
import pytest
import yaml

from tests.integration.test_daemon_support import enabling_frames
from tests.vcan.test_faults_support import (
    CHANNEL,
    SCENARIOS,
    Daemon,
    Sim,
    daemon_config,
)

# Each run for its scenario's duration_s (config/dedc-hil.yaml runs until SIGTERM).
PATIENT = {"cycle": {"lockstep_timeout_s": 3.0, "duration_s": None}}


def _scenario(tmp, name, duration_s, **extra):
    data = yaml.safe_load((SCENARIOS / "hil_fig9c.yaml").read_text())
    data["duration_s"] = duration_s
    # No load steps: the emulator's plant clock runs on across the runs, and a step at 1.5 s
    # would push the links away during a stop ramp (current to 0, the load still on).
    data["disturbances"] = []
    data.update(extra)
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


class Tap:
    """Every frame on vcan0 while open (a thread reading a socket of its own)."""

    def __init__(self):
        self.bus = can.Bus(interface="socketcan", channel=CHANNEL)
        self.frames: list[can.Message] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            msg = self.bus.recv(0.1)
            if msg is not None:
                self.frames.append(msg)

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self.bus.shutdown()


@pytest.fixture
def tap():
    t = Tap()
    yield t
    t.close()


def test_second_run_starts_where_the_first_left_the_links(tmp_path, tap):
    # The emulator's plant without load steps too: its plant clock runs on across the runs.
    sim = Sim(tmp_path, _scenario(tmp_path, "plant", 5.0))  # PATIENT_SYNC_TIMEOUT_S: the guest
    try:
        config = daemon_config(tmp_path, faults={"max_following_error_rad": 0.5}, **PATIENT)
        first = Daemon(tmp_path, config, _scenario(tmp_path, "first", 1.2), name="first")
        assert first.wait() == 0, first.stderr()
        left = first.log().cycles.q[-1]
        assert np.all(np.abs(left - 1.0) < 0.05), left

        second = Daemon(tmp_path, config, _scenario(tmp_path, "second", 0.5), name="second")
        assert second.wait() == 0, second.stderr()
        c = second.log().cycles
        assert np.array_equal(c.q_ref[0], c.q[0]) and np.all(np.abs(c.q[0] - 1.0) < 0.05)
        assert "reference starts at the measured position: link 1: measured" in second.stderr()

        before = len(tap.frames)
        demand = {"start": {"require_q0": True, "tolerance_rad": 0.05}}
        third = Daemon(tmp_path, config, _scenario(tmp_path, "third", 0.5, **demand), name="third")
        assert third.wait() == 2, third.stderr()
        lines = [ln for ln in third.stderr().splitlines() if "start.require_q0" in ln]
        assert len(lines) == 1 and "Traceback" not in third.stderr(), third.stderr()
        at = re.search(r"link 1 \(drive node 1\) at (\S+) rad", lines[0])
        assert at and abs(float(at.group(1)) - 1.0) < 0.05, lines[0]
        assert lines[0].endswith("nothing was enabled"), lines[0]
        during = tap.frames[before:]
        assert any(0x601 <= m.arbitration_id <= 0x603 for m in during)  # it did bring up (SDO)
        assert enabling_frames(during) == []
        assert enabling_frames(tap.frames[:before])  # the check sees the earlier runs' enables
        states = {n: v["state"] for n, v in sim.status()["nodes"].items()}
        assert all(v["nmt"] == "PRE_OPERATIONAL" for v in sim.status()["nodes"].values()), states
    finally:
        sim.stop()
