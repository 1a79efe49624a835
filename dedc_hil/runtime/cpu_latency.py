"""The CPUs' wake-up latency held down while the loop runs (``realtime.cpu_latency_us``).

Why: a CPU with nothing to run enters an idle state, and leaving a deep one takes its exit
latency (sysfs lists it per state: ``deepest_idle_state``), which the control thread's
wake-up pays every cycle. The
kernel's CPU latency QoS (Documentation/power/pm_qos_interface.rst) lets a process cap the
exit latency the cpuidle governor may choose: open ``/dev/cpu_dma_latency``, write the cap in
µs as a 32-bit integer, keep the file open. 0 leaves only polling idle. cyclictest does the
same by default, so without it the daemon is compared with a reference that has it.

The request lives as long as the open file: closed at the end of the run, and by the kernel
when the process dies however it dies, so it cannot outlive the daemon.

Where the kernel has no cpuidle driver (``/sys/devices/system/cpu/cpuidle/current_driver``
says ``none``, as on the KVM guest of BENCHMARKS.md) there is no idle state to forbid: a CPU
halts regardless and the hold changes nothing; the daemon says so, and ``realtime.idle_poll``
is the cure there.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

DEVICE = "/dev/cpu_dma_latency"
CPU_ROOT = Path("/sys/devices/system/cpu")
CPUIDLE_DRIVER = CPU_ROOT / "cpuidle" / "current_driver"


@dataclass(frozen=True)
class IdleState:
    """A cpuidle state of one CPU, as sysfs lists it (cpuN/cpuidle/stateK)."""

    cpu: int
    name: str
    exit_us: int  # its exit latency (sysfs 'latency', µs): what a wake-up from it costs


class LatencyHold:
    """An open request on the CPU latency QoS; ``close`` ends it."""

    def __init__(self, fd: int, max_us: int) -> None:
        self._fd: int | None = fd
        self.max_us = max_us

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> LatencyHold:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def hold(max_us: int, device: str = DEVICE) -> tuple[LatencyHold | None, str | None]:
    """(the hold, None) or, where the kernel refuses, (None, one warning). Never raises: the
    daemon then runs with the idle states the governor picks, and says so."""
    try:
        fd = os.open(device, os.O_WRONLY | os.O_CLOEXEC)
    except OSError as exc:
        why = os.strerror(exc.errno) if exc.errno else str(exc)
        return None, (
            f"CPU wake-up latency {max_us} µs not held ({device}: {why}): it needs write "
            "access to the device (root's; under the unit a udev rule and DeviceAllow=, see "
            "README); CPUs may take deep idle states between cycles"
        )
    try:
        # the binary form; the kernel also takes a hex string ("0x00000000"), never decimal text
        os.write(fd, struct.pack("=i", max_us))
    except OSError as exc:
        os.close(fd)
        why = os.strerror(exc.errno)
        return None, f"CPU wake-up latency {max_us} µs not held ({device}: {why})"
    return LatencyHold(fd, max_us), None


def cpuidle_driver(path: Path = CPUIDLE_DRIVER) -> str | None:
    """The kernel's cpuidle driver ('intel_idle', 'acpi_idle', 'haltpoll', ...), 'none' where it
    has none, None where it does not say."""
    try:
        return path.read_text().strip() or None
    except OSError:
        return None


def deepest_idle_state(cpus, root: Path = CPU_ROOT) -> IdleState | None:
    """The enabled idle state slowest to leave on any of ``cpus``; None where the kernel lists
    none (no cpuidle driver, or no sysfs)."""
    deepest = None
    for cpu in sorted(cpus):
        for state in sorted((root / f"cpu{cpu}" / "cpuidle").glob("state*")):
            try:
                if (state / "disable").read_text().strip() == "1":
                    continue
                exit_us = int((state / "latency").read_text())
                name = (state / "name").read_text().strip()
            except (OSError, ValueError):
                continue
            if deepest is None or exit_us > deepest.exit_us:
                deepest = IdleState(cpu, name, exit_us)
    return deepest


def _driver(driver: str | None) -> str:
    return f"cpuidle driver {driver}" if driver else "cpuidle driver unknown"


def describe(held: LatencyHold, driver: str | None, deepest: IdleState | None = None) -> str:
    """The /events and journal line for a hold: what it does on this kernel."""
    line = f"CPU wake-up latency held at {held.max_us} µs ({DEVICE}"
    if driver == "none":
        return line + "; no cpuidle driver here, so it changes nothing: see realtime.idle_poll)"
    if deepest is not None:
        return line + f"; {_driver(driver)}, deepest idle state {_state(deepest)})"
    return line + (f"; {_driver(driver)})" if driver else ")")


def hint(deepest: IdleState, driver: str | None) -> str:
    """The line for a realtime run that holds no request where a CPU may idle in a state that
    costs its wake-up ``deepest.exit_us``."""
    return (
        f"CPU {deepest.cpu} may idle in {_state(deepest)} ({_driver(driver)}): the control "
        "thread's wake-ups pay it; realtime.cpu_latency_us: 0 keeps the CPUs out of it (README)"
    )


def _state(state: IdleState) -> str:
    return f"{state.name}, {state.exit_us} µs to leave"
