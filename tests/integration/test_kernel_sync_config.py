"""`cycle.sync: kernel` where there is no SocketCAN broadcast manager: refused with one line
before the bus is opened, so not a frame goes out."""

from __future__ import annotations

from dedc_hil.cli import main as cli_main
from tests.integration.test_daemon_config import (  # noqa: F401 - fixtures
    _config,
    _logging_back_to_real_stderr,
    _master_frames,
    _run,
    listener,
)


def test_kernel_sync_on_a_virtual_bus_is_refused_before_any_frame(tmp_path, capsys, listener):  # noqa: F811
    """Exit 2, a config refusal (the unit's RestartPreventExitStatus=2: not restarted in a
    loop, as the fault's exit 1 was), and `check` says the same line."""
    channel, bus = listener
    cfg = _config(tmp_path, cycle={"mode": "realtime", "sync": "kernel"})
    code, lines = _run(capsys, channel, "--config", cfg, "--out", str(tmp_path / "run.mcap"))
    assert code == 2, lines
    expected = (
        "cycle.sync: kernel needs exactly one bus on SocketCAN's broadcast manager; the config "
        "has 1 bus(es), the first on 'virtual'"
    )
    assert any(expected in ln for ln in lines), lines
    assert _master_frames(bus) == []
    assert not (tmp_path / "run.mcap").exists()
    two_buses = _config(
        tmp_path,
        cycle={"mode": "realtime", "sync": "kernel"},
        buses=[{"channel": "can0", "node_ids": [1, 2]}, {"channel": "can1", "node_ids": [1]}],
    )
    assert cli_main(["check", "--config", two_buses]) == 2
    err = capsys.readouterr().err
    assert "cycle.sync: kernel needs exactly one bus on SocketCAN's broadcast manager; the " \
        "config has 2 bus(es), the first on 'socketcan'" in err, err
