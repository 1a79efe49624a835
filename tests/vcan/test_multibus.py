"""Several CAN buses in one cycle, as processes on vcan0 + vcan1: one dedc-sim per bus (each
serving its links of hil_6arms_2buses behind nodes 1-3) and one `dedc-hil run` over both.

Lockstep throughout: the guest freezes now and then, so the daemon waits up to 3 s for a
cycle's TPDOs and the emulated drives tolerate 5 s without SYNC (as test_daemon_e2e.py)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest

from dedc_hil import simulate
from dedc_hil.config import load_scenario
from dedc_hil.recorder.reader import read_metadata
from tests.vcan.test_faults_bus import _wait_for_line
from tests.vcan.test_faults_support import (
    PATIENT_SYNC_TIMEOUT_S,
    SCENARIOS,
    Daemon,
    Sim,
    count_frames,
    daemon_config,
)

pytestmark = pytest.mark.vcan

SIX = SCENARIOS / "hil_6arms_2buses.yaml"
CHANNELS = ("vcan0", "vcan1")
PATIENT_CYCLE = {"lockstep_timeout_s": 3.0}
PATIENT_SIM = {"sync_timeout_s": PATIENT_SYNC_TIMEOUT_S}


def _buses(**each) -> list[dict]:
    return [
        {"interface": "socketcan", "channel": ch, "node_ids": [1, 2, 3], **each} for ch in CHANNELS
    ]


@pytest.fixture
def two_sims(tmp_path):
    """dedc-sim on vcan0 (links 1-3) and on vcan1 (links 4-6), stopped at the end."""
    made: list[Sim] = []

    def make() -> list[Sim]:
        for i, ch in enumerate(CHANNELS):
            links = f"{1 + 3 * i}-{3 + 3 * i}"
            made.append(
                Sim(
                    tmp_path,
                    SIX,
                    watchdog=PATIENT_SIM,
                    name=f"sim_{ch}",
                    channel=ch,
                    args=("--links", links, "--node-ids", "1,2,3"),
                )
            )
        return made

    yield make
    for sim in made:
        sim.stop()


def test_six_links_on_two_buses_lockstep_bit_identical_to_simulate(tmp_path, two_sims):
    sims = two_sims()
    scenario = load_scenario(SIX)
    config = daemon_config(tmp_path, buses=_buses(), cycle=PATIENT_CYCLE, record={"can": False})
    daemon = Daemon(tmp_path, config, SIX, *("--mode", "lockstep", "--duration", "5"), channel=None)
    assert daemon.wait(300) == 0, daemon.stderr()
    wall = time.monotonic() - daemon.started
    for sim in sims:
        assert sim.stop() == 0, sim.log_text()
    log = daemon.log()
    c = log.cycles
    assert log.files[0].complete
    assert np.array_equal(c.seq, np.arange(scenario.n_cycles))  # 5000, no gaps
    assert c.u.shape == (5000, 6)  # six links in every record
    assert c.missed is None  # no value was ever held
    print(f"\nvcan lockstep, 2 buses, 6 links: 5000 cycles, {wall:.1f} s wall incl. start-up")
    assert np.array_equal(c.u, simulate.run(scenario, keep_trace=True).cycle["u"])
    # Each emulator's truth: its three links, and which of the scenario's they are.
    for sim, links in zip(sims, ([1, 2, 3], [4, 5, 6]), strict=True):
        assert json.loads(read_metadata(sim.truth_path)["links"]) == links
        assert sim.truth().q.shape[1] == 3
    assert json.loads(log.metadata["buses"])[1]["links"] == [4, 5, 6]


def _ip_link(channel: str, state: str) -> None:
    subprocess.run(["ip", "link", "set", channel, state], check=True)


@pytest.fixture
def vcan1_back():
    yield
    subprocess.run(["ip", "link", "set", "vcan1", "up"], check=False)


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root for ip link (the vcan-vm guest)")
@pytest.mark.parametrize("recover", [False, True], ids=["exit", "recover"])
def test_vcan1_down_stops_all_six_and_names_vcan1(tmp_path, two_sims, vcan1_back, recover):
    """`ip link set vcan1 down` mid-run: the daemon's next frame there fails, the whole machine
    stops (vcan0's drives ramp from the last command of all six to 0 and are shut down), one
    error line names vcan1; then, as configured, exit 1 at once (recover_timeout_s 0) or
    vcan1 reopens when it is back, every drive is enabled again and cycling goes on."""
    sims = two_sims()
    timeout = {"recover_timeout_s": 30.0 if recover else 0.0}
    # After a recovery the reference goes on in time, and the links the stop let fall away
    # from it are pulled back: the following-error and saturation checks would stop that (as
    # they should on a bench), so they are off here; they are tested in test_faults_drives.
    checks = {"max_following_error_rad": None, "max_saturated_s": None}
    config = daemon_config(
        tmp_path,
        buses=_buses(**timeout),
        cycle=PATIENT_CYCLE,
        record={"can": False},
        faults=checks if recover else {},
    )
    daemon = Daemon(tmp_path, config, SIX, *("--mode", "lockstep", "--duration", "0"), channel=None)
    try:
        assert count_frames(0x181, 300) == 300, daemon.stderr()  # cycling on vcan0
        _ip_link("vcan1", "down")
        off = "bus vcan1: CAN bus off ("
        assert _wait_for_line(daemon, off, 60.0), daemon.stderr()
        if recover:
            assert _wait_for_line(daemon, "stop: ramping currents", 60.0), daemon.stderr()
            _ip_link("vcan1", "up")
            assert _wait_for_line(daemon, "bus vcan0: drives re-enabled", 60.0), daemon.stderr()
            assert count_frames(0x181, 100) == 100, daemon.stderr()  # cycling again on vcan0
            daemon.proc.send_signal(signal.SIGTERM)
            assert daemon.wait(120) == 0, daemon.stderr()
        else:
            assert daemon.wait(120) == 1, daemon.stderr()
    finally:
        if daemon.proc.poll() is None:
            daemon.proc.kill()
            daemon.wait(30)
    err = daemon.stderr()
    # One clear line naming the bus (then the FAULT line, the lifecycle and the summary).
    lines = [ln for ln in err.splitlines() if f"dedc_hil.daemon: {off}" in ln]
    assert len(lines) == 1, err
    if not recover:
        assert "FAULT: bus vcan1: CAN bus off (" in daemon.fault_line()
    else:
        assert "bus vcan1: CAN bus reopened, drives re-enabled" in err
    events = [e.message for e in daemon.log().events]
    ramps = [t for t in events if t.startswith("stop: ramping currents")]
    assert ramps and ramps[0].count(",") == 5, events  # all six links' commands ramp to 0
    assert events.index(ramps[0]) > next(i for i, t in enumerate(events) if off in t)
    # vcan0's drives really went to 0 A: the last currents its emulator applied.
    sims[0].stop()
    truth = sims[0].truth()
    assert np.all(truth.i[-1] == 0.0), truth.i[-5:]
