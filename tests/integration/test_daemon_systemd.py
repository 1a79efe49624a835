"""The daemon's systemd protocol against a real AF_UNIX datagram socket as NOTIFY_SOCKET:
READY after the drives are enabled and the first good cycle, WATCHDOG at half WATCHDOG_USEC
only while cycles are healthy, STATUS, RELOADING on SIGHUP (good and bad files), STOPPING on
SIGTERM."""

from __future__ import annotations

import os
import signal
import socket
import threading
import time
from pathlib import Path

import numpy as np

from dedc_hil.analysis.replay import replay_log
from dedc_hil.config import ExitCode
from dedc_hil.runtime.sdnotify import Notifier
from sim_device.config import FaultSpec
from tests.integration.test_daemon_support import HIL_FIG9C, hil_scenario, run_hil, wait_for

WATCHDOG_USEC = 100_000  # the daemon pings every 50 ms
# A ping goes with the first good cycle half of WATCHDOG_USEC after the last one: the median
# gap is that plus a cycle (under 1 ms in lockstep here) and this receiver's scheduling (the
# low bound: a ping read late, the next on time). 10 ms for that keeps a daemon that pings too
# slowly from passing while still well under WATCHDOG_USEC, past which systemd restarts it.
PING_GAP_MIN_S = WATCHDOG_USEC / 2e6 - 0.01
PING_GAP_MAX_S = WATCHDOG_USEC / 2e6 + 0.01


class FakeSystemd:
    """A bound SOCK_DGRAM socket collecting (monotonic time, fields) of every datagram."""

    def __init__(self, path: Path):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.05)
        self.path = str(path)
        self.messages: list[tuple[float, dict[str, str]]] = []
        self._arrived = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            self._add(data)

    def _add(self, data: bytes) -> None:
        fields = dict(line.split("=", 1) for line in data.decode().splitlines())
        with self._arrived:
            self.messages.append((time.monotonic(), fields))
            self._arrived.notify_all()

    def wait_for(self, predicate, timeout_s: float = 10.0) -> bool:
        """Until a datagram makes ``predicate(messages)`` true (the timeout only bounds a
        failure)."""
        with self._arrived:
            return self._arrived.wait_for(lambda: predicate(self.messages), timeout_s)

    def close(self):
        """Stop, then take what is still queued: everything the daemon sent before it
        returned is in the socket, so nothing is waited for."""
        self._stop.set()
        self._thread.join(1.0)
        self.sock.setblocking(False)
        while True:
            try:
                data = self.sock.recv(4096)
            except BlockingIOError:
                break
            self._add(data)
        self.sock.close()

    def times(self, key: str) -> list[float]:
        return [t for t, f in self.messages if key in f]

    def notifier(self) -> Notifier:
        env = {"NOTIFY_SOCKET": self.path, "WATCHDOG_USEC": str(WATCHDOG_USEC)}
        return Notifier.from_env(env, pid=os.getpid())


def _running(messages) -> list[str]:
    return [f["STATUS"] for _, f in messages if f.get("STATUS", "").startswith("active: cycle ")]


def _stopping(messages) -> bool:
    return any(f.get("STOPPING") == "1" for _, f in messages)


def test_ready_watchdog_status_reload_stopping(tmp_path):
    systemd = FakeSystemd(tmp_path / "notify")
    good = tmp_path / "good.yaml"
    good.write_text(HIL_FIG9C.read_text().replace("kp: 7.722", "kp: 8.0"))
    bad_syntax = tmp_path / "bad.yaml"
    bad_syntax.write_text("name: [unclosed\n")
    structural = tmp_path / "structural.yaml"
    structural.write_text(HIL_FIG9C.read_text().replace("period_s: 0.001", "period_s: 0.002"))
    scenario_file = tmp_path / "scenario.yaml"
    scenario_file.write_text(HIL_FIG9C.read_text())
    marks: dict[str, float] = {}

    def hup(daemon, text: Path, expect_reloads: int, expect_rejected: int):
        scenario_file.write_text(text.read_text())
        os.kill(os.getpid(), signal.SIGHUP)
        assert wait_for(
            lambda: (
                daemon.report.reloads == expect_reloads
                and daemon.report.reloads_rejected == expect_rejected
            )
        )

    def drive(daemon, emu):
        assert systemd.wait_for(lambda m: any("READY" in f for _, f in m))
        # Three status lines (0.2 s apart) and ten watchdog pings before the first SIGHUP.
        assert systemd.wait_for(lambda m: len(_running(m)) >= 3)
        assert systemd.wait_for(lambda m: sum("WATCHDOG" in f for _, f in m) >= 10)
        marks["hup"] = time.monotonic()
        hup(daemon, good, 1, 0)
        hup(daemon, bad_syntax, 1, 1)
        hup(daemon, structural, 1, 2)
        # The loop goes on after the rejected reloads: a status line after the last one.
        n = len(_running(systemd.messages))
        assert systemd.wait_for(lambda m: len(_running(m)) > n)
        marks["term"] = time.monotonic()
        os.kill(os.getpid(), signal.SIGTERM)

    try:
        run = run_hil(
            tmp_path,
            hil_scenario(),
            scenario_file=scenario_file,
            duration_s=0,
            notifier=systemd.notifier(),
            install_signals=True,
            during=drive,
            daemon={"cycle.status_interval_s": 0.2},
        )
        assert systemd.wait_for(_stopping)
    finally:
        systemd.close()
    r = run.report
    assert r.exit_code == ExitCode.OK, r.fault
    msgs = systemd.messages

    # READY=1 once at start-up, after bring-up: its STATUS shows cycle 0 with all drives enabled.
    ready = [(t, f) for t, f in msgs if f.get("READY") == "1" and "RELOADING" not in f]
    t_ready, first_ready = ready[0]
    assert first_ready["STATUS"] == (
        "active: cycle 0, overruns 0, missed TPDO 0, drives 1:OE 2:OE 3:OE"
    )
    before = [f for t, f in msgs if t < t_ready]
    assert any(f.get("STATUS", "").startswith("configured:") for f in before)
    assert not any("WATCHDOG" in f for f in before)

    # WATCHDOG=1 every ~50 ms while cycling.
    pings = np.array(systemd.times("WATCHDOG"))
    assert len(pings) >= 10
    gaps = np.diff(pings)
    assert PING_GAP_MIN_S <= float(np.median(gaps)) <= PING_GAP_MAX_S, np.median(gaps)

    # STATUS= with cycle count, overruns and drive states, every status interval.
    statuses = [f["STATUS"] for t, f in msgs if "STATUS" in f and t > t_ready]
    running = [s for s in statuses if s.startswith("active: cycle ")]
    assert len(running) >= 3
    assert all(s.endswith("drives 1:OE 2:OE 3:OE") for s in running)

    # Three SIGHUPs: RELOADING=1 with MONOTONIC_USEC each, then READY=1 with the outcome.
    reloading = [(t, f) for t, f in msgs if f.get("RELOADING") == "1"]
    assert len(reloading) == 3
    for _, f in reloading:
        assert int(f["MONOTONIC_USEC"]) > 0
    after_reload = [f["STATUS"] for t, f in ready[1:]]
    assert after_reload[0].startswith("reloaded gains and limits from")
    assert after_reload[1].startswith("reload rejected, old config kept:")
    assert "not valid YAML" in after_reload[1]
    assert after_reload[2].startswith("reload rejected, old config kept:")
    assert "period_s: only controller gains" in after_reload[2]
    assert r.reloads == 1 and r.reloads_rejected == 2
    assert run.daemon.params.pd_kp.tolist() == [8.0, 8.0, 8.0]
    # The log says which gains ran after the reload, and replay takes them from there: bit
    # for bit (before, the log named the file only and replay reported DIFFERENT from then)
    (line,) = [e.message for e in run.log.events if e.message.startswith("reloaded gains")]
    assert '"pd": {"kd": 0.7336, "kp": 8.0}' in line, line
    replayed = replay_log(r.log_paths)
    assert replayed.matched, replayed.first
    assert (replayed.reloads, replayed.reloads_replayed) == (1, 1)

    # SIGTERM: STOPPING=1, after which the watchdog pings only while the stop still cycles.
    stopping = [t for t, f in msgs if f.get("STOPPING") == "1"]
    assert len(stopping) == 1 and stopping[0] >= marks["term"]


def test_watchdog_stops_while_cycles_stall(tmp_path):
    """All drives silent for 3 cycles in lockstep, each cycle waiting 0.3 s for them: no good
    cycle for ~0.9 s, so no WATCHDOG=1 in that time (systemd would restart a stuck loop)."""
    systemd = FakeSystemd(tmp_path / "notify")
    stall = FaultSpec(kind="silent", from_cycle=1500, until_cycle=1503)
    try:
        run = run_hil(
            tmp_path,
            hil_scenario(duration_s=2.5),
            faults=(stall,),
            notifier=systemd.notifier(),
            daemon={
                "cycle.lockstep_timeout_s": 0.3,
                "cycle.max_missed_tpdo": 5,
                "drives.heartbeat_timeout_ms": 5000,
            },
        )
        assert systemd.wait_for(_stopping)
    finally:
        systemd.close()
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    assert run.report.missed_tpdo == 9
    pings = np.array(systemd.times("WATCHDOG"))
    gaps = np.diff(pings)
    assert gaps.max() >= 0.8  # the stall
    assert np.sum(gaps >= 0.5) == 1  # and only the stall
    assert float(np.median(gaps)) <= PING_GAP_MAX_S, np.median(gaps)  # healthy around it
