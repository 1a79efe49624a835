"""`dedc-hil export`: CSV that reads back to the log's exact values; candump that python-can's
canutils reader (the format canplayer plays) reads back frame for frame."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from dedc_hil.analysis.export import CSV_NAMES, candump_line, cycle_header
from dedc_hil.cli import main
from dedc_hil.recorder import schemas
from dedc_hil.recorder.reader import CanFrame, read_log
from dedc_hil.recorder.schemas import LogLevel
from dedc_hil.recorder.writer import McapLog

META = {"version": "test", "config": "", "scenario": "export", "mode": "realtime"}
T0_NS = 1_700_000_000_000_000_000


def bits(a: Any) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def write_log(path: Path, n_links: int = 3, n: int = 300) -> None:
    rng = np.random.default_rng(4)
    awkward = [0.1 + 0.2, -0.0, 5e-324, 1e-300, 1.7976931348623157e308, 1 / 3]
    with McapLog(path, META) as log:
        log.write_event(LogLevel.INFO, 'start, with "quotes"', T0_NS, name="daemon", line=7)
        for k in range(n):
            rec: dict[str, Any] = {"seq": k, "t": k * 1e-3}
            for name in schemas.CYCLE_LINK_FLOAT_FIELDS:
                rec[name] = rng.standard_normal(n_links)
            rec["q"][0] = awkward[k % len(awkward)]
            rec["saturated"] = rng.random(n_links) < 0.3
            if k >= 100:  # realtime fields from here on, a held TPDO now and then
                rec["late_us"] = float(rng.gamma(2, 10))
                rec["exec_us"] = float(rng.gamma(5, 20))
            if k % 50 == 7:
                rec["missed"] = rng.random(n_links) < 0.5
            log.write_cycle(rec, T0_NS + k * 1_000_000)
            truth = {"seq": k, "t": k * 1e-3}
            truth.update({f: rng.standard_normal(n_links) for f in schemas.TRUTH_LINK_FLOAT_FIELDS})
            log.write_truth(truth, T0_NS + k * 1_000_000)
        write_frames(log)


FRAMES = [
    # (t_s, id, data, ext, direction, error)
    (1_700_000_000.000123, 0x080, b"", False, "tx", False),
    (1_700_000_000.000456, 0x181, bytes([0x27, 0x06, 1, 2, 3, 4, 0xFF, 0x7F]), False, "rx", False),
    (1_700_000_000.001, 0x201, bytes([0x0F, 0x00, 0x10, 0x00]), False, "tx", False),
    (1_700_000_000.002, 0x1ABCDEF0, bytes([0xDE, 0xAD, 0xBE, 0xEF]), True, "rx", False),
    (1_700_000_000.003, 0x00000080, bytes(8), False, "rx", True),  # bus error frame
    (1_700_000_000.004, 0x123, bytes(range(12)), False, "rx", False),  # CAN FD, 12 bytes
]
UNTIMED = (0.0, 0x700 + 1, bytes([0x05]), False, "tx", False)  # a sent frame before 12-24


def write_frames(log: McapLog, frames=FRAMES) -> None:
    for k, (t, can_id, data, ext, direction, error) in enumerate(frames):
        log.write_can(t, can_id, data, T0_NS + k * 1000, ext=ext, direction=direction, error=error)


@pytest.fixture()
def log_path(tmp_path: Path) -> Path:
    path = tmp_path / "run.mcap"
    write_log(path)
    return path


def read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def test_csv_per_topic_reads_back_the_exact_values(tmp_path: Path, log_path: Path, capsys) -> None:
    out = tmp_path / "csv"
    assert main(["export", str(log_path), "--csv", str(out)]) == 0
    assert "300 rows" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == sorted(CSV_NAMES.values())
    data = read_log(log_path)
    c = data.cycles

    head, rows = read_csv(out / "cycle.csv")
    assert head == cycle_header(3) and len(rows) == len(c)
    col = {name: k for k, name in enumerate(head)}
    cell = np.array(rows, dtype=object)
    assert [int(x) for x in cell[:, col["log_time_ns"]]] == c.log_time_ns.tolist()
    assert [int(x) for x in cell[:, col["seq"]]] == c.seq.tolist()
    for name in schemas.CYCLE_LINK_FLOAT_FIELDS:
        for j in range(3):
            text = cell[:, col[f"{name}_{j + 1}"]]
            assert np.array_equal(bits([float(x) for x in text]), bits(getattr(c, name)[:, j]))
    for j in range(3):
        sat = [x == "1" for x in cell[:, col[f"saturated_{j + 1}"]]]
        assert sat == c.saturated[:, j].tolist()
        missed = cell[:, col[f"missed_{j + 1}"]]
        assert [x == "1" for x in missed] == c.missed[:, j].tolist()
    late = cell[:, col["late_us"]]
    assert set(late[:100]) == {""}  # absent before the realtime fields start
    assert np.array_equal(bits([float(x) for x in late[100:]]), bits(c.late_us[100:]))

    head, rows = read_csv(out / "sim_truth.csv")
    assert head[:3] == ["log_time_ns", "seq", "t"] and len(rows) == len(data.truth)
    k = head.index("d_out_3")
    assert np.array_equal(bits([float(r[k]) for r in rows]), bits(data.truth.d_out[:, 2]))

    head, rows = read_csv(out / "events.csv")
    assert rows[0] == [str(T0_NS), "INFO", "daemon", "", "7", 'start, with "quotes"']

    head, rows = read_csv(out / "can.csv")
    assert head == ["log_time_ns", "t", "id", "ext", "dlc", "data", "dir", "error", "bus"]
    assert rows[3][2:6] == ["1ABCDEF0", "1", "4", "DEADBEEF"] and len(rows) == len(FRAMES)
    assert {row[8] for row in rows} == {""}  # one bus: no channel named


def test_candump_lines_and_python_can_reads_them_back(tmp_path: Path, log_path: Path) -> None:
    out = tmp_path / "run.log"
    assert main(["export", str(log_path), "--candump", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines == [
        "(1700000000.000123) vcan0 080#",
        "(1700000000.000456) vcan0 181#270601020304FF7F",
        "(1700000000.001000) vcan0 201#0F001000",
        "(1700000000.002000) vcan0 1ABCDEF0#DEADBEEF",
        "(1700000000.003000) vcan0 20000080#0000000000000000",
        "(1700000000.004000) vcan0 123##0000102030405060708090A0B",
    ]
    with open(out) as f:
        back = list(can.io.CanutilsLogReader(f))
    assert len(back) == len(FRAMES)
    for msg, (t, can_id, data, ext, _, error) in zip(back, FRAMES, strict=True):
        assert msg.is_error_frame == error
        if not error:  # (python-can keeps neither id nor channel of an error frame)
            assert (msg.arbitration_id, bytes(msg.data), msg.is_extended_id) == (can_id, data, ext)
            assert msg.is_fd == (len(data) > 8) and msg.channel == "vcan0"
        if t:
            assert abs(msg.timestamp - t) < 1e-6


def test_candump_of_a_log_with_untimed_frames_keeps_one_clock(tmp_path: Path) -> None:
    """Sent frames carried no time before 2026-12-24: such a log's candump takes every
    frame's log time (T0 + k us here), not the frames' own t mixed with 0-based log times,
    which made canplayer -I wait decades between a sent and a received frame."""
    path = tmp_path / "old.mcap"
    with McapLog(path, META) as log:
        write_frames(log, [*FRAMES, UNTIMED])
    out = tmp_path / "old.log"
    assert main(["export", str(path), "--candump", str(out)]) == 0
    stamps = [line.split(" ")[0] for line in out.read_text().splitlines()]
    assert stamps == [f"(1700000000.{k:06d})" for k in range(len(FRAMES) + 1)]


def test_candump_direction_and_interface(tmp_path: Path, log_path: Path) -> None:
    out = tmp_path / "rx.log"
    args = ["export", str(log_path), "--candump", str(out), "--direction", "rx"]
    assert main([*args, "--interface", "can1"]) == 0
    lines = out.read_text().splitlines()
    assert len(lines) == sum(1 for f in FRAMES if f[4] == "rx")
    assert all(" can1 " in line for line in lines)


def test_candump_line_formats_ids_by_width() -> None:
    frame = CanFrame(5_000_000_000, 0.0, 0x7, b"\x01", ext=False, direction="rx", error=False)
    assert candump_line(frame, "vcan0") == "(0000000005.000000) vcan0 007#01"
    ext = CanFrame(0, 2.5, 0x7, b"", ext=True, direction="tx", error=False)
    assert candump_line(ext, "x") == "(0000000002.500000) x 00000007#"
    on_vcan1 = CanFrame(0, 2.5, 0x7, b"", False, "rx", False, bus="vcan1")  # several buses
    assert candump_line(on_vcan1, "x") == "(0000000002.500000) vcan1 007#"


def test_export_needs_exactly_one_target(log_path: Path, tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["export", str(log_path)])
    assert exc.value.code == 2
    with pytest.raises(SystemExit):
        main(["export", str(log_path), "--csv", "a", "--candump", "b"])
    assert main(["export", str(log_path), "--csv", str(tmp_path / "no" / "dir")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_an_output_that_cannot_be_written_is_named_not_the_log(tmp_path, log_path, capsys):
    """A folder where the candump file goes, or a plot suffix matplotlib does not write: one
    line naming the output, exit 2 (before: 'LOG: is a directory, not an MCAP file', and a
    ValueError traceback after reading every log)."""
    folder = tmp_path / "etc"
    folder.mkdir()
    assert main(["export", str(log_path), "--candump", str(folder)]) == 2
    assert capsys.readouterr().err == f"dedc-hil export: --candump: {folder} is a folder\n"
    assert main(["plot", str(log_path), "-o", str(tmp_path / "p.xyz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dedc-hil plot: --out: p.xyz: suffix .xyz; matplotlib writes ")
    assert "png" in err and err.count("\n") == 1
    # without a suffix matplotlib wrote plot.png while the command said it wrote plot
    assert main(["plot", str(log_path), "-o", str(tmp_path / "plot")]) == 2
    assert capsys.readouterr().err.startswith("dedc-hil plot: --out: plot: no suffix; ")
