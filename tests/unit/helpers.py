"""Builders for tests: real scenarios through the real validator, no files; a cycle's output."""

from __future__ import annotations

import contextlib
import copy
import os
from pathlib import Path

import numpy as np
import yaml

from dedc_hil.config import Scenario, from_mapping
from dedc_hil.control import controller as ctl
from dedc_hil.resources import table_ii_plant

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "config" / "scenarios"
EQ29 = {"num": [144.0, 306.0, 36.0], "den": [1.0, 150.0, 0.0]}
TABLE1 = {"K": 0.0259, "J": 0.0005, "B": 0.001}
# The paper's Table II links (B from Table I), read from the shipped scenario that states them.
TABLE_II = [{"K": link.K, "J": link.J, "B": link.B} for link in table_ii_plant().links]


def scenario_dict(name: str) -> dict:
    return yaml.safe_load((SCENARIOS / f"{name}.yaml").read_text())


def scenario(name: str, **changes) -> Scenario:
    """A shipped scenario with top-level or dotted changes, e.g. ``**{"controller.pd": None}``."""
    data = copy.deepcopy(scenario_dict(name))
    for dotted, value in changes.items():
        node = data
        *path, last = dotted.split(".")
        for key in path:
            node = node[key]
        node[last] = value
    return from_mapping(Scenario, data)


def single_link(**controller) -> dict:
    """One Table I link, open loop U = 0 unless changed, DE compensating with eq. (29)."""
    ctl = {
        "desired_model": dict(TABLE1),
        "current_limit_A": 1.0e6,
        "open_loop": {"current_A": 0.0},
        "de": {"compensate": True, "C": dict(EQ29)},
    }
    ctl.update(controller)
    return {
        "name": "test",
        "period_s": 0.001,
        "duration_s": 3.0,
        "plant": {"links": [dict(TABLE1)]},
        "controller": ctl,
        "trajectory": {"kind": "hold"},
        "disturbances": [],
    }


def cycle_output(q, q_ref, saturated=(False, False, False), u=None) -> ctl.CycleOutput:
    """A CycleOutput made of arrays with what the control checks read (q, q_ref, saturated,
    u; the other fields zero, no target torques)."""
    q, q_ref = np.asarray(q, dtype=float), np.asarray(q_ref, dtype=float)
    zero = np.zeros(q.shape)
    u = zero if u is None else np.asarray(u, dtype=float)
    return ctl.CycleOutput(q, zero, q_ref, *[zero] * 5, u, np.asarray(saturated), None)


_REALTIME_PROBE = """
import ctypes, json, os
out = {}
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    out["fifo"] = True
except OSError:
    out["fifo"] = False
libc = ctypes.CDLL(None, use_errno=True)
out["mlockall"] = libc.mlockall(3) == 0  # MCL_CURRENT | MCL_FUTURE
try:
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    out["affinity"] = True
except OSError:
    out["affinity"] = False
print(json.dumps(out))
"""


def realtime_permitted() -> dict[str, bool]:
    """What this machine lets a process do (SCHED_FIFO, mlockall, CPU affinity), asked of the
    kernel directly in a child process, not through dedc_hil.runtime.rt: the reference a test
    of rt's 'applied, or warned where not permitted' holds it to."""
    import json
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-c", _REALTIME_PROBE],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    )
    return json.loads(done.stdout)


def idle_pollers_of(parent_pid: int) -> list[int]:
    """The PIDs of the running processes that are ``parent_pid``'s realtime.idle_poll pollers
    (their ``-c`` argument is the poller's source)."""
    from dedc_hil.runtime.idle_poll import POLLER_SOURCE

    found = []
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{entry}/stat") as stat:
                ppid = int(stat.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{entry}/cmdline", "rb") as cmdline:
                argv = cmdline.read().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue  # gone meanwhile
        if ppid == parent_pid and POLLER_SOURCE.encode() in argv:
            found.append(int(entry))
    return sorted(found)


def cpu_latency_now_us() -> int | None:
    """The CPU latency QoS target the kernel applies now (the smallest request held), read
    from the device itself, not through dedc_hil; None where there is none."""
    import struct

    try:
        with open("/dev/cpu_dma_latency", "rb") as device:
            return struct.unpack("=i", device.read(4))[0]
    except OSError:
        return None


def calling_thread_scheduling() -> dict:
    """The calling thread's policy, priority, CPUs and timer slack, asked of the kernel."""
    import ctypes

    pr_get_timerslack = 30
    return {
        "policy": os.sched_getscheduler(0),
        "priority": os.sched_getparam(0).sched_priority,
        "cpus": sorted(os.sched_getaffinity(0)),
        "slack_ns": ctypes.CDLL(None).prctl(pr_get_timerslack, 0, 0, 0, 0),
    }


@contextlib.contextmanager
def unwritable(folder: Path):
    """``folder`` refusing new files while inside, for root too: chattr +i as root (root
    passes any mode), mode 0555 otherwise; undone on the way out.
    Skips the test where neither holds (a file system without the immutable flag)."""
    import subprocess

    import pytest

    root = os.geteuid() == 0
    if root:
        done = subprocess.run(["chattr", "+i", str(folder)], capture_output=True, check=False)
        if done.returncode != 0:
            pytest.skip(f"chattr +i {folder}: {done.stderr.decode().strip()}")
    else:
        folder.chmod(0o555)
    try:
        try:  # the premise, asked of the kernel: not even root makes a file here
            (folder / ".premise").touch()
        except OSError:
            pass
        else:
            pytest.skip(f"{folder} still takes new files")
        yield folder
    finally:
        if root:
            subprocess.run(["chattr", "-i", str(folder)], check=True)
        else:
            folder.chmod(0o755)
