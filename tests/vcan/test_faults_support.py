"""Harness for the fault-matrix tests on vcan0 (no tests here; pytest collects none).

dedc-sim and `dedc-hil run` are separate processes, as in tests/vcan/test_daemon_e2e.py. Each
case is judged from four records: the daemon's stderr (its log) and exit code, the emulator's
truth recording (/sim/truth: the current each drive really applied, period by period) and the
daemon's MCAP, whose /can topic holds every frame the daemon sent, so every current command is
checked against the configured limit.

Cycle numbers: in lockstep the emulator's physics clock k counts SYNCs and the daemon's
cycle seq is the same k (the daemon sends the first SYNC after bring-up). In realtime k follows
CLOCK_MONOTONIC from the first SYNC in OPERATION ENABLED, and a wall-clock instant t maps to
k = (t - t0) / period with t0 = log_time - seq * period of any truth record.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import yaml

from dedc_hil.fieldbus import cia402
from dedc_hil.recorder.reader import LogData, read_log, read_truth
from sim_device.control import request

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "config" / "scenarios"
CHANNEL = "vcan0"
RATED_A = 2.0  # hil_fig9c and hil_rt_100hz: 0x6075 = 2000 mA
LIMIT_A = 5.0  # the fault scenarios' controller.current_limit_A
LIMIT_PER_MILLE = round(1000 * LIMIT_A / RATED_A)  # 2500: no RPDO may carry more
# Controlwords the daemon may send while cycling or stopping (CiA 402 commands).
CONTROLWORDS = {0x00, 0x02, 0x06, 0x07, 0x0F, 0x80}
PATIENT_SYNC_TIMEOUT_S = 5.0  # the guest freezes for longer than the product's 0.5 s at times
# ... and so for the drives' heartbeat consumer (0x1016): a frozen guest looks like a dead
# master. The product's 150 ms is measured in test_master_loss.py.
PATIENT_CONSUMER_MS = 5000


def fault_scenario(
    tmp: Path, base: str = "hil_fig9c.yaml", duration_s: float | None = None, **changes
) -> Path:
    """A copy of a HIL scenario with a real current limit (the paper's has 1000 A)."""
    data = yaml.safe_load((SCENARIOS / base).read_text())
    data["controller"]["current_limit_A"] = LIMIT_A
    if duration_s is not None:
        data["duration_s"] = duration_s
    data.update(changes)
    path = tmp / f"scenario-{time.monotonic_ns()}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _merge(base: dict, extra: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def daemon_config(tmp: Path, **sections: dict) -> Path:
    """config/dedc-hil.yaml with /can recorded and the given sections merged in."""
    base = yaml.safe_load((REPO / "config" / "dedc-hil.yaml").read_text())
    base["drives"]["eds"] = str(REPO / "config" / "drive.eds")
    base["record"]["can"] = True
    base["record"]["folder"] = str(tmp)
    base["master"]["consumer_time_ms"] = PATIENT_CONSUMER_MS
    cfg = _merge(base, sections)
    path = tmp / f"daemon-{time.monotonic_ns()}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def _ids_filter(*ids: int) -> list[dict]:
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]


class Sim:
    """dedc-sim on vcan0 with a truth recording, a control socket and a fault plan."""

    def __init__(
        self,
        tmp: Path,
        scenario: Path,
        *,
        mode: str = "lockstep",
        plan: list[dict] | None = None,
        watchdog: dict | None = None,
        checks: dict | None = None,
        seed: int = 7,
        name: str = "sim",
        eds: str | None = str(REPO / "config" / "drive.eds"),  # None: each profile's EDS
        channel: str = CHANNEL,
        args: tuple[str, ...] = (),  # more dedc-sim options (e.g. --links 4-6)
    ):
        self.channel = channel
        self.tmp = tmp
        self.name = name
        self.truth_path = tmp / f"{name}-truth.mcap"
        self.control = tmp / f"{name}-{time.monotonic_ns()}.sock"
        self.log_path = tmp / f"{name}.log"
        cfg = yaml.safe_load((REPO / "config" / "sim.yaml").read_text())
        cfg["eds"] = eds
        cfg["watchdog"].update({"sync_timeout_s": PATIENT_SYNC_TIMEOUT_S, **(watchdog or {})})
        cfg["checks"].update(checks or {})
        cfg["faults"]["plan"] = plan or []
        cfg["faults"]["seed"] = seed
        self.config = tmp / f"{name}-{time.monotonic_ns()}.yaml"
        self.config.write_text(yaml.safe_dump(cfg))
        self._stderr = open(self.log_path, "ab")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "sim_device",
                *("--config", str(self.config), "--scenario", str(scenario)),
                *("--mode", mode, "--interface", "socketcan", "--channel", channel),
                *("--control-socket", str(self.control), "--truth", str(self.truth_path)),
                *args,
            ],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=self._stderr,
        )
        self._wait_booted()

    def _wait_booted(self) -> None:
        with can.Bus(
            interface="socketcan",
            channel=self.channel,
            can_filters=_ids_filter(0x701, 0x702, 0x703),
        ) as bus:
            seen: set[int] = set()
            end = time.monotonic() + 30
            while len(seen) < 3 and time.monotonic() < end:
                msg = bus.recv(0.5)
                if msg is not None:
                    seen.add(msg.arbitration_id)
        assert len(seen) == 3, f"dedc-sim did not come up: {self.log_text()}"

    def status(self) -> dict:
        return request(self.control, {"op": "status"})

    def inject(self, **fault) -> dict:
        reply = request(self.control, {"op": "inject", "fault": fault})
        assert reply["ok"], reply
        return reply

    def log_text(self) -> str:
        if not self._stderr.closed:  # closed by stop(); the file stays readable
            self._stderr.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if not self._stderr.closed:
            self._stderr.close()
        return self.proc.returncode

    def truth(self):
        return read_truth(self.truth_path)


class Daemon:
    """`dedc-hil run` as a process; stderr (its whole log) goes to a file. ``prefix``: a
    command to run it under (e.g. setpriv, to drop privileges)."""

    def __init__(
        self,
        tmp: Path,
        config: Path,
        scenario: Path,
        *args: str,
        name: str = "run",
        prefix: tuple[str, ...] = (),
        channel: str | None = CHANNEL,  # None: the config's (its buses: list)
    ):
        self.out = tmp / f"{name}.mcap"
        self.err_path = tmp / f"{name}.stderr"
        self._err = open(self.err_path, "wb")  # noqa: SIM115 - closed in wait()
        self.started = time.monotonic()
        self.proc = subprocess.Popen(
            [
                *prefix,
                sys.executable,
                "-m",
                "dedc_hil.cli",
                "run",
                *("--config", str(config), "--scenario", str(scenario)),
                *(("--interface", "socketcan", "--channel", channel) if channel else ()),
                *("--out", str(self.out)),
                *args,
            ],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=self._err,
        )

    def wait(self, timeout_s: float = 120.0) -> int:
        try:
            rc = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(
                f"daemon still running after {timeout_s} s: {self.stderr()}"
            ) from None
        finally:
            if not self._err.closed:
                self._err.close()
        return rc

    def stderr(self) -> str:
        if not self._err.closed:
            self._err.flush()
        return self.err_path.read_text(errors="replace")

    def fault_line(self) -> str:
        lines = [ln for ln in self.stderr().splitlines() if " FAULT: " in ln]
        assert lines, self.stderr()
        return lines[0]

    def log(self) -> LogData:
        paths = [self.out] if self.out.exists() else []
        paths += sorted(self.out.parent.glob(f"{self.out.stem}_[0-9][0-9][0-9][0-9].mcap"))
        return read_log(paths)


def count_frames(can_id: int, until: int, timeout_s: float = 60.0) -> int:
    with can.Bus(interface="socketcan", channel=CHANNEL, can_filters=_ids_filter(can_id)) as bus:
        n = 0
        end = time.monotonic() + timeout_s
        while n < until and time.monotonic() < end:
            if bus.recv(0.5) is not None:
                n += 1
    return n


# -- judging a run --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class CommandCheck:
    rpdos: int  # RPDO1 frames the daemon sent (every one checked)
    max_abs_per_mille: int
    first_seq: int


def check_commands(log: LogData, limit_per_mille: int = LIMIT_PER_MILLE) -> CommandCheck:
    """Every RPDO1 in /can: a known controlword, a target torque within the limit.

    The daemon builds the target from a float that the DE or a bad measurement could make
    NaN or huge: this is where such a value would show, whatever the /cycle record says.
    """
    n = 0
    worst = 0
    for frame in log.can:
        if frame.direction != "tx" or not 0x201 <= frame.can_id <= 0x27F:
            continue
        cw, target = cia402.decode_rpdo1(frame.data)
        assert cw in CONTROLWORDS, f"controlword {cw:#06x} in {frame}"
        assert abs(target) <= limit_per_mille, f"target {target} per mille > limit in {frame}"
        worst = max(worst, abs(target))
        n += 1
    assert n > 0, "no RPDO1 in /can (record.can off?)"
    return CommandCheck(n, worst, int(log.cycles.seq[0]) if len(log.cycles) else -1)


def zero_current_from(truth, k_from: int) -> int | None:
    """The first physics cycle k >= k_from from which every drive applies 0 A to the end of
    the recording; None if the current is not 0 at its end."""
    seq = truth.seq
    nonzero = np.flatnonzero(np.any(truth.i != 0.0, axis=1) & (seq >= k_from))
    after = seq[nonzero[-1]] + 1 if nonzero.size else k_from
    if after > seq[-1]:
        return None
    return int(max(after, k_from))


def realtime_k(truth, wall_ns: int, period_s: float) -> int:
    """The physics cycle of a CLOCK_REALTIME instant in a realtime emulator's recording."""
    period_ns = round(period_s * 1e9)
    t0 = int(truth.log_time_ns[0]) - int(truth.seq[0]) * period_ns
    return (wall_ns - t0) // period_ns


def report(case: str, **figures) -> None:
    """One line per case, collected by RELIABILITY.md."""
    print(f"\nFAULT-MATRIX {case}: " + json.dumps(figures, sort_keys=False, default=str))
