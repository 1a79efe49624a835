"""Benchmark 1's loop with ``realtime.idle_poll``: the daemon's pollers (dedc_hil.runtime.idle_poll)
running during that loop's blocks only, stopped (SIGSTOP) while the other loops run theirs, so
one run compares the paced cycle with and without them on the same minute of the machine."""

from __future__ import annotations

import contextlib
import os
import signal
from collections.abc import Generator, Iterator
from typing import Any

from dedc_hil.runtime import idle_poll


@contextlib.contextmanager
def stopped_pollers() -> Iterator[idle_poll.IdlePollers]:
    """A poller on every CPU this process may use (the daemon's default without
    ``realtime.cpus``), stopped until `polled` runs them; killed at the end."""
    pollers, problems = idle_poll.start_pollers(sorted(os.sched_getaffinity(0)))
    if problems:
        pollers.close()
        raise RuntimeError("; ".join(problems))
    with pollers:
        _signal(pollers, signal.SIGSTOP)
        yield pollers


def polled(
    run: Generator[None, None, Any], pollers: idle_poll.IdlePollers
) -> Generator[None, None, Any]:
    """``run`` (a loop that yields between its blocks) with the pollers running during its
    blocks and stopped at each yield."""
    while True:
        try:
            with running(pollers):
                next(run)
        except StopIteration as end:
            return end.value
        yield


@contextlib.contextmanager
def running(pollers: idle_poll.IdlePollers) -> Iterator[None]:
    """The pollers running for the ``with`` block, stopped after it."""
    _signal(pollers, signal.SIGCONT)
    try:
        yield
    finally:
        _signal(pollers, signal.SIGSTOP)


def _signal(pollers: idle_poll.IdlePollers, sig: int) -> None:
    for pid in pollers.pids:
        os.kill(pid, sig)
