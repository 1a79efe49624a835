#!/usr/bin/env python3
"""Soak test: dedc-sim and `dedc-hil run` as two processes on a SocketCAN channel for a long
time, first in lockstep, then in realtime; not part of CI (RELIABILITY.md has the commands).

    tools/soak.py --lockstep-s 3600 --realtime-s 600 [--channel vcan0] [--out DIR]
    ../shared/vcan-vm/run "VCANVM_TIMEOUT=... .venv/bin/python tools/soak.py ..."  (no AF_CAN)
    tools/soak.py --lockstep-s 0 --realtime-s 600 --realtime-bus virtual  (1 kHz in one process)

What it measures, per phase:
- RSS of both processes (VmRSS from /proc, every --sample-s): first and last quarter, slope
  per hour of a least-squares line through the samples after the first minute (warm-up);
- the log: cycles, seq gaps (lockstep: none allowed), held TPDOs, overruns (realtime), files
  written by rotation (record.rotate_s = --rotate-s) and that each one is complete;
- the DE's internal states: the core is stepped again over the logged measurements (as
  `dedc-hil replay` does) and the largest |state| of the first and the last tenth of the run
  are compared (the marginally stable G* copies of DESIGN.md would ramp);
- exit codes (0 expected: each phase ends by SIGTERM after its wall time).

Prints a markdown table and writes DIR/soak.json. Exit 0 when every check passed.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from dedc_hil.analysis.inspect import logged_scenario  # noqa: E402
from dedc_hil.analysis.replay import Replayer  # noqa: E402
from dedc_hil.recorder.reader import iter_cycles, read_log  # noqa: E402

TRANSIENT_S = 2.0  # the move (0-1 s) and the load step (1.5 s) of hil_fig9c
WARMUP_S = 60.0  # RSS of the first minute (imports, first chunks, queues filling) left out


def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def write_configs(out: Path, mode: str, scenario: Path, args) -> tuple[Path, Path]:
    sim = yaml.safe_load((REPO / "config" / "sim.yaml").read_text())
    sim["eds"] = str(REPO / "config" / "drive.eds")
    # The guest stalls now and then: tolerate long waits instead of faulting on them.
    sim["watchdog"]["sync_timeout_s"] = 5.0 if mode == "lockstep" else 1.0
    sim_path = out / f"sim-{mode}.yaml"
    sim_path.write_text(yaml.safe_dump(sim))
    d = yaml.safe_load((REPO / "config" / "dedc-hil.yaml").read_text())
    d["drives"]["eds"] = str(REPO / "config" / "drive.eds")
    d["record"]["folder"] = str(out)
    d["record"]["rotate_s"] = args.rotate_s
    d["cycle"]["lockstep_timeout_s"] = 3.0
    d["cycle"]["max_missed_tpdo"] = 3 if mode == "lockstep" else 50
    d["cycle"]["tpdo_deadline_fraction"] = 0.9
    for item in args.set:
        dotted, _, value = item.partition("=")
        section, _, key = dotted.partition(".")
        if not key or section not in d:
            raise SystemExit(f"soak: --set {item}: want SECTION.KEY=VALUE of config/dedc-hil.yaml")
        d[section][key] = yaml.safe_load(value)
    d_path = out / f"daemon-{mode}.yaml"
    d_path.write_text(yaml.safe_dump(d))
    return sim_path, d_path


def run_phase(mode: str, seconds: float, scenario: Path, out: Path, args) -> dict:
    """One phase: the daemon runs until SIGTERM (``--duration 0``), sent after ``seconds`` of
    wall time, so the phase lasts as long as asked whatever pace the machine keeps."""
    sim_cfg, d_cfg = write_configs(out, mode, scenario, args)
    log_stem = out / f"soak-{mode}.mcap"
    sim_err = open(out / f"sim-{mode}.log", "wb")  # noqa: SIM115
    d_err = open(out / f"daemon-{mode}.log", "wb")  # noqa: SIM115
    in_process = mode == "realtime" and args.realtime_bus == "virtual"
    sim = None
    if not in_process:
        sim = subprocess.Popen(
            [sys.executable, "-m", "sim_device", "--config", str(sim_cfg)]
            + ["--scenario", str(scenario), "--mode", mode]
            + ["--interface", args.interface, "--channel", args.channel],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=sim_err,
        )
        time.sleep(3.0)  # boot-up; the daemon listens first anyway
        cmd = [sys.executable, "-m", "dedc_hil.cli", "run", "--config", str(d_cfg)]
        cmd += ["--interface", args.interface, "--channel", args.channel]
    else:
        # Emulator and daemon in one process on python-can's virtual bus (`dedc-hil demo`
        # with this phase's daemon settings): 1 kHz on a host without AF_CAN.
        cmd = [sys.executable, str(Path(__file__).resolve()), "--child-demo", str(d_cfg)]
    cmd += ["--scenario", str(scenario), "--mode", mode, "--duration", "0"]
    cmd += ["--out", str(log_stem)]
    t0 = time.monotonic()
    daemon = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=d_err)
    samples = []  # (t_s, daemon RSS KiB, sim RSS KiB)
    next_report = t0 + 300.0
    while daemon.poll() is None and time.monotonic() < t0 + seconds:
        samples.append(
            (time.monotonic() - t0, rss_kib(daemon.pid), rss_kib(sim.pid) if sim else None)
        )
        if time.monotonic() >= next_report:
            print(f"soak: {mode} {time.monotonic() - t0:.0f} of {seconds:.0f} s", flush=True)
            next_report += 300.0
        time.sleep(min(args.sample_s, max(0.0, t0 + seconds - time.monotonic())))
    if daemon.poll() is None:
        daemon.send_signal(signal.SIGTERM)
    try:
        rc = daemon.wait(60)
    except subprocess.TimeoutExpired:
        daemon.kill()
        rc = daemon.wait()
    wall = time.monotonic() - t0
    sim_rc = None
    if sim is not None:
        sim.terminate()
        sim_rc = sim.wait(30)
    sim_err.close()
    d_err.close()
    files = sorted(out.glob(f"soak-{mode}_*.mcap"))
    return {
        "mode": mode if not in_process else f"{mode} (in-process, virtual bus)",
        "lockstep": mode == "lockstep",
        "wall_s": round(wall, 1),
        "exit": rc,
        "sim_exit": sim_rc,
        "rss": rss_figures([s for s in samples if s[1] is not None]),
        "log": log_figures(files, mode),
        "de": de_figures(files),
        "summary": last_line(out / f"daemon-{mode}.log", "dedc-hil run:")
        or last_line(out / f"daemon-{mode}.log", "demo:"),
    }


def child_demo(argv: list[str]) -> int:
    """``--child-demo CONFIG --scenario S --mode M --duration D --out F``: run_demo with the
    daemon settings of CONFIG (rotation, checks) instead of the schema's defaults."""
    from dedc_hil.runtime.daemon_config import load_config
    from dedc_hil.runtime.demo import run_demo

    ap = argparse.ArgumentParser()
    ap.add_argument("--child-demo")
    for opt in ("--scenario", "--mode", "--out"):
        ap.add_argument(opt)
    ap.add_argument("--duration", type=float)
    a = ap.parse_args(argv)
    report, text = run_demo(
        a.scenario, a.out, mode=a.mode, duration_s=a.duration, base_config=load_config(a.child_demo)
    )
    print(text, file=sys.stderr)
    return int(report.exit_code)


def last_line(path: Path, prefix: str) -> str:
    lines = [ln for ln in path.read_text(errors="replace").splitlines() if prefix in ln]
    return lines[-1].split("; log ")[0] if lines else ""


def rss_figures(samples) -> dict:
    """Medians of the first and last quarter after the warm-up, and the slope after it."""
    if len(samples) < 8:
        return {"samples": len(samples)}
    t = np.array([s[0] for s in samples])
    late = t > min(WARMUP_S, t[-1] / 4)
    out = {"samples": len(samples), "warmup_s": round(float(min(WARMUP_S, t[-1] / 4)), 1)}
    for j, who in ((1, "daemon"), (2, "sim")):
        if all(s[j] is None for s in samples):
            continue  # in-process: the emulator is the daemon's process
        r = np.array([s[j] or 0 for s in samples], dtype=float)[late] / 1024.0  # MiB
        q = max(1, len(r) // 4)
        slope = np.polyfit(t[late], r, 1)[0] * 3600.0
        out[who] = {
            "first_quarter_mib": round(float(np.median(r[:q])), 1),
            "last_quarter_mib": round(float(np.median(r[-q:])), 1),
            "max_mib": round(float(r.max()), 1),
            "slope_mib_per_h": round(float(slope), 2),
        }
    return out


def log_figures(files: list[Path], mode: str) -> dict:
    status: list = []
    n = gaps = held = 0
    last = None
    for part in iter_cycles(files, fields=("seq", "missed"), status=status):
        seq = part.seq
        n += len(seq)
        if last is not None and len(seq):
            gaps += int(seq[0] - last - 1)
        if len(seq):
            gaps += int(np.sum(np.diff(seq) - 1))
            last = int(seq[-1])
        if part.missed is not None:
            held += int(part.missed.any(axis=1).sum())
    statuses = status
    return {
        "cycles": n,
        "seq_gaps": gaps,
        "cycles_with_held_tpdo": held,
        "files": len(files),
        "files_complete": sum(1 for f in statuses if getattr(f, "complete", False)),
    }


def read_metadata(path: Path) -> dict[str, str]:
    return read_log(path).metadata


def de_figures(files: list[Path]) -> dict:
    """Largest |DE state| in the first and the last tenth after the transient, from the core
    stepped again over the logged measurements."""
    scenario = logged_scenario(read_metadata(files[0]))
    if scenario.controller.de is None:
        return {}
    replayer = None
    rows = []
    for part in iter_cycles(files, fields=("seq", "q")):
        if replayer is None:
            replayer = Replayer(scenario, part.n_links)
        for k, y in zip(part.seq, part.q, strict=True):
            replayer.step(int(k), y)  # as the daemon did, skipped cycles caught up
            de = replayer.state.de
            rows.append(
                (
                    float(np.max(np.abs(de.model_q))),
                    float(np.max(np.abs(de.model_dq))),
                    float(np.max(np.abs(de.c_x))),
                )
            )
    # The move and the load step (the scenario's first 2 s) legitimately change the states;
    # after them a bounded DE holds still. Compare the first and the last tenth of the rest.
    a = np.array(rows)[int(round(TRANSIENT_S / scenario.period_s)) :]
    if len(a) < 20:
        return {}
    tenth = max(1, len(a) // 10)
    names = ("model_q", "model_dq", "c_x")
    return {
        name: {
            "first_tenth_max": float(a[:tenth, i].max()),
            "last_tenth_max": float(a[-tenth:, i].max()),
        }
        for i, name in enumerate(names)
    }


def verdict(phase: dict) -> list[str]:
    problems = []
    if phase["exit"] != 0:
        problems.append(f"daemon exit {phase['exit']}")
    log = phase["log"]
    if phase["lockstep"] and log["seq_gaps"]:
        problems.append(f"{log['seq_gaps']} cycles lost in lockstep")
    if log["files"] < 2:
        problems.append("no rotation")
    elif log["files_complete"] < log["files"] - 1:
        problems.append("rotated files not complete")
    for who in ("daemon", "sim"):
        r = phase["rss"].get(who)
        if r and r["last_quarter_mib"] > r["first_quarter_mib"] * 1.1 + 5:
            problems.append(f"{who} RSS grew {r['first_quarter_mib']} -> {r['last_quarter_mib']}")
    for name, v in phase["de"].items():
        if v["last_tenth_max"] > 2 * v["first_tenth_max"] + 1e-9:
            problems.append(f"DE state {name} grew {v['first_tenth_max']} -> {v['last_tenth_max']}")
    return problems


def table(phases: list[dict]) -> str:
    rows = ["| figure | " + " | ".join(p["mode"] for p in phases) + " |"]
    rows.append("|---|" + "---|" * len(phases))

    def row(name, get):
        rows.append(f"| {name} | " + " | ".join(str(get(p)) for p in phases) + " |")

    row("wall time (s)", lambda p: p["wall_s"])
    row("exit code", lambda p: p["exit"])
    row("cycles logged", lambda p: p["log"]["cycles"])
    row("seq gaps (cycles lost or skipped)", lambda p: p["log"]["seq_gaps"])
    row("cycles with a held TPDO", lambda p: p["log"]["cycles_with_held_tpdo"])
    row(
        "files (rotation) / complete",
        lambda p: f"{p['log']['files']} / {p['log']['files_complete']}",
    )
    for who in ("daemon", "sim"):
        row(
            f"{who} RSS first -> last quarter (MiB)",
            lambda p, w=who: (
                f"{p['rss'][w]['first_quarter_mib']} -> {p['rss'][w]['last_quarter_mib']}"
                if w in p["rss"]
                else "-"
            ),
        )
        row(
            f"{who} RSS slope after warm-up (MiB/h)",
            lambda p, w=who: p["rss"][w]["slope_mib_per_h"] if w in p["rss"] else "-",
        )
    for name in ("model_q", "model_dq", "c_x"):
        row(
            f"DE |{name}| max, first -> last tenth",
            lambda p, n=name: (
                f"{p['de'][n]['first_tenth_max']:.4g} -> {p['de'][n]['last_tenth_max']:.4g}"
                if n in p["de"]
                else "-"
            ),
        )
    row("daemon summary", lambda p: p["summary"].replace("|", "/"))
    row("verdict", lambda p: "; ".join(verdict(p)) or "ok")
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lockstep-s", type=float, default=3600.0, help="wall seconds in lockstep")
    ap.add_argument("--realtime-s", type=float, default=600.0, help="seconds in realtime")
    ap.add_argument("--scenario", default=str(REPO / "config/scenarios/hil_fig9c.yaml"))
    ap.add_argument(
        "--realtime-scenario",
        help="scenario of the realtime phase (default: --scenario; hil_rt_100hz.yaml for a "
        "machine that cannot keep 1 kHz)",
    )
    ap.add_argument("--interface", default="socketcan")
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--out", default="out/soak")
    ap.add_argument("--sample-s", type=float, default=5.0)
    ap.add_argument("--rotate-s", type=float, default=60.0, help="record.rotate_s (log time)")
    ap.add_argument(
        "--realtime-bus",
        choices=("socketcan", "virtual"),
        default="socketcan",
        help="realtime phase: two processes on --channel, or one process on a virtual bus",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="daemon setting over config/dedc-hil.yaml, e.g. faults.max_following_error_rad=null",
    )
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child-demo":
        return child_demo(argv)
    args = ap.parse_args(argv)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    phases = []
    for mode, seconds in (("lockstep", args.lockstep_s), ("realtime", args.realtime_s)):
        if seconds <= 0:
            continue
        source = args.scenario
        if mode == "realtime" and args.realtime_scenario:
            source = args.realtime_scenario
        data = yaml.safe_load(Path(source).read_text())
        data["duration_s"] = max(1.0, seconds)  # the run ends by SIGTERM after `seconds`
        scenario = out / f"scenario-{mode}.yaml"
        scenario.write_text(yaml.safe_dump(data, sort_keys=False))
        print(f"soak: {mode} for {seconds:.0f} s ...", flush=True)
        phases.append(run_phase(mode, seconds, scenario, out, args))
    text = table(phases)
    print(text)
    (out / "soak.json").write_text(json.dumps(phases, indent=2))
    (out / "soak.md").write_text(text + "\n")
    return 0 if not any(verdict(p) for p in phases) else 1


if __name__ == "__main__":
    os.environ.setdefault("MPLBACKEND", "Agg")
    sys.exit(main())
