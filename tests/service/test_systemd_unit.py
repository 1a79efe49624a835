"""The shipped unit under a real systemd (PID 1), installed as its comments say: a system user,
/etc/dedc-hil from `dedc-hil config export`, the non-editable venv /opt/dedc-hil/.venv (made
on the host with /usr/bin/python3 by tools/check-wheel), dedc-sim as a second unit on vcan0.

Runs where systemd is PID 1 and we are root: in the vcan-vm guest with VCANVM_INIT=systemd
(tools/test does that). The tests run in file order and share one installation; each states
what it measured on stdout (pytest -s, or the -rA summary).

The scenario is hil_fig9c with a sine of 0.2 rad around 0 instead of the 0 -> 1 rad move: a
process restarted by the watchdog starts its reference at the scenario's start while the links
stand where the killed one left them, and until the safe start of issue 12 a start more than
max_following_error_rad (0.5) away faults at cycle 0. Around 0 the links are never that far.
"""

from __future__ import annotations

import grp
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from tests.unit.helpers import cpu_latency_now_us, idle_pollers_of

VENV = Path(os.environ.get("DEDC_SERVICE_VENV", "/opt/dedc-hil/.venv"))
ETC = Path("/etc/dedc-hil")
UNITS = Path("/etc/systemd/system")
LOGS = Path("/var/log/dedc-hil")
SCENARIO = ETC / "scenarios" / "hil_sine.yaml"
SINE = "trajectory: {kind: sine, q0_rad: 0.0, amplitude_rad: 0.2, freq_hz: 0.5}"

pytestmark = [
    pytest.mark.systemd,
    pytest.mark.skipif(
        not Path("/run/systemd/system").is_dir() or os.geteuid() != 0,
        reason="needs systemd as PID 1 and root: run through VCANVM_INIT=systemd "
        "$DEDC_VCAN_RUNNER (tools/test does)",
    ),
    pytest.mark.skipif(
        not (VENV / "bin" / "dedc-hil").exists(),
        reason=f"no {VENV}: tools/check-wheel {VENV} makes it (tools/test does, as root)",
    ),
]

LATENCY_DEVICE = Path("/dev/cpu_dma_latency")
UNCONSTRAINED_US = 2_000_000_000  # the kernel's value with no request held (PM_QOS_DEFAULT_VALUE)

SIM_UNIT = f"""[Unit]
Description=dedc-sim: three emulated CiA 402 drives on vcan0 (for the tests)
[Service]
ExecStart={VENV}/bin/dedc-sim --config {ETC}/sim.yaml --scenario {SCENARIO} --channel vcan0
User=dedc-hil
"""


def sh(cmd: str, check: bool = True, timeout: float = 60) -> subprocess.CompletedProcess:
    done = subprocess.run(cmd, shell=True, capture_output=True, text=True, timeout=timeout)
    if check and done.returncode != 0:
        tail = subprocess.run(
            "systemctl status --no-pager -n 30 dedc-hil dedc-sim; journalctl -n 30 --no-pager",
            shell=True,
            capture_output=True,
            text=True,
            timeout=30,
        ).stdout
        raise AssertionError(f"{cmd}: exit {done.returncode}\n{done.stdout}{done.stderr}{tail}")
    return done


def show(unit: str) -> dict[str, str]:
    out = sh(f"systemctl show {unit} --no-pager").stdout
    return dict(line.split("=", 1) for line in out.splitlines() if "=" in line)


def wait_until(predicate, timeout_s: float, what: str):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"not within {timeout_s} s: {what}; dedc-hil: {show('dedc-hil')}")


def cycle_count() -> int | None:
    match = re.match(r"active: cycle (\d+)", show("dedc-hil").get("StatusText", ""))
    return int(match.group(1)) if match else None


def journal(priority: str | None = None, since: str = "") -> str:
    p = f" -p {priority}" if priority else ""
    return sh(f"journalctl -u dedc-hil -o cat --no-pager{p} {since}").stdout


def main_pid() -> int:
    return int(show("dedc-hil")["MainPID"])


def cycling_past(count: int, timeout_s: float) -> int:
    return wait_until(lambda: (cycle_count() or 0) > count and cycle_count(), timeout_s, "cycles")


@pytest.fixture(scope="module")
def installed():
    """The install steps of config/dedc-hil.service's comments, then dedc-sim started."""
    if sh("id dedc-hil", check=False).returncode != 0:
        sh("useradd --system --no-create-home --shell /usr/sbin/nologin dedc-hil")
    sh(f"{VENV}/bin/dedc-hil config export {ETC} --force")
    fig9c = (ETC / "scenarios" / "hil_fig9c.yaml").read_text()
    sine = re.sub(r"^trajectory:.*$", SINE, fig9c, count=1, flags=re.M)
    SCENARIO.write_text(sine.replace("name: hil_fig9c", "name: hil_sine"))
    cfg = yaml.safe_load((ETC / "dedc-hil.yaml").read_text())
    cfg["scenario"] = str(SCENARIO)
    # The limits of the unit allow both; the guest has one CPU. The idle poller is a process
    # of its own, which the unit's sandbox and its stop must allow and end.
    cfg["realtime"].update(priority=50, lock_memory=True, cpus=[0], idle_poll=True)
    # The CPU latency request: through the unit's BindPaths=-/DeviceAllow= and the shipped
    # udev rule where the kernel has the device, as the README installs it; the vcan-vm
    # guest's kernel (UML 6.1) has none, so there the unit must start without it
    cfg["realtime"]["cpu_latency_us"] = 0
    if LATENCY_DEVICE.exists():
        assert cpu_latency_now_us() == UNCONSTRAINED_US
        sh(f"cp {ETC}/60-dedc-hil.rules /etc/udev/rules.d/ && udevadm control --reload")
        sh(f"udevadm trigger --action=change /sys/class/misc/{LATENCY_DEVICE.name}")
        sh("udevadm settle")
    (ETC / "dedc-hil.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    # The emulator keeps the shipped 0.5 s SYNC watchdog: the daemon locks its memory (over a
    # second under user-mode Linux) before it enables the drives, not between the enable and
    # the first SYNC.
    sh(f"cp {ETC}/dedc-hil.service {UNITS}/dedc-hil.service")
    (UNITS / "dedc-sim.service").write_text(SIM_UNIT)
    sh("systemctl daemon-reload")
    sh("systemctl start dedc-sim")
    yield
    sh("systemctl stop dedc-hil dedc-sim", check=False)


def test_start_is_ready_with_sched_fifo_on_the_control_thread_only(installed):
    t0 = time.monotonic()
    sh("systemctl start dedc-hil")  # Type=notify: returns once READY=1 arrived
    ready_s = time.monotonic() - t0
    props = show("dedc-hil")
    assert props["ActiveState"] == "active", props
    count = cycling_past(0, 10)
    print(f"\nsystemctl start -> READY: {ready_s:.1f} s; STATUS: {props['StatusText']!r}")
    assert ready_s < 30

    pid = main_pid()
    tids = sorted(int(t) for t in os.listdir(f"/proc/{pid}/task"))
    fifo = [t for t in tids if os.sched_getscheduler(t) == os.SCHED_FIFO]
    # The control loop runs on the main thread; every helper is SCHED_OTHER on all CPUs.
    assert fifo == [pid], {t: os.sched_getscheduler(t) for t in tids}
    assert os.sched_getparam(pid).sched_priority == 50
    assert os.sched_getaffinity(pid) == {0}
    locked_kb = int(re.search(r"VmLck:\s+(\d+) kB", Path(f"/proc/{pid}/status").read_text())[1])
    assert locked_kb > 10_000  # mlockall(MCL_CURRENT | MCL_FUTURE): the whole interpreter
    assert "not applied" not in journal()
    print(f"main pid {pid}: SCHED_FIFO 50 on CPU 0, VmLck {locked_kb} kB, threads {len(tids)}")
    pollers = idle_pollers_of(pid)
    assert len(pollers) == 1, journal()
    assert os.sched_getscheduler(pollers[0]) == os.SCHED_IDLE
    assert os.sched_getaffinity(pollers[0]) == {0}
    assert "idle poll on CPUs [0]" in journal() and "idle poll on CPU 0 not" not in journal()
    assert "control thread SCHED_OTHER" not in journal()  # SCHED_FIFO, as it asks
    if LATENCY_DEVICE.exists():
        device = LATENCY_DEVICE.stat()
        group = grp.getgrnam("dedc-hil").gr_gid
        assert (device.st_gid, device.st_mode & 0o777) == (group, 0o660), device
        assert "CPU wake-up latency held at 0 µs" in journal(), journal()
        assert cpu_latency_now_us() == 0
        print("CPU wake-up latency: held at 0 µs under the unit")
    else:  # BindPaths=- let the unit start; the daemon warned once and went on
        refused = f"CPU wake-up latency 0 µs not held ({LATENCY_DEVICE}: No such file"
        assert journal("warning").count(refused) == 1, journal("warning")
        print(f"CPU wake-up latency: no {LATENCY_DEVICE} in this kernel, one warning")
    assert cycle_count() >= count


def test_reload_takes_new_gains_and_keeps_the_old_on_a_bad_file(installed):
    """STATUS= is rewritten every status interval, so the outcome is read from the journal,
    where the daemon logs it (info for a reload, err for a rejection)."""
    good = SCENARIO.read_text()
    assert "kp: 7.722" in good
    SCENARIO.write_text(good.replace("kp: 7.722", "kp: 8.0"))
    sh("systemctl reload dedc-hil")
    wait_until(lambda: "reloaded gains and limits from" in journal(), 20, "reload")
    count = cycling_past(cycle_count() or 0, 10)  # and cycling on with the new gains

    SCENARIO.write_text("name: [unclosed\n")
    sh("systemctl reload dedc-hil")
    rejected = wait_until(
        lambda: [line for line in journal().splitlines() if "reload rejected" in line],
        20,
        "reload rejected",
    )
    assert "old config kept" in rejected[0] and "not valid YAML" in rejected[0]
    cycling_past(count, 10)
    SCENARIO.write_text(good.replace("kp: 7.722", "kp: 8.0"))
    assert show("dedc-hil")["ActiveState"] == "active"


def test_journal_priorities(installed):
    """Error lines (the rejected reload) at err, info lines (bring-up) below warning."""
    errors = journal("err")
    assert "reload rejected, old config kept" in errors
    warnings = journal("warning")
    assert "lifecycle configured -> active" not in warnings
    assert "lifecycle configured -> active" in journal()


def test_watchdog_kills_a_stalled_loop_and_the_restart_cycles_again(installed):
    old_pid = main_pid()
    restarts = int(show("dedc-hil")["NRestarts"])
    old_pollers = idle_pollers_of(old_pid)
    assert len(old_pollers) == 1
    stopped = time.monotonic()
    os.kill(old_pid, signal.SIGSTOP)
    new_pid = wait_until(
        lambda: (
            (p := main_pid()) not in (0, old_pid)
            and show("dedc-hil")["ActiveState"] == "active"
            and p
        ),
        60,
        "a new main process, READY",
    )
    ready_s = time.monotonic() - stopped
    cycling_past(0, 20)
    cycling_s = time.monotonic() - stopped
    new_pollers = idle_pollers_of(new_pid)
    assert len(new_pollers) == 1 and not Path(f"/proc/{old_pollers[0]}").exists()
    if LATENCY_DEVICE.exists():
        assert cpu_latency_now_us() == 0  # the new process's request (the killed one's ended)
    assert int(show("dedc-hil")["NRestarts"]) == restarts + 1
    # The new process took its reference from where the first left the links (the safe
    # start), and said so: the last start line of the journal is the new process's.
    starts = [ln for ln in journal().splitlines() if "reference starts at" in ln]
    assert starts and "measured" in starts[-1], starts[-1:]
    print(f"restart: {starts[-1]}")
    # Nothing but the watchdog acts on a stopped process here (PID 1's own "Watchdog timeout"
    # line does not reach this guest's journal): it is gone, and systemd counted one restart.
    assert not Path(f"/proc/{old_pid}").exists()
    print(
        f"\nSIGSTOP of {old_pid} -> new main pid {new_pid} READY after {ready_s:.1f} s, "
        f"cycling after {cycling_s:.1f} s (WatchdogSec=2, RestartSec=1)"
    )

    t0 = time.monotonic()
    sh("systemctl stop dedc-hil", timeout=30)
    props = show("dedc-hil")
    keys = ("ExecMainCode", "ExecMainStatus", "Result", "NRestarts", "ExecMainPID")
    assert props["ExecMainStatus"] == "0" and props["Result"] == "success", (
        {k: props[k] for k in keys},
        sh("journalctl -u dedc-hil -o short-monotonic --no-pager -n 25").stdout,
    )
    print(f"systemctl stop: exit 0 after {time.monotonic() - t0:.1f} s")
    # the killed run's idle poller and the stopped run's ended with their runs, and the
    # CPU latency request with the last
    assert [p for p in old_pollers + new_pollers if Path(f"/proc/{p}").exists()] == []
    assert cpu_latency_now_us() == (UNCONSTRAINED_US if LATENCY_DEVICE.exists() else None)

    logs = sorted(LOGS.glob("*.mcap"))
    assert len(logs) >= 2  # the killed run's and the restarted run's
    for path in logs:
        done = sh(f"{VENV}/bin/dedc-hil inspect --json {path}", check=False)
        assert done.returncode == 0, f"{path}: {done.stdout} {done.stderr}"


def test_a_bad_config_fails_once_and_is_not_restarted(installed):
    cfg = yaml.safe_load((ETC / "dedc-hil.yaml").read_text())
    cfg["drives"]["node_ids"] = [1, 2]  # two drives for three links: exit 2
    (ETC / "bad.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    dropin = UNITS / "dedc-hil.service.d"
    dropin.mkdir(exist_ok=True)
    (dropin / "bad.conf").write_text(
        f"[Service]\nExecStart=\nExecStart={VENV}/bin/dedc-hil run --config {ETC}/bad.yaml\n"
    )
    sh("systemctl daemon-reload")
    try:
        restarts = int(show("dedc-hil")["NRestarts"])
        assert sh("systemctl start dedc-hil", check=False).returncode != 0
        # failed, not "activating (auto-restart)": systemd decided against a restart.
        props = wait_until(
            lambda: (p := show("dedc-hil"))["ActiveState"] == "failed" and p, 30, "failed"
        )
        assert props["ExecMainStatus"] == "2" and props["Result"] == "exit-code", props
        assert int(props["NRestarts"]) == restarts
        # The one-line refusal is an error in the journal (<3> on stderr), not INFO.
        assert "drives.node_ids: 2 drives [1, 2] for 3 links" in journal("err")
    finally:
        (dropin / "bad.conf").unlink()
        sh("systemctl daemon-reload && systemctl reset-failed dedc-hil", check=False)
