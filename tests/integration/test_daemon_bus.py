"""FieldBus (dedc_hil.fieldbus.bus) on its own, and the Fig. 10 HIL figure."""

from __future__ import annotations

import errno
import subprocess
import sys

import can
import numpy as np
import pytest
from can.interfaces.virtual import VirtualBus

from dedc_hil.config import load_scenario
from dedc_hil.fieldbus.bus import (
    CAN_ERR_BUSOFF,
    BusOpenError,
    BusSettings,
    BusState,
    FieldBus,
    drive_filters,
    drive_rx_ids,
)
from dedc_hil.recorder.reader import read_log
from tests.integration.test_daemon_support import REPO, fresh_channel


class _Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_receive_filters_cover_exactly_what_the_drives_send():
    ids = drive_rx_ids((1, 2, 3))
    assert ids == {
        0x081,
        0x082,
        0x083,
        0x181,
        0x182,
        0x183,
        0x581,
        0x582,
        0x583,
        0x701,
        0x702,
        0x703,
    }
    filters = drive_filters((1, 2, 3))
    assert {f["can_id"] for f in filters} == ids
    assert all(f["can_mask"] == 0x7FF and f["extended"] is False for f in filters)


def test_kernel_filters_for_socketcan_software_filters_for_virtual():
    seen = {}

    def opener(**kwargs):
        seen.update(kwargs)
        return VirtualBus(channel=fresh_channel())

    FieldBus(BusSettings(interface="socketcan", channel="vcan0"), opener=opener).open()
    assert seen["can_filters"] == drive_filters((1, 2, 3))
    seen.clear()
    FieldBus(BusSettings(interface="virtual", channel="x"), opener=opener).open()
    assert "can_filters" not in seen  # python-can would drop error frames in software


def test_recv_returns_drive_frames_counts_the_rest():
    channel = fresh_channel()
    with can.Bus(interface="virtual", channel=channel) as other:
        bus = FieldBus(BusSettings(interface="virtual", channel=channel))
        bus.open()
        for can_id in (0x7F0, 0x185, 0x181):  # foreign, a node we do not drive, ours
            other.send(can.Message(arbitration_id=can_id, data=b"\x00" * 8, is_extended_id=False))
        msg = bus.recv(1.0)
        assert msg.arbitration_id == 0x181
        assert bus.counters.rx_ignored == 2
        assert bus.counters.rx_frames == 1
        bus.close()


def test_bus_off_error_frame_then_reopen_with_doubling_backoff():
    channel = fresh_channel()
    clock = _Clock()
    attempts = []

    def opener(**kwargs):
        attempts.append(clock.t)
        if 2 <= len(attempts) <= 3:
            raise can.CanInitializationError("no such device")
        return can.Bus(**kwargs)

    settings = BusSettings(
        interface="virtual", channel=channel, reopen_initial_s=0.1, reopen_max_s=0.3
    )
    bus = FieldBus(settings, opener=opener, clock=clock)
    bus.open()
    with can.Bus(interface="virtual", channel=channel) as other:
        other.send(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF))
        assert bus.recv(1.0) is None
    assert bus.state is BusState.BUS_OFF
    assert bus.counters.error_frames == 1 and bus.counters.bus_off == 1
    assert not bus.send(can.Message(arbitration_id=0x80, data=b""))
    assert bus.counters.tx_failed == 1
    assert not bus.try_reopen()  # not due yet
    clock.t += 0.1
    assert not bus.try_reopen()  # attempt 2 fails -> next in 0.2 s
    clock.t += 0.19
    assert not bus.try_reopen()
    clock.t += 0.01
    assert not bus.try_reopen()  # attempt 3 fails -> next in 0.3 s (the cap)
    clock.t += 0.3
    assert bus.try_reopen()  # attempt 4 works
    assert bus.state is BusState.ACTIVE
    assert bus.counters.reopen_attempts == 3 and bus.counters.reopened == 1
    assert np.allclose(np.diff(attempts), [0.1, 0.2, 0.3])
    bus.close()


def test_enobufs_counted_other_send_errors_mean_bus_off():
    class Flaky(VirtualBus):
        error = None

        def send(self, msg, timeout=None):
            if self.error is not None:
                raise self.error
            super().send(msg, timeout)

    raw = Flaky(channel=fresh_channel())
    bus = FieldBus(BusSettings(interface="virtual"), opener=lambda **kw: raw)
    bus.open()
    msg = can.Message(arbitration_id=0x201, data=b"\x0f\x00\x00\x00", is_extended_id=False)
    raw.error = can.CanOperationError("Failed to transmit: No buffer space", errno.ENOBUFS)
    assert not bus.send(msg)
    raw.error = can.CanOperationError("Transmit buffer full")
    assert not bus.send(msg)
    assert bus.counters.tx_enobufs == 2 and bus.state is BusState.ACTIVE
    raw.error = can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
    assert not bus.send(msg)
    assert bus.state is BusState.BUS_OFF and "Network is down" in bus.bus_off_reason
    bus.close()


def test_open_failure_names_interface_and_channel():
    def opener(**kwargs):
        raise OSError(19, "No such device")

    with pytest.raises(BusOpenError) as info:
        FieldBus(BusSettings(interface="socketcan", channel="can7"), opener=opener).open()
    assert str(info.value).startswith("cannot open CAN interface 'socketcan' channel 'can7'")


def test_fig10_tool_runs_the_three_hil_scenarios(tmp_path):
    done = subprocess.run(
        [sys.executable, str(REPO / "tools" / "fig10.py"), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO,
    )
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "fig10.png").stat().st_size > 10_000
    a = read_log(tmp_path / "fig10a_pd.mcap").cycles
    c = read_log(tmp_path / "fig10c_consensus_de.mcap").cycles
    sag_a = np.abs(a.q[-1] - 1.0)
    sag_c = np.abs(c.q[-1] - 1.0)
    assert sag_a[0] < 0.01 and sag_a[1] > 0.2 and sag_a[2] > 0.2  # PD sags under the weights
    assert np.all(sag_c < 0.01)  # the DE carries them
    # D_hat = m g l cos(q) / K at q = 1 rad: 0, 0.165 and 0.279 kg on 5 cm levers.
    links = load_scenario(REPO / "config" / "scenarios" / "fig10c_consensus_de.yaml").plant.links
    expect = np.array([x.mass_kg * 9.80665 * x.lever_m * np.cos(1.0) / x.K for x in links])
    assert np.allclose(c.d_hat[-1], expect, atol=0.02)
