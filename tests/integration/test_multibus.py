"""Several buses in one cycle, in one process: two emulators on two python-can `virtual`
channels (one per bus, each with its links of the scenario) and one daemon over both."""

from __future__ import annotations

import dataclasses
import threading
import time
from types import SimpleNamespace

import can
import numpy as np
import pytest

from dedc_hil import simulate
from dedc_hil.analysis.inspect import inspect_log
from dedc_hil.analysis.replay import replay_log
from dedc_hil.config import ConfigError, ExitCode
from dedc_hil.recorder.reader import read_log, read_truth
from dedc_hil.runtime.commands import _run_summary
from dedc_hil.runtime.daemon import Daemon
from dedc_hil.runtime.daemon_config import config_from_mapping, with_overrides
from dedc_hil.runtime.runplan import check_setup, prepare
from dedc_hil.runtime.safestop import powered
from dedc_hil.runtime.sdnotify import Notifier
from sim_device.__main__ import _truth_sink
from sim_device.config import FaultSpec, build_scenario, default_config, link_subset
from sim_device.emulator import Emulator
from tests.integration.test_daemon_support import (
    PATIENT_MASTER,
    REPO,
    event_texts,
    fresh_channel,
    hil_scenario,
    run_hil,
    wait_for,
)

SIX = REPO / "config" / "scenarios" / "hil_6arms_2buses.yaml"


def _two_bus_cfg(channels, bus=None, **overrides):
    cfg = config_from_mapping(
        {
            "buses": [
                {"interface": "virtual", "channel": ch, "node_ids": [1, 2, 3], **(bus or {})}
                for ch in channels
            ],
            "cycle": {"mode": "lockstep"},
        },
        REPO / "config",
    )
    return with_overrides(cfg, **{**PATIENT_MASTER, **overrides})


def _run(tmp_path, scenario, during=None, bus=None, faults=((), ()), truth=False, **overrides):
    """``bus``: keys of every bus entry; ``overrides``: dotted keys of the rest; ``faults``:
    each emulator's fault plan; ``truth``: each emulator records its truth_N.mcap as dedc-sim
    does (``--links``: the `links` metadata)."""
    channels = [fresh_channel(), fresh_channel()]
    cfg = _two_bus_cfg(channels, bus, **overrides)
    plan = prepare(cfg, scenario=scenario, out=tmp_path / "r.mcap")
    raw = [can.Bus(interface="virtual", channel=ch) for ch in channels]
    base = default_config()
    emus = []
    for i, (ch, bus) in enumerate(zip(channels, raw, strict=True)):
        emu_cfg = dataclasses.replace(
            base,
            interface="virtual",
            channel=ch,
            mode="lockstep",
            faults=dataclasses.replace(base.faults, plan=tuple(faults[i])),
            truth=dataclasses.replace(
                base.truth, enabled=truth, path=str(tmp_path / f"truth_{i}.mcap")
            ),
        )
        links = f"{1 + 3 * i}-{3 + 3 * i}"
        part = link_subset(scenario, 1 + 3 * i, 3 + 3 * i)
        sink = _truth_sink(emu_cfg, part, SimpleNamespace(links=links))
        emus.append(Emulator(emu_cfg, part, bus, mode="lockstep", truth=sink))
    try:
        for e in emus:
            e.start()
        d = Daemon(plan, notifier=Notifier(None), install_signals=False)
        helper = None
        if during is not None:
            helper = threading.Thread(target=during, args=(d,), daemon=True)
            helper.start()
        report = d.run()
        if helper is not None:
            helper.join(5.0)
    finally:
        for e in emus:
            e.stop()
        for b in raw:
            b.shutdown()
    return report, read_log(report.log_paths), d


def test_six_links_on_two_buses_are_bit_identical_to_simulate(tmp_path):
    scenario = hil_scenario(duration_s=1.6, path=SIX)  # past the load step at 1.5 s
    report, log, _ = _run(tmp_path, scenario)
    assert report.exit_code == ExitCode.OK, report.fault
    c = log.cycles
    assert np.array_equal(c.seq, np.arange(scenario.n_cycles))
    assert c.u.shape == (scenario.n_cycles, 6)
    assert c.missed is None
    expected = simulate.run(scenario, keep_trace=True).cycle["u"][: scenario.n_cycles]
    assert np.array_equal(c.u, expected)
    # Both buses' drives, named with their bus (node ids repeat).
    assert sorted(report.final_statuswords) == sorted(
        f"{ch}:{n}" for ch in {k.split(":")[0] for k in report.final_statuswords} for n in (1, 2, 3)
    )
    assert len(report.final_statuswords) == 6


def test_inspect_merges_the_two_emulators_truth_logs_into_simulates_truth(tmp_path):
    scenario = hil_scenario(duration_s=1.6, path=SIX)
    report, log, _ = _run(tmp_path, scenario, truth=True)
    assert report.exit_code == ExitCode.OK, report.fault
    a, b = tmp_path / "truth_0.mcap", tmp_path / "truth_1.mcap"
    expected = simulate.run(scenario, keep_trace=True).truth
    n = scenario.n_cycles  # the emulators go on through the safe stop's cycles after these
    for paths in ([a, b], [b, a]):  # merged by the links each emulator's metadata names
        merged = read_truth(*paths)
        assert merged.q.shape[1] == 6 and len(merged) > n
        assert np.array_equal(merged.seq, np.arange(len(merged)))
        for name in ("q", "dq", "i", "d_in", "d_out"):
            assert np.array_equal(getattr(merged, name)[:n], expected[name]), name
    # inspect reads the same merge: every sample of both logs, the links from their metadata.
    section = inspect_log(report.log_paths, truth_paths=[b, a])["truth"]
    assert section["count"] == len(merged) and section["n_links"] == 6
    assert section["unmatched"] == 0
    assert [s["links"] for s in section["sources"]] == [[4, 5, 6], [1, 2, 3]]
    assert {s["links_from"] for s in section["sources"]} == {"metadata"}
    assert section["q_final_rad"] == merged.q[-1].tolist()


def test_a_bus_down_stops_the_whole_machine_and_names_the_bus(tmp_path):
    scenario = hil_scenario(duration_s=3.0, path=SIX)

    def inject(d):
        assert wait_for(lambda: d.report.cycles > 300)
        d.units[1].bus.mark_bus_off("test: interface removed")

    report, log, d = _run(tmp_path, scenario, during=inject, bus={"recover_timeout_s": 0})
    ch = d.units[1].cfg.bus.channel
    assert report.exit_code == ExitCode.FAULT
    assert report.fault == f"bus {ch}: CAN bus off (test: interface removed)"
    texts = event_texts(log)
    off = [t for t in texts if t.startswith(f"bus {ch}: CAN bus off")]
    assert off == [
        f"bus {ch}: CAN bus off (test: interface removed): drives are without commands; "
        "reopening with backoff"
    ]
    # The other bus's drives ramp from the last command of all six to 0, then shut down.
    ramp = [t for t in texts if t.startswith("stop: ramping currents")]
    assert len(ramp) == 1 and ramp[0].count(",") == 5
    assert texts.index(off[0]) < texts.index(ramp[0])
    assert "stop: ramp done, currents commanded 0" in texts
    first = d.units[0].cfg.bus.channel
    assert all(report.final_statuswords[f"{first}:{n}"] is not None for n in (1, 2, 3))
    assert all(report.final_statuswords.get(f"{ch}:{n}") is None for n in (1, 2, 3))
    # The counters per bus, and their sum as the report's `bus`.
    per_bus = report.bus_by_channel
    assert list(per_bus) == [first, ch]
    assert (per_bus[ch]["bus_off"], per_bus[first]["bus_off"]) == (1, 0)
    assert per_bus[first]["rx_frames"] > 0 and per_bus[ch]["rx_frames"] > 0
    assert report.bus == {k: per_bus[first][k] + per_bus[ch][k] for k in per_bus[ch]}
    summary = _run_summary(report, SimpleNamespace(scenario=scenario, cfg=d.cfg))
    assert f"; bus {ch}: rx_frames " in summary and ", bus_off 1" in summary


def test_a_bus_down_as_the_stop_begins_is_a_fault_naming_the_bus(tmp_path):
    """Bus 2 goes down in the cycle a stop is requested, so the loop never sees it down: the
    stop ramps and shuts down bus 1's drives, says bus 2's are left to their own watchdogs,
    and the run is a FAULT naming bus 2 (before, from a review of the stop on 2026-12-24:
    'finished', exit 0, bus 2's drives never stopped, since the stop said the bus was down
    only when every bus was)."""
    scenario = hil_scenario(duration_s=3.0, path=SIX)

    def down_and_stop(d):
        io, bus = d.units[1].io, d.units[1].bus
        command, calls = io._command, []

        def then_down(words, torques):
            sent = command(words, torques)
            calls.append(sent)
            if len(calls) == 200:
                bus.mark_bus_off("test: interface removed")
                d.request_stop("test: stop requested")
            return sent

        io._command = then_down

    report, log, d = _run(tmp_path, scenario, during=down_and_stop)
    ch, first = d.units[1].cfg.bus.channel, d.units[0].cfg.bus.channel
    down = (
        f"stop: bus {ch}: the bus is down: the drives' own watchdogs (RPDO, heartbeat) stop them"
    )
    assert report.exit_code == ExitCode.FAULT
    assert report.fault == down
    texts = event_texts(log)
    assert "stopping: test: stop requested" in texts
    assert "stop: shutdown confirmed by every answering drive" in texts
    ended = [report.final_statuswords[f"{first}:{n}"] for n in (1, 2, 3)]
    assert None not in ended and powered(dict(enumerate(ended))) == [], ended
    assert all(report.final_statuswords.get(f"{ch}:{n}") is None for n in (1, 2, 3))


def test_a_bus_down_recovers_and_the_others_are_enabled_again(tmp_path):
    scenario = hil_scenario(duration_s=2.0, path=SIX)

    def inject(d):
        assert wait_for(lambda: d.report.cycles > 300)
        d.units[1].bus.mark_bus_off("test: bus-off")

    report, log, d = _run(tmp_path, scenario, during=inject)
    assert report.exit_code == ExitCode.OK, report.fault
    assert report.bus_recoveries == 1
    ch0, ch1 = (u.cfg.bus.channel for u in d.units)
    texts = event_texts(log)
    assert any(t.startswith(f"bus {ch1}: CAN bus reopened, drives re-enabled") for t in texts)
    assert any(t.startswith(f"bus {ch0}: drives re-enabled") for t in texts)
    assert log.cycles.u.shape[1] == 6


def test_links_map_onto_bus_and_node_and_a_drive_lost_names_its_bus(tmp_path):
    scenario = hil_scenario(duration_s=2.0, path=SIX)
    # Link 5's drive (node 2 on the second bus) falls silent; node 2 of the first bus goes on.
    silent = FaultSpec(kind="silent", nodes=(2,), from_cycle=200)
    report, log, d = _run(tmp_path, scenario, faults=((), (silent,)))
    ch0, ch1 = (u.cfg.bus.channel for u in d.units)
    assert report.exit_code == ExitCode.FAULT
    assert report.fault.startswith(f"bus {ch1}: drive node 2: "), report.fault
    assert report.fault.endswith("drive lost")
    assert report.final_statuswords[f"{ch1}:2"] is None  # lost: not asked
    assert report.final_statuswords[f"{ch0}:2"] is not None
    texts = event_texts(log)
    ramp = [t for t in texts if t.startswith("stop: ramping currents")]
    assert len(ramp) == 1 and ramp[0].count(",") == 5  # all six links ramp


def test_check_refuses_a_bus_over_its_bitrate_naming_it(tmp_path):
    scenario = hil_scenario(path=SIX)
    cfg = config_from_mapping(
        {"buses": [{"channel": "can0", "bitrate": 1_000_000, "node_ids": [1, 2, 3, 4, 5, 6]}]},
        REPO / "config",
    )
    _, result = check_setup(cfg, scenario, "cfg.yaml")
    assert len(result.problems) == 1
    assert result.problems[0].startswith("cfg.yaml: bus socketcan can0: the cyclic frames do not")
    ok = config_from_mapping(
        {
            "buses": [
                {"channel": "can0", "bitrate": 1_000_000, "node_ids": [1, 2, 3]},
                {"channel": "can1", "bitrate": 1_000_000, "node_ids": [1, 2, 3]},
            ]
        },
        REPO / "config",
    )
    _, result = check_setup(ok, scenario, "cfg.yaml")
    assert result.problems == () and [r.load for r in result.per_bus] == [result.load] * 2


@pytest.mark.parametrize(
    ("buses", "line"),
    [
        (
            [{"channel": "a", "node_ids": [1, 2]}, {"channel": "b", "node_ids": [1, 2, 3]}],
            "cfg.yaml: buses: 5 drives [1, 2] + [1, 2, 3] for 6 links of scenario hil_6arms_2buses",
        ),
    ],
)
def test_links_must_match_the_nodes_of_all_buses(buses, line):
    cfg = config_from_mapping({"buses": buses}, REPO / "config")
    with pytest.raises(ConfigError) as err:
        check_setup(cfg, hil_scenario(path=SIX), "cfg.yaml")
    assert str(err.value) == line


def test_a_channel_at_most_once():
    with pytest.raises(ConfigError, match=r"buses\[1\]\.channel: a is also buses\[0\]'s"):
        config_from_mapping({"buses": [{"channel": "a"}, {"channel": "a"}]})


def test_emulator_of_a_link_subset_has_those_links():
    cfg = default_config()
    sub = build_scenario(cfg, SIX, (4, 6))
    whole = hil_scenario(path=SIX)
    assert sub.plant.links == whole.plant.links[3:]
    assert sub.disturbances[0].value == (0.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="--links: 5-7 is not a range of links 1-6"):
        build_scenario(cfg, SIX, (5, 7))


def test_replay_of_a_two_bus_log_matches_and_rebuilds_the_fault_cycle_from_can(tmp_path):
    # Link 6 (node 3 of the second bus) jumps: a following error at once, so the cycle that
    # tripped is not in /cycle and replay takes its measurement from /can, where node 3 is on
    # both buses: only the records' `bus` tells which 0x183 jumped.
    scenario = hil_scenario(duration_s=2.5, path=SIX)
    jump = FaultSpec(kind="glitch_encoder", nodes=(3,), from_cycle=1800, counts=200_000)
    checks = {"faults.max_following_error_rad": 0.25, "record.can": True}
    began = time.time()
    report, log, d = _run(tmp_path, scenario, faults=((), (jump,)), **checks)
    ended = time.time()
    ch0, ch1 = (u.cfg.bus.channel for u in d.units)
    assert report.exit_code == ExitCode.FAULT
    assert report.fault.startswith(f"drive node {ch1}:3: following error "), report.fault
    assert log.cycles.seq[-1] == 1799
    assert {f.bus for f in log.can} == {ch0, ch1}
    # every frame on the wall clock, within the run: the received ones stamped by the bus,
    # the sent ones when sent (they carried 0, so canplayer -I of the candump stalled)
    t = np.array([f.t_s for f in log.can])
    assert np.all((began <= t) & (t <= ended)), (began, t.min(), t.max(), ended)
    out = tmp_path / "csv"
    from dedc_hil.analysis.export import export_csv

    export_csv(report.log_paths, out)
    lines = (out / "can.csv").read_text().splitlines()
    assert lines[0].endswith(",bus") and {ln.rsplit(",", 1)[1] for ln in lines[1:]} == {ch0, ch1}
    result = replay_log(report.log_paths)
    assert result.matched and result.cycles == 1800
    f = result.fault
    assert f is not None and f.logged == report.fault
    assert f.replayed == report.fault and f.seq == 1800, f.as_dict()
    assert f.reproduced


def test_a_one_bus_log_names_no_bus_on_can(tmp_path):
    run = run_hil(tmp_path, hil_scenario(duration_s=0.05), daemon={"record.can": True})
    assert run.log.can and all(f.bus is None for f in run.log.can)
    assert run.report.bus_by_channel == {} and run.report.bus["rx_frames"] > 0
