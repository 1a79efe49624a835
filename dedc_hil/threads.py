"""Helper threads that do not inherit the control thread's realtime settings.

A thread inherits its creator's scheduling policy, priority, CPU affinity and timer slack. The
control thread takes SCHED_FIFO and its pinned CPU (runtime/rt.py, ``apply_realtime``); a helper
it starts afterwards (reload worker, bus pump at a bus-off recovery or the final read-back,
recorder writer after a reopen, live view) would then be SCHED_FIFO at the loop's priority on
the loop's CPU, and a same-priority FIFO thread parsing YAML or compressing a chunk there holds
the control loop off until it blocks. Every helper is started through ``helper_thread``, which
gives the new thread back the ordinary settings before it runs anything.

Why a leaf module and not rt.py: fieldbus and recorder start helpers too and import nothing of
runtime (DESIGN.md's one-way imports); rt.py re-exports these for the runtime's own threads.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import threading
from collections.abc import Callable

_PR_SET_TIMERSLACK = 29

# The CPUs this process may run on, read when this module is first imported, before any
# thread is pinned (a unit's CPUAffinity= has narrowed it already at exec): what a helper is
# given back.
_PROCESS_CPUS: frozenset[int] | None = (
    frozenset(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
)


def _prctl() -> Callable[..., int] | None:
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _prctl()


def reset_calling_thread() -> None:
    """Make the calling thread an ordinary one: SCHED_OTHER, every CPU of the process, the
    default timer slack. Never raises: leaving SCHED_FIFO is always permitted (sched(7)), and a
    helper that could not be reset still works, just as before."""
    if hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError, ValueError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # 0: this thread
    if _PROCESS_CPUS:
        with contextlib.suppress(OSError, ValueError):
            os.sched_setaffinity(0, _PROCESS_CPUS)
    if _PRCTL is not None:
        _PRCTL(_PR_SET_TIMERSLACK, ctypes.c_ulong(0), 0, 0, 0)  # 0: back to the default slack


def helper_thread(
    target: Callable[..., object], name: str, *, args: tuple = (), daemon: bool = True
) -> threading.Thread:
    """A thread (not yet started) that runs ``target(*args)`` as an ordinary SCHED_OTHER thread
    on every CPU of the process, whoever starts it."""

    def run() -> None:
        reset_calling_thread()
        target(*args)

    return threading.Thread(target=run, name=name, daemon=daemon)
