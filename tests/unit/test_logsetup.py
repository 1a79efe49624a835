"""Log lines for journald (priority prefix) and for a terminal (timestamped)."""

from __future__ import annotations

import io
import logging
import os
import re
import socket
from collections.abc import Iterator

import pytest

from dedc_hil.runtime.logsetup import LOGGER_NAMES, journal_priority, setup_logging


@pytest.fixture(autouse=True)
def restore_loggers() -> Iterator[None]:
    saved = {
        name: (logging.getLogger(name).handlers[:], logging.getLogger(name).level)
        for name in LOGGER_NAMES
    }
    yield
    for name, (handlers, level) in saved.items():
        logger = logging.getLogger(name)
        logger.handlers[:] = handlers
        logger.setLevel(level)


def _log_all_levels(stream: io.StringIO) -> list[str]:
    log = logging.getLogger("dedc_hil.runtime.daemon")
    log.debug("d")
    log.info("i")
    log.warning("w %d", 1)
    log.error("e")
    log.critical("c")
    return stream.getvalue().splitlines()


def test_journal_stream_lines_carry_the_syslog_priority():
    stream = io.StringIO()
    setup_logging("DEBUG", environ={"JOURNAL_STREAM": "8:12345"}, stream=stream)
    lines = _log_all_levels(stream)
    assert lines == [
        "<7>dedc_hil.runtime.daemon: d",
        "<6>dedc_hil.runtime.daemon: i",
        "<4>dedc_hil.runtime.daemon: w 1",
        "<3>dedc_hil.runtime.daemon: e",
        "<2>dedc_hil.runtime.daemon: c",
    ]


def test_warning_under_journald_starts_with_4():
    stream = io.StringIO()
    setup_logging("INFO", environ={"JOURNAL_STREAM": "8:12345"}, stream=stream)
    logging.getLogger("sim_device").warning("bus-off")
    assert stream.getvalue().startswith("<4>")


def test_without_journal_stream_lines_are_timestamped_and_unprefixed():
    stream = io.StringIO()
    setup_logging("INFO", environ={}, stream=stream)
    lines = _log_all_levels(stream)
    assert len(lines) == 4  # DEBUG filtered out
    assert not any(line.startswith("<") for line in lines)
    stamp = r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}"
    assert re.fullmatch(stamp + r" WARNING dedc_hil\.runtime\.daemon: w 1", lines[1])


def test_traceback_lines_keep_the_priority_under_journald():
    stream = io.StringIO()
    setup_logging("INFO", environ={"JOURNAL_STREAM": "8:12345"}, stream=stream)
    try:
        raise RuntimeError("drive 2 fault")
    except RuntimeError:
        logging.getLogger("dedc_hil").exception("cycle failed")
    lines = stream.getvalue().splitlines()
    assert len(lines) > 2
    assert all(line.startswith("<3>") for line in lines)
    assert lines[-1] == "<3>RuntimeError: drive 2 fault"


def test_setup_twice_does_not_duplicate_and_takes_the_new_settings():
    first, second = io.StringIO(), io.StringIO()
    setup_logging("INFO", environ={}, stream=first)
    setup_logging("WARNING", environ={"JOURNAL_STREAM": "1:2"}, stream=second)
    setup_logging("WARNING", environ={"JOURNAL_STREAM": "1:2"}, stream=second)
    log = logging.getLogger("dedc_hil.x")
    log.info("hidden")
    log.warning("once")
    assert first.getvalue() == ""
    assert second.getvalue() == "<4>dedc_hil.x: once\n"
    for name in LOGGER_NAMES:
        assert len(logging.getLogger(name).handlers) == 1


def test_journal_stream_of_another_file_is_ignored(tmp_path):
    """An inherited JOURNAL_STREAM with stderr pointing elsewhere: no prefix."""
    with open(tmp_path / "stderr.log", "w+") as stream:
        info = os.fstat(stream.fileno())
        other = f"{info.st_dev}:{info.st_ino + 1}"
        setup_logging("INFO", environ={"JOURNAL_STREAM": other}, stream=stream)
        logging.getLogger("dedc_hil").warning("w")
        stream.flush()
        assert not (tmp_path / "stderr.log").read_text().startswith("<")


def test_journal_stream_matching_the_fd_is_used():
    a, b = socket.socketpair()
    with a, b, a.makefile("w") as stream:
        info = os.fstat(stream.fileno())
        setup_logging(
            "INFO", environ={"JOURNAL_STREAM": f"{info.st_dev}:{info.st_ino}"}, stream=stream
        )
        logging.getLogger("dedc_hil").error("e")
        stream.flush()
        assert b.recv(100) == b"<3>dedc_hil: e\n"


def test_unknown_level_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown log level 'LOUD'"):
        setup_logging("LOUD", environ={}, stream=io.StringIO())
    setup_logging("debug", environ={}, stream=io.StringIO())
    assert logging.getLogger("dedc_hil").level == logging.DEBUG


def test_priority_mapping_covers_custom_levels():
    assert journal_priority(logging.WARNING + 5) == 4
    assert journal_priority(logging.DEBUG - 5) == 7
    assert journal_priority(logging.CRITICAL + 10) == 2


def test_a_config_error_printed_under_journald_is_filed_as_an_error(tmp_path, capsys, monkeypatch):
    """`journalctl -p warning` must show why a service refused to start (exit 2): the one-line
    error carries journald's <3> where stderr is the journal, and nothing elsewhere."""
    from dedc_hil import cli

    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nperiod_s: -1\n")
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    assert cli.main(["simulate", str(bad), "--out", str(tmp_path / "x.mcap")]) == 2
    plain = capsys.readouterr().err
    assert plain.startswith("dedc-hil simulate: ") and "\n" == plain[-1] and plain.count("\n") == 1
    monkeypatch.setenv("JOURNAL_STREAM", "1:2")  # a stream without an fd trusts the variable
    assert cli.main(["simulate", str(bad), "--out", str(tmp_path / "x.mcap")]) == 2
    assert capsys.readouterr().err == "<3>" + plain
