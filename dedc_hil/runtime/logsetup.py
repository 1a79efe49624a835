"""Logging to stderr: journald-aware under systemd, compact and timestamped elsewhere.

Why the ``<N>`` prefix: journald reads a service's stderr line by line and takes a leading
``<N>`` as the syslog priority (sd-daemon(3)), so ``journalctl -p warning`` works without a
journald library. Timestamps are left out there because journald stamps every line itself.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Mapping
from typing import TextIO

LOGGER_NAMES = ("dedc_hil", "sim_device")

_HANDLER_TAG = "_dedc_hil_handler"


def journal_priority(levelno: int) -> int:
    """syslog priority for a logging level: CRITICAL 2, ERROR 3, WARNING 4, INFO 6, DEBUG 7."""
    if levelno >= logging.CRITICAL:
        return 2
    if levelno >= logging.ERROR:
        return 3
    if levelno >= logging.WARNING:
        return 4
    if levelno >= logging.INFO:
        return 6
    return 7


class JournalFormatter(logging.Formatter):
    """``<N>name: message``; every continuation line (tracebacks) carries the same ``<N>``,
    since journald makes each line its own entry and would otherwise file them as INFO."""

    def __init__(self) -> None:
        super().__init__("%(name)s: %(message)s")

    def format(self, record: logging.LogRecord) -> str:
        prefix = f"<{journal_priority(record.levelno)}>"
        return "\n".join(prefix + line for line in super().format(record).splitlines())


class CompactFormatter(logging.Formatter):
    """``2024-05-01T12:00:00.123 WARNING dedc_hil.runtime: message``: local time, ms."""

    def __init__(self) -> None:
        super().__init__(
            "%(asctime)s.%(msecs)03d %(levelname)-7s %(name)s: %(message)s",
            datefmt="%Y-%m-%dT%H:%M:%S",
        )


def _is_journal_stream(environ: Mapping[str, str], stream: TextIO) -> bool:
    """JOURNAL_STREAM is ``device:inode`` of the journal socket systemd gave as stderr.

    A child started from a shell inside the service inherits the variable but may write to a
    terminal; when the stream has a real fd, it must be that socket. A stream without an fd
    (tests, wrappers) trusts the variable.
    """
    journal_stream = environ.get("JOURNAL_STREAM", "")
    if not journal_stream:
        return False
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        return True
    try:
        device, inode = (int(part) for part in journal_stream.split(":", 1))
        info = os.fstat(fd)
    except (ValueError, OSError):
        return False
    return (info.st_dev, info.st_ino) == (device, inode)


def journal_prefix(levelno: int, stream: TextIO | None = None) -> str:
    """``<N>`` for a line written straight to ``stream`` (default stderr) when that is the
    journal (journald files it at priority N, `SyslogLevelPrefix=` being on by default), else
    nothing: a one-line config error printed under systemd is an error, not INFO."""
    stream = sys.stderr if stream is None else stream
    return f"<{journal_priority(levelno)}>" if _is_journal_stream(os.environ, stream) else ""


def _level_number(level: str | int) -> int:
    if isinstance(level, int):
        return level
    levels = logging.getLevelNamesMapping()
    try:
        return levels[level.upper()]
    except KeyError:
        known = ", ".join(name for name in levels if name != "NOTSET")
        raise ValueError(f"unknown log level {level!r}; use one of {known}") from None


def setup_logging(
    level: str = "INFO", environ: Mapping[str, str] = os.environ, stream: TextIO = sys.stderr
) -> None:
    """One line per record to ``stream`` for the project loggers; idempotent.

    Calling again replaces the handler this function installed (so a new level or stream takes
    effect) and never stacks a second one. Propagation to the root logger is left on: nothing in
    the daemon configures root, and pytest's log capture listens there.
    """
    levelno = _level_number(level)
    handler = logging.StreamHandler(stream)
    journal = _is_journal_stream(environ, stream)
    handler.setFormatter(JournalFormatter() if journal else CompactFormatter())
    setattr(handler, _HANDLER_TAG, True)
    for name in LOGGER_NAMES:
        logger = logging.getLogger(name)
        for old in [h for h in logger.handlers if getattr(h, _HANDLER_TAG, False)]:
            logger.removeHandler(old)
            old.close()
        logger.addHandler(handler)
        logger.setLevel(levelno)
