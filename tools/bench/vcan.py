#!/usr/bin/env python3
"""Benchmark 3: lockstep throughput on a real SocketCAN vcan0, master and drives as two
processes. Needs vcan0; tools/bench runs it through $DEDC_VCAN_RUNNER where the host has
none. Prints one ``BENCH_VCAN_JSON {...}`` line with the figures.

Three masters, each for ``--seconds``, each against a separate drive process:

- dedc-hil: the daemon (`Daemon.run`, lockstep, hil_fig9c) against `dedc-sim` (the emulator):
  cycles / `Report.cycling_s` (first SYNC to the end of the loop; bring-up not counted).
- (a) bare python-can exchange of the same frames: SYNC out, 3 TPDO1 (8 bytes) in, 3 RPDO1
  (4 bytes) out, against a responder process that answers each SYNC with 3 prebuilt TPDO1s.
  No decoding, no control, no log: the floor python-can on this kernel allows.
- (b) the same master loop written with the `canopen` package against `dedc-sim`: SYNC by
  `network.sync.transmit()`, TPDO1s through `node.tpdo[1].add_callback` (decoded by canopen's
  PDO map, the callbacks run on canopen's notifier thread), the same `controller.step`,
  RPDO1s by setting the mapped variables and `node.rpdo[1].transmit()`, the same recorder.

Then the SYNC's period jitter at 1 kHz from kernel timestamps, sent by the kernel's BCM and by
a Python timer, beside cyclictest (`sync_jitter`), and syscalls per cycle by strace
(`tools/bench/syscalls.py`).

    .venv/bin/python tools/bench/vcan.py [--seconds S] [--channel vcan0]
    .venv/bin/python tools/bench/vcan.py responder --seconds S    (the bare drives, internal)
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
HIL_FIG9C = ROOT / "config" / "scenarios" / "hil_fig9c.yaml"
EDS = ROOT / "config" / "drive.eds"
NODE_IDS = (1, 2, 3)
MARK = "BENCH_VCAN_JSON "
STATUSWORD_ENABLED = 0x0237


def _ids_filter(*ids: int) -> list[dict]:
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]


# -- drive processes ----------------------------------------------------------------------------


def responder(channel: str, seconds: float) -> int:
    """The bare drives: each SYNC is answered by 3 prebuilt TPDO1s; RPDOs are read and dropped."""
    import can

    from dedc_hil.fieldbus import cia402

    tpdos = [
        can.Message(
            arbitration_id=cia402.tpdo1_id(n),
            data=cia402.encode_tpdo1(STATUSWORD_ENABLED, 1000 * n, 0),
            is_extended_id=False,
        )
        for n in NODE_IDS
    ]
    rx_ids = [cia402.SYNC_ID] + [cia402.rpdo1_id(n) for n in NODE_IDS]
    with can.Bus(interface="socketcan", channel=channel, can_filters=_ids_filter(*rx_ids)) as bus:
        print("ready", flush=True)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = bus.recv(0.5)
            if msg is not None and msg.arbitration_id == cia402.SYNC_ID:
                for t in tpdos:
                    bus.send(t)
    return 0


class SimProcess:
    """dedc-sim on the channel, lockstep, hil_fig9c; up once every node sent a heartbeat."""

    def __init__(self, channel: str, log_path: Path):
        import can

        self._log = open(log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sim_device", "--scenario", str(HIL_FIG9C)]
            + ["--mode", "lockstep", "--interface", "socketcan", "--channel", channel],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=self._log,
        )
        hb = [0x700 + n for n in NODE_IDS]
        with can.Bus(interface="socketcan", channel=channel, can_filters=_ids_filter(*hb)) as bus:
            seen: set[int] = set()
            end = time.monotonic() + 30.0
            while len(seen) < len(NODE_IDS) and time.monotonic() < end:
                msg = bus.recv(0.5)
                if msg is not None:
                    seen.add(msg.arbitration_id)
        if len(seen) < len(NODE_IDS):
            self.stop()
            raise RuntimeError(f"dedc-sim did not come up on {channel} (log {log_path})")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()


# -- the three masters --------------------------------------------------------------------------


def run_daemon(channel: str, seconds: float, tmp: Path) -> dict:
    from dedc_hil.runtime.daemon import Daemon
    from dedc_hil.runtime.daemon_config import load_config, with_overrides
    from dedc_hil.runtime.runplan import prepare
    from dedc_hil.runtime.sdnotify import Notifier

    cfg = with_overrides(
        load_config(None),
        **{"bus.interface": "socketcan", "bus.channel": channel, "cycle.mode": "lockstep"},
    )
    plan = prepare(cfg, scenario_path=HIL_FIG9C, out=tmp / "daemon.mcap", duration_s=seconds)
    sim = SimProcess(channel, tmp / "sim_daemon.log")
    try:
        report = Daemon(plan, notifier=Notifier(None), install_signals=False).run()
    finally:
        sim.stop()
    if report.exit_code != 0:
        raise RuntimeError(f"daemon run failed: {report.fault}")
    return {
        "cycles": report.cycles,
        "seconds": report.cycling_s,
        "cycles_per_s": report.cycles / report.cycling_s,
        "missed_tpdo": report.missed_tpdo,
    }


def run_bare(channel: str, seconds: float) -> dict:
    import can

    from dedc_hil.fieldbus import cia402

    proc = subprocess.Popen(
        [sys.executable, __file__, "responder", "--channel", channel]
        + ["--seconds", str(seconds + 10.0)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        if proc.stdout.readline().strip() != "ready":
            raise RuntimeError("bare responder did not start")
        sync = can.Message(arbitration_id=cia402.SYNC_ID, data=b"", is_extended_id=False)
        rpdos = [
            can.Message(
                arbitration_id=cia402.rpdo1_id(n),
                data=cia402.encode_rpdo1(0x0F, 0),
                is_extended_id=False,
            )
            for n in NODE_IDS
        ]
        tpdo_ids = [cia402.tpdo1_id(n) for n in NODE_IDS]
        with can.Bus(
            interface="socketcan", channel=channel, can_filters=_ids_filter(*tpdo_ids)
        ) as bus:
            cycles, lost = 0, 0
            started = time.monotonic()
            end = started + seconds
            while time.monotonic() < end:
                bus.send(sync)
                got = 0
                while got < len(NODE_IDS):
                    if bus.recv(0.2) is None:
                        lost += 1
                        break
                    got += 1
                for m in rpdos:
                    bus.send(m)
                cycles += 1
            elapsed = time.monotonic() - started
    finally:
        proc.terminate()
        proc.wait(10)
    return {"cycles": cycles, "seconds": elapsed, "cycles_per_s": cycles / elapsed, "lost": lost}


def run_canopen(channel: str, seconds: float, tmp: Path) -> dict:
    import canopen
    import numpy as np

    from dedc_hil.compose import controller_params
    from dedc_hil.config import load_scenario
    from dedc_hil.control import controller as ctl
    from dedc_hil.control import units
    from dedc_hil.fieldbus import cia402
    from dedc_hil.fieldbus.cia402 import State402
    from dedc_hil.recorder.writer import McapLog, ThreadedRecorder

    scenario = load_scenario(HIL_FIG9C)
    p = controller_params(scenario)
    cpr = scenario.drive.encoder_counts_per_rev
    sim = SimProcess(channel, tmp / "sim_canopen.log")
    net = canopen.Network()
    net.connect(interface="socketcan", channel=channel)
    meta = {"version": "bench", "config": "", "scenario": scenario.name, "mode": "lockstep"}
    recorder = ThreadedRecorder(McapLog(tmp / "canopen.mcap", meta))
    recorder.start()
    try:
        nodes = [net.add_node(n, str(EDS)) for n in NODE_IDS]
        got: dict[int, tuple[int, int]] = {}
        all_in = threading.Event()

        def on_tpdo(node_id):
            def callback(pdo_map) -> None:
                got[node_id] = (pdo_map["Statusword"].raw, pdo_map["Position actual value"].raw)
                if len(got) == len(NODE_IDS):
                    all_in.set()

            return callback

        for node in nodes:
            node.tpdo.read(from_od=True)
            node.rpdo.read(from_od=True)
            node.tpdo[1].add_callback(on_tpdo(node.id))
            node.sdo[0x6060].raw = int(cia402.OpMode.CYCLIC_SYNC_TORQUE)
        for node in nodes:
            node.nmt.state = "OPERATIONAL"
        time.sleep(0.05)

        def cycle(words, torques) -> dict[int, tuple[int, int]]:
            got.clear()
            all_in.clear()
            net.sync.transmit()
            if not all_in.wait(1.0):
                raise RuntimeError(f"canopen master: TPDO1s missing, got {sorted(got)}")
            sample = dict(got)
            for node, w, t in zip(nodes, words, torques, strict=True):
                rpdo = node.rpdo[1]
                rpdo["Controlword"].raw = w
                rpdo["Target torque"].raw = t
                rpdo.transmit()
            return sample

        # CiA 402 walk to OPERATION ENABLED, one SYNC per step (as the daemon's bring-up does).
        words = [0] * len(nodes)
        sample = cycle(words, [0] * len(nodes))
        for _ in range(20):
            states = [cia402.state_from_statusword(sample[n][0]) for n in NODE_IDS]
            if all(s is State402.OPERATION_ENABLED for s in states):
                break
            words = [
                cia402.next_controlword(s, State402.OPERATION_ENABLED)
                or int(cia402.Controlword.ENABLE_OPERATION)
                for s in states
            ]
            sample = cycle(words, [0] * len(nodes))
        else:
            raise RuntimeError(f"canopen master: drives not enabled: {states}")

        enable = [int(cia402.Controlword.ENABLE_OPERATION)] * len(nodes)
        unwrap = units.PositionUnwrapper(len(nodes))
        period_ns = round(scenario.period_s * 1e9)
        state = None
        torques = [0] * len(nodes)
        seq = 0
        started = time.monotonic()
        end = started + seconds
        while time.monotonic() < end:
            sample = cycle(enable, torques)
            counts = np.array([sample[n][1] for n in NODE_IDS], dtype=np.int64)
            y = units.counts_to_rad(unwrap.update(counts), cpr)
            if state is None:
                state = ctl.initial_state(p, y)
            state, out = ctl.step(p, state, y)
            torques = out.values("target_torque")
            recorder.write_cycle(out.as_record(seq, scenario.period_s), seq * period_ns)
            seq += 1
        elapsed = time.monotonic() - started
    finally:
        recorder.finish(timeout_s=30.0)
        net.disconnect()
        sim.stop()
    # The RPDO of cycle k goes out with the SYNC of cycle k+1 here (canopen's loop shape),
    # one cycle later than the daemon's; the throughput is what is compared.
    return {"cycles": seq, "seconds": elapsed, "cycles_per_s": seq / elapsed}


def syscall_costs_us(channel: str, n: int = 2000) -> dict:
    """What one clock read, one empty recv and one send cost here: in a UML guest every
    syscall (clock_gettime included: no vDSO) traps to the host, which dominates a cycle."""
    import can

    clock = time.perf_counter
    t0 = clock()
    for _ in range(n):
        time.monotonic()
    monotonic_us = (clock() - t0) / n * 1e6
    msg = can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False)
    with can.Bus(interface="socketcan", channel=channel, can_filters=_ids_filter(0x7FE)) as bus:
        t0 = clock()
        for _ in range(n):
            bus.recv(0.0)
        recv_us = (clock() - t0) / n * 1e6
        t0 = clock()
        for _ in range(n):
            bus.send(msg)
        send_us = (clock() - t0) / n * 1e6
    return {"monotonic": monotonic_us, "recv_empty": recv_us, "send": send_us}


def _period_jitter_us(stamps_s: list[float], period_s: float) -> dict:
    """|SYNC-to-SYNC interval - period| from kernel receive timestamps, in µs."""
    import numpy as np

    dev = np.abs(np.diff(np.asarray(stamps_s)) - period_s) * 1e6
    return {
        "frames": len(stamps_s),
        "p50": float(np.percentile(dev, 50)),
        "p99": float(np.percentile(dev, 99)),
        "max": float(dev.max()),
        "mean_period_us": float(np.mean(np.diff(stamps_s)) * 1e6),
    }


def sync_jitter(channel: str, seconds: float, period_s: float = 0.001) -> dict:
    """The SYNC's period jitter from the frames' kernel timestamps (SO_TIMESTAMPNS on a second
    socket): sent by a BCM task (`rawcan.KernelSync`, cycle.sync kernel) and by a Python loop on
    clock_nanosleep (cycle.sync python, as the daemon's CycleClock), then cyclictest at the
    same period for as many wake-ups, one after the other in the same guest."""
    import can

    from dedc_hil.fieldbus import cia402
    from dedc_hil.fieldbus.rawcan import KernelSync
    from dedc_hil.runtime import rt

    sync = can.Message(arbitration_id=cia402.SYNC_ID, data=b"", is_extended_id=False)
    n = int(seconds / period_s)
    flt = _ids_filter(cia402.SYNC_ID)
    result = {"period_us": period_s * 1e6}
    with (
        can.Bus(interface="socketcan", channel=channel, can_filters=flt) as mon,
        can.Bus(interface="socketcan", channel=channel, can_filters=_ids_filter(0x7FE)) as tx,
    ):
        task = KernelSync(tx, sync, period_s, count=n)
        stamps = []
        while len(stamps) < n:
            msg = mon.recv(1.0)
            if msg is None:
                break
            stamps.append(msg.timestamp)
        task.stop()
        result["kernel"] = _period_jitter_us(stamps, period_s)
        stamps = []
        period_ns = round(period_s * 1e9)
        start_ns = rt.monotonic_ns() + period_ns
        for k in range(n):
            rt.sleep_until_ns(start_ns + k * period_ns)
            tx.send(sync)
            while (msg := mon.recv(0.0)) is not None:
                stamps.append(msg.timestamp)
        while (msg := mon.recv(0.1)) is not None:
            stamps.append(msg.timestamp)
        result["python"] = _period_jitter_us(stamps, period_s)
    from demo import cyclictest

    result["cyclictest"] = cyclictest(round(period_s * 1e6), n)
    return result


def syscalls_per_cycle(channel: str) -> dict:
    """tools/bench/syscalls.py (strace -f -c) for lockstep, realtime, realtime + kernel SYNC."""
    import shutil

    import syscalls

    if shutil.which("strace") is None:
        return {"error": "strace not installed (apt-get install strace)"}
    out = {}
    for name, mode, seconds, kernel in (
        ("lockstep", "lockstep", 0.5, False),
        ("realtime", "realtime", 2.0, False),
        ("realtime_kernel_sync", "realtime", 2.0, True),
    ):
        try:
            out[name] = syscalls.measure(mode, seconds, channel, ROOT, kernel)
        except Exception as exc:  # one failing count must not hide the others
            out[name] = {"error": f"{type(exc).__name__}: {exc}"[:600]}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("role", nargs="?", default="bench", choices=("bench", "responder"))
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--channel", default="vcan0")
    args = parser.parse_args(argv)
    if args.role == "responder":
        return responder(args.channel, args.seconds)
    logging.basicConfig(level=logging.ERROR, stream=sys.stderr)
    result: dict = {"cpus": os.cpu_count(), "channel": args.channel, "seconds": args.seconds}
    with tempfile.TemporaryDirectory(prefix="dedc-bench-vcan-") as tmp_name:
        tmp = Path(tmp_name)
        for name, fn in (
            ("syscall_us", lambda: syscall_costs_us(args.channel)),
            ("bare", lambda: run_bare(args.channel, args.seconds)),
            ("daemon", lambda: run_daemon(args.channel, args.seconds, tmp)),
            ("canopen", lambda: run_canopen(args.channel, args.seconds, tmp)),
            ("sync_jitter", lambda: sync_jitter(args.channel, args.seconds)),
            ("syscalls", lambda: syscalls_per_cycle(args.channel)),
        ):
            try:
                result[name] = fn()
            except Exception as exc:  # one failing master must not hide the others' figures
                result[name] = {"error": f"{type(exc).__name__}: {exc}"}
            print(f"{name}: {result[name]}", file=sys.stderr, flush=True)
    print(MARK + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
