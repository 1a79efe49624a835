"""`cycle.sync: kernel` where there is no SocketCAN broadcast manager: refused with one line
before the bus is opened, so not a frame goes out."""

from __future__ import annotations

from tests.integration.test_daemon_config import (  # noqa: F401 - fixtures
    _config,
    _logging_back_to_real_stderr,
    _master_frames,
    _run,
    listener,
)


def test_kernel_sync_on_a_virtual_bus_is_refused_before_any_frame(tmp_path, capsys, listener):  # noqa: F811
    channel, bus = listener
    cfg = _config(tmp_path, cycle={"mode": "realtime", "sync": "kernel"})
    code, lines = _run(capsys, channel, "--config", cfg, "--out", str(tmp_path / "run.mcap"))
    assert code == 1, lines
    expected = "cycle.sync kernel needs exactly one bus on SocketCAN's broadcast manager"
    assert any(expected in ln for ln in lines)
    assert _master_frames(bus) == []
