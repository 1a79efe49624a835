"""`dedc-hil demo`: the emulator and the daemon in one process, on python-can's `virtual` bus
by default, running the paper's Fig. 9 (right) experiment in lockstep, with a summary.

The embedded default is `fig9c_consensus_de` (config/scenarios/fig9c_consensus_de.yaml, kept
equal to it by a test) plus the units of the emulated drives, because a bus carries encoder
counts and per-mille currents, not floats:

- encoder 2^20 = 1048576 increments per revolution (0x608F; a 20-bit encoder): positions
  are quantised to 2 pi / 2^20 = 6.0e-6 rad, and velocity comes from their difference;
- rated current 2.0 A (0x6075 = 2000 mA): target torque in 0.1 % of it, 2 mA steps.

A scenario without a `drive` section gets these same units (`DEMO_DRIVE_UNITS`).
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import can
import numpy as np
import yaml

from dedc_hil.analysis.metrics import ControlMetrics
from dedc_hil.config import DriveUnits, Scenario, from_mapping, load_scenario
from dedc_hil.fieldbus.bus import BusOpenError
from dedc_hil.fieldbus.profile import resolve_units
from dedc_hil.fieldbus.virtual import InlineVirtualBus, QuickVirtualBus
from dedc_hil.recorder.reader import read_log
from dedc_hil.runtime.daemon import Daemon
from dedc_hil.runtime.daemon_config import DaemonConfig, load_config, with_overrides
from dedc_hil.runtime.report import Report
from dedc_hil.runtime.runplan import prepare

log = logging.getLogger("dedc_hil.demo")

DEMO_DRIVE_UNITS = DriveUnits(encoder_counts_per_rev=1 << 20, rated_current_A=2.0)
DEMO_CHANNEL = "dedc-hil-demo"

# fig9c_consensus_de, verbatim in its values (tests/integration/test_daemon_demo.py checks).
EMBEDDED_FIG9C = """
name: fig9c_consensus_de
description: >
  PD, consensus and a DE per link: the DE shapes every link into the Table I model and cancels
  the load steps, so the three links track the move together and return to it.
period_s: 0.001
duration_s: 5.0
plant:
  links:
    - {K: 0.0159, J: 0.0005, B: 0.001}
    - {K: 0.0259, J: 0.0004, B: 0.001}
    - {K: 0.0459, J: 0.0003, B: 0.001}
controller:
  desired_model: {K: 0.0259, J: 0.0005, B: 0.001}
  current_limit_A: 1000.0
  pd: {kp: 7.722, kd: 0.7336}
  open_loop: null
  consensus: {graph: complete, kp: 400.0, kv: 10.0}
  de:
    compensate: true
    C: {num: [144.0, 306.0, 36.0], den: [1.0, 150.0, 0.0]}
trajectory: {kind: min_jerk, q0_rad: 0.0, q1_rad: 1.0, t0_s: 0.0, t1_s: 1.0}
disturbances:
  - {signal: d_in, kind: step, t_s: 1.5, value: [0.02, 0.09, 0.04]}
drive: null
"""


def embedded_scenario() -> Scenario:
    return from_mapping(Scenario, yaml.safe_load(EMBEDDED_FIG9C))


def demo_scenario(path: str | Path | None) -> tuple[Scenario, str]:
    """The scenario to run and its name for messages; drive units added where missing."""
    if path is None:
        scenario, where = embedded_scenario(), "embedded fig9c_consensus_de"
    else:
        scenario, where = load_scenario(path), str(path)
    if scenario.drive is None:
        scenario = dataclasses.replace(scenario, drive=DEMO_DRIVE_UNITS)
    return scenario, where


def demo_config(
    mode: str,
    interface: str,
    channel: str,
    eds: str | Path | None = None,
    base: DaemonConfig | None = None,
) -> DaemonConfig:
    """The daemon's settings for one process holding both ends of the bus.

    In realtime the emulator's thread and the daemon's share one GIL, so a TPDO is often late
    by a scheduling quantum: the demo allows most of the period for it and holds a value for
    up to 0.25 s before calling a drive lost (a service on a real bus keeps the defaults).
    For the same reason the emulated drives' heartbeat consumer (0x1016) waits as long as
    their SYNC watchdog, 0.5 s, instead of 3 heartbeat periods: on the virtual bus the
    master's heartbeat is a Python thread, and a stall of the shared interpreter under load
    (200 ms seen) is no dead master here, where master and drives live and die together.
    """
    if base is None:  # each node's EDS its profile's (drive.eds for cst_default), or ``eds``
        cfg = load_config(None)
        eds = None if eds is None else str(eds)
        cfg = dataclasses.replace(cfg, drives=dataclasses.replace(cfg.drives, eds=eds))
    else:
        cfg = base
    overrides = {
        "cycle.mode": mode,
        "bus.interface": interface,
        "bus.channel": channel,
        "master.consumer_time_ms": 500,
    }
    if mode == "realtime":
        overrides["cycle.tpdo_deadline_fraction"] = 0.9
    return with_overrides(cfg, **overrides)


def open_bus(interface: str, channel: str, *, inline: bool = False, **kwargs) -> can.BusABC:
    """`can.Bus`, but `QuickVirtualBus` for the virtual interface (the demo's default), and
    for the emulator there (``inline``) an endpoint that answers in the sender's thread."""
    if interface == "virtual":
        cls = InlineVirtualBus if inline else QuickVirtualBus
        return cls(channel=channel, **kwargs)
    return can.Bus(interface=interface, channel=channel, **kwargs)


def run_demo(
    scenario_path: str | Path | None,
    out: str | Path,
    mode: str = "lockstep",
    interface: str = "virtual",
    channel: str = DEMO_CHANNEL,
    duration_s: float | None = None,
    live=None,  # a started recorder.live.LiveView, or None
    base_config: DaemonConfig | None = None,  # daemon settings instead of the schema's defaults
) -> tuple[Report, str]:
    """Run the demo; returns the daemon's report and the printed summary."""
    from sim_device.config import default_config
    from sim_device.emulator import Emulator

    scenario, where = demo_scenario(scenario_path)
    cfg = demo_config(mode, interface, channel, base=base_config)
    if mode == "realtime":
        max_missed = max(3, int(round(0.25 / scenario.period_s)))
        cfg = with_overrides(cfg, **{"cycle.max_missed_tpdo": max_missed})
    plan = prepare(cfg, scenario=scenario, out=out, duration_s=duration_s)
    plan = dataclasses.replace(plan, scenario_where=where)
    sim_cfg = dataclasses.replace(
        default_config(),
        eds=cfg.drives.eds,  # None: each link's profile's, as the daemon's
        node_ids=cfg.drives.node_ids,
        interface=interface,
        channel=channel,
        mode=mode,
    )
    try:
        emulator_bus = open_bus(interface, channel, inline=True)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        why = f"cannot open CAN interface {interface} channel {channel}: {exc}"
        raise BusOpenError(why) from None
    try:
        with Emulator(sim_cfg, scenario, emulator_bus, mode=mode):
            report = Daemon(
                plan,
                install_signals=True,
                bus_opener=open_bus,
                metadata_extra={"demo": "emulator in process"},
                live=live,
            ).run()
    finally:
        emulator_bus.shutdown()
    return report, summary(report, plan.scenario, mode, interface, channel)


def summary(report: Report, scenario: Scenario, mode: str, interface: str, channel: str) -> str:
    """What the demo did, from its log: tracking, agreement, estimates, timing."""
    lines = [
        f"demo: {scenario.name} on {interface} {channel}, {mode}, "
        f"exit {int(report.exit_code)} ({report.lifecycle[-1] if report.lifecycle else '?'})",
    ]
    if report.fault:
        lines.append(f"  fault: {report.fault}")
    paths = report.log_paths
    lines.append(f"  log: {', '.join(paths) if paths else '(none)'}")
    if not paths:
        return "\n".join(lines)
    data = read_log(paths)
    c = data.cycles
    n = len(c.seq)
    rate = report.cycles / report.cycling_s if report.cycling_s > 0 else 0.0
    lines.append(
        f"  cycles: {n} (/cycle records), seq {int(c.seq[0]) if n else '-'}.."
        f"{int(c.seq[-1]) if n else '-'}, {rate:.0f} cycles/s while cycling"
    )
    if n:
        m = ControlMetrics.of(c)
        lines.append("  tracking error q_ref - q per link (rad):")
        lines.append("    rms " + "  ".join(f"{v:.3e}" for v in m.tracking.rms))
        lines.append("    max " + "  ".join(f"{v:.3e}" for v in m.tracking.max_abs))
        d = m.disagreement
        lines.append(
            f"  max disagreement max_ij |q_i - q_j|: {d.worst_rad:.3e} rad at "
            f"t = {d.worst_t_s:.3f} s"
        )
        lines.append("  final D_hat per link (A): " + "  ".join(f"{v:+.5f}" for v in m.d_hat_final))
    d = resolve_units(scenario.drive_units()[0], "demo")  # the drives share one profile
    step_rad = 2 * np.pi / d.counts_per_link_rev
    lines.append(
        f"  the bus quantises: positions to {d.counts_per_link_rev:.0f} increments/rev "
        f"({step_rad:.2e} rad), currents to 0.1 % of {d.full_scale_A} A "
        f"({d.full_scale_A:.4g} mA steps); velocity is a difference of positions"
    )
    if mode == "realtime":
        late, ex = report.late_us, report.exec_us
        lines.append(
            f"  realtime: late p50 {late.get('p50', 0):.0f} us, p99 {late.get('p99', 0):.0f} us, "
            f"max {late.get('max', 0):.0f} us; exec p50 {ex.get('p50', 0):.0f} us, "
            f"p99 {ex.get('p99', 0):.0f} us; overruns {report.overruns} cycles in "
            f"{report.overrun_events} events; TPDOs held {report.missed_tpdo}"
        )
    if report.recorder_dropped:
        lines.append(f"  recorder dropped {report.recorder_dropped} records")
    return "\n".join(lines)
