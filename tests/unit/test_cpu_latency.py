"""realtime.cpu_latency_us: a CPU latency QoS request the kernel honours while it is held, and
ends when it is closed or its process dies; the calling thread given back after a run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dedc_hil.runtime import cpu_latency
from tests.unit.helpers import cpu_latency_now_us

REPO = Path(__file__).resolve().parents[2]
HELD_US = 7  # a cap nothing else on a test machine asks for

writable = pytest.mark.skipif(
    not os.access(cpu_latency.DEVICE, os.W_OK), reason=f"{cpu_latency.DEVICE} not writable here"
)


@pytest.fixture
def unconstrained_us() -> int:
    now = cpu_latency_now_us()
    assert now is not None and now > HELD_US, f"another process holds the latency at {now} µs"
    return now


@writable
def test_the_kernel_applies_the_cap_while_held_and_drops_it_at_close(unconstrained_us):
    held, warning = cpu_latency.hold(HELD_US)
    assert warning is None and held is not None
    with held:
        assert cpu_latency_now_us() == HELD_US
    assert cpu_latency_now_us() == unconstrained_us


_HOLDER = f"""
import sys
from dedc_hil.runtime import cpu_latency
held, warning = cpu_latency.hold({HELD_US})
print("held" if held else warning, flush=True)
sys.stdin.read()  # until killed
"""


@writable
def test_the_request_dies_with_its_process(unconstrained_us):
    """SIGKILL gives the daemon no exit path; the kernel closes the file and ends the request."""
    with subprocess.Popen(
        [sys.executable, "-c", _HOLDER],
        cwd=REPO,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    ) as holder:
        try:
            assert holder.stdout.readline().strip() == "held"
            assert cpu_latency_now_us() == HELD_US
        finally:
            holder.kill()
            holder.wait(timeout=10)
    assert cpu_latency_now_us() == unconstrained_us


def test_a_device_that_cannot_be_opened_is_one_warning(tmp_path):
    missing = str(tmp_path / "cpu_dma_latency")
    held, warning = cpu_latency.hold(0, device=missing)
    assert held is None
    assert warning.startswith(f"CPU wake-up latency 0 µs not held ({missing}: No such file")


def test_the_line_says_when_the_hold_changes_nothing(tmp_path):
    driver = tmp_path / "current_driver"
    driver.write_text("none\n")
    assert cpu_latency.cpuidle_driver(driver) == "none"
    assert cpu_latency.cpuidle_driver(tmp_path / "absent") is None
    held = cpu_latency.LatencyHold(os.open(os.devnull, os.O_WRONLY), 0)
    with held:
        assert "changes nothing" in cpu_latency.describe(held, "none")
        assert cpu_latency.describe(held, "intel_idle").endswith("; cpuidle driver intel_idle)")
        assert cpu_latency.describe(held, None).endswith("/dev/cpu_dma_latency)")
        c6 = cpu_latency.IdleState(0, "C6", 133)
        assert cpu_latency.describe(held, "intel_idle", c6).endswith(
            "; cpuidle driver intel_idle, deepest idle state C6, 133 µs to leave)"
        )


_KEPT = """
import json, os
from dedc_hil.runtime import rt
from tests.unit.helpers import calling_thread_scheduling
def state():
    locked = [int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmLck:")][0]
    return {**calling_thread_scheduling(), "locked_kb": locked}
rt.apply_realtime(rt.RealtimeSettings(timer_slack_ns=54321))
before = state()
with rt.calling_thread_kept():
    warnings = rt.apply_realtime(rt.RealtimeSettings(1, True, (0,), 1))
    inside = state()
print(json.dumps({"before": before, "inside": inside, "after": state(), "warnings": warnings}))
"""


def test_calling_thread_kept_gives_every_knob_back():
    """In a child: the runner must not become SCHED_FIFO or memory-locked, even briefly."""
    done = subprocess.run(
        [sys.executable, "-c", _KEPT], cwd=REPO, capture_output=True, text=True, timeout=30
    )
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout)
    assert seen["after"] == seen["before"], seen
    assert seen["before"]["slack_ns"] == 54321
    changed = {k for k in seen["before"] if seen["inside"][k] != seen["before"][k]}
    # what the kernel refused is warned about and did not change; the rest did
    refused = {
        "policy": "SCHED_FIFO",
        "priority": "SCHED_FIFO",
        "locked_kb": "mlockall",
        "cpus": "CPU affinity",
        "slack_ns": "timer slack",
    }
    if seen["before"]["cpus"] == [0]:
        refused.pop("cpus")  # one CPU: pinning to it changes nothing
    for knob, word in refused.items():
        warned = any(word in w for w in seen["warnings"])
        assert (knob in changed) != warned, (knob, seen)



def _sysfs(root: Path, cpu: int, states: list[tuple[str, int, int]]) -> None:
    """cpuN/cpuidle/stateK with name, latency (µs) and disable, as the kernel lists them."""
    for k, (name, exit_us, disabled) in enumerate(states):
        state = root / f"cpu{cpu}" / "cpuidle" / f"state{k}"
        state.mkdir(parents=True)
        (state / "name").write_text(name + "\n")
        (state / "latency").write_text(f"{exit_us}\n")
        (state / "disable").write_text(f"{disabled}\n")


def test_the_deepest_enabled_idle_state_of_the_control_cpus(tmp_path):
    _sysfs(tmp_path, 0, [("POLL", 0, 0), ("C1", 1, 0), ("C6", 133, 0), ("C10", 400, 1)])
    _sysfs(tmp_path, 1, [("POLL", 0, 0), ("C1", 2, 0), ("C8", 290, 0)])
    deepest = cpu_latency.deepest_idle_state({0}, root=tmp_path)
    assert deepest == cpu_latency.IdleState(0, "C6", 133)  # C10 is disabled
    assert cpu_latency.deepest_idle_state({0, 1}, root=tmp_path).name == "C8"
    assert cpu_latency.deepest_idle_state({2}, root=tmp_path) is None  # no such CPU listed
    assert cpu_latency.hint(deepest, "intel_idle").startswith(
        "CPU 0 may idle in C6, 133 µs to leave (cpuidle driver intel_idle)"
    )


def test_a_realtime_run_without_a_request_is_told_what_its_wake_ups_pay(monkeypatch):
    """The hint comes with realtime.priority and no cpu_latency_us, where a state costs
    something to leave; never in a default run (a laptop's demo), never with a request."""
    import contextlib

    from dedc_hil.runtime import tuning
    from dedc_hil.runtime.daemon_config import RealtimeCfg

    c6 = cpu_latency.IdleState(0, "C6", 133)
    monkeypatch.setattr(cpu_latency, "deepest_idle_state", lambda cpus: c6)
    monkeypatch.setattr(cpu_latency, "cpuidle_driver", lambda: "intel_idle")
    monkeypatch.setattr(cpu_latency, "hold", lambda us: (None, f"{us} µs not held"))

    def lines_of(**knobs) -> tuple[list[str], list[str]]:
        with contextlib.ExitStack() as stack:
            return tuning._cpu_latency(RealtimeCfg(**knobs), (0,), stack)

    hinted = lines_of(priority=10)[0]
    assert len(hinted) == 1 and hinted[0].startswith("CPU 0 may idle in C6, 133 µs to leave")
    assert lines_of() == ([], [])  # SCHED_OTHER: not a realtime run
    assert lines_of(priority=10, cpu_latency_us=0) == ([], ["0 µs not held"])
    monkeypatch.setattr(cpu_latency, "deepest_idle_state", lambda cpus: None)
    assert lines_of(priority=10) == ([], [])  # nothing listed: nothing to say
