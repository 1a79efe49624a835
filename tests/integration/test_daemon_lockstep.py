"""The daemon against the emulator in one process (virtual bus), lockstep: bring-up, the
cycle, bit-identity with `simulate`, units from the drives, and the normal stop."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest
import yaml

from dedc_hil import simulate
from dedc_hil.config import DriveUnits, ExitCode, Scenario, from_mapping, load_scenario
from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.bringup import DriveMismatch
from dedc_hil.fieldbus.cia402 import State402
from dedc_hil.runtime.runplan import scenario_yaml
from tests.integration.test_daemon_support import REPO, event_texts, hil_scenario, run_hil
from tests.unit.helpers import calling_thread_scheduling, cpu_latency_now_us, idle_pollers_of


def _simulated_u(scenario: Scenario, n: int) -> np.ndarray:
    trace = simulate.run(scenario, keep_trace=True)
    return trace.cycle["u"][:n]


def test_lockstep_run_is_bit_identical_to_simulate(tmp_path):
    scenario = hil_scenario(duration_s=1.6)  # past the load step at 1.5 s
    run = run_hil(tmp_path, scenario)
    r = run.report
    assert r.exit_code == ExitCode.OK, r.fault
    assert r.lifecycle == ["unconfigured", "configured", "active", "stopping", "finished"]
    c = run.log.cycles
    assert len(c.seq) == scenario.n_cycles == r.cycles
    assert np.array_equal(c.seq, np.arange(scenario.n_cycles))
    assert c.missed is None  # no TPDO was ever held
    # Quantisation and all: the daemon commands exactly what the offline run commands.
    assert np.array_equal(c.u, _simulated_u(scenario, scenario.n_cycles))
    assert run.log.files[0].complete
    # Lockstep log time is the nominal cycle time.
    assert np.array_equal(c.log_time_ns, c.seq * 1_000_000)


def test_stop_ramps_through_the_per_mille_path_and_disables(tmp_path):
    run = run_hil(tmp_path, hil_scenario(duration_s=0.3), daemon={"stop.ramp_s": 0.05})
    r = run.report
    assert r.exit_code == ExitCode.OK
    texts = event_texts(run.log)
    assert any(t.startswith("stop: ramping currents") and "(50 cycles)" in t for t in texts)
    assert "stop: ramp done, currents commanded 0" in texts
    assert "stop: shutdown confirmed by every answering drive" in texts
    # Every drive ends with its power stage off and NMT pre-operational.
    for n, sw in r.final_statuswords.items():
        assert cia402.state_from_statusword(sw) is State402.READY_TO_SWITCH_ON, n
    for node in run.emulator["nodes"].values():
        assert node["nmt"] == "PRE_OPERATIONAL"
        assert node["applied_per_mille"] == 0
    # The emulator saw the whole run and the stop: 300 cycles, 50 ramp SYNCs, >= 2 to disable.
    assert run.emulator["syncs"] >= 300 + 50 + 2


def test_quick_stop_method(tmp_path):
    run = run_hil(tmp_path, hil_scenario(duration_s=0.2), daemon={"stop.method": "quick_stop"})
    assert run.report.exit_code == ExitCode.OK
    texts = event_texts(run.log)
    assert "stop: quick stop confirmed by every answering drive" in texts
    assert "stop: disable voltage confirmed by every answering drive" in texts
    for sw in run.report.final_statuswords.values():
        assert cia402.state_from_statusword(sw) is State402.SWITCH_ON_DISABLED


def test_units_come_from_the_drives_when_the_scenario_has_none(tmp_path):
    """fig9c has `drive: null`; the drives (emulated with 4096 increments/rev and 2.0 A here)
    say what their numbers mean, and the run is then bit-identical to simulate with those."""
    fig9c = load_scenario(REPO / "config" / "scenarios" / "fig9c_consensus_de.yaml")
    fig9c = dataclasses.replace(fig9c, duration_s=0.5)
    units = DriveUnits(encoder_counts_per_rev=4096, rated_current_A=2.0)
    emulated = dataclasses.replace(fig9c, drive=units)
    run = run_hil(tmp_path, fig9c, scenario_for_emulator=emulated)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    meta = yaml.safe_load(run.log.metadata["config"])
    # One entry per link, in the default profile's units, as the drives reported them
    # (0x6076 = K x 0x6075 of each emulated link, in mN·m).
    assert [
        (d["profile"], d["encoder_counts_per_rev"], d["rated_current_A"], d["gear_ratio"])
        for d in meta["drive"]
    ] == [("cst_default", 4096, 2.0, 1.0)] * 3
    assert [d["rated_torque_Nm"] for d in meta["drive"]] == [
        round(link.K * 2.0 * 1000) / 1000 for link in fig9c.plant.links
    ]
    assert np.array_equal(run.log.cycles.u, _simulated_u(emulated, emulated.n_cycles))


def test_the_logs_units_name_the_profile_file_the_drives_were_run_with(tmp_path):
    """The config names a profile by its file (a lab's own, here a copy of cst_default), the
    scenario none: the log's scenario keeps that file, not the name inside it, so a rerun
    of the emulator from the log loads that drive and not the shipped one of the same name."""
    own = tmp_path / "own.yaml"
    data = yaml.safe_load((REPO / "config" / "drives" / "cst_default.yaml").read_text())
    own.write_text(yaml.safe_dump({**data, "eds": str(REPO / "config" / "drive.eds")}))
    fig9c = load_scenario(REPO / "config" / "scenarios" / "fig9c_consensus_de.yaml")
    fig9c = dataclasses.replace(fig9c, duration_s=0.1)
    emulated = dataclasses.replace(fig9c, drive=DriveUnits(profile=str(own)))
    run = run_hil(
        tmp_path, fig9c, scenario_for_emulator=emulated, daemon={"drives.profile": str(own)}
    )
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    meta = yaml.safe_load(run.log.metadata["config"])
    assert [d["profile"] for d in meta["drive"]] == [str(own)] * 3


def test_metadata_scenario_round_trips(tmp_path):
    scenario = hil_scenario(duration_s=0.1)
    assert from_mapping(Scenario, yaml.safe_load(scenario_yaml(scenario))) == scenario
    run = run_hil(tmp_path, scenario)
    meta = run.log.metadata
    assert meta["mode"] == "lockstep"
    assert meta["scenario"] == "hil_fig9c"
    assert from_mapping(Scenario, yaml.safe_load(meta["config"])) == scenario
    daemon_cfg = yaml.safe_load(meta["daemon_config"])
    assert daemon_cfg["cycle"]["mode"] == "lockstep"
    assert meta["version"]


@pytest.mark.parametrize(
    ("field", "value", "expect"),
    [
        (
            "encoder_counts_per_rev",
            65536,
            "drive.encoder_counts_per_rev: 65536, but drive node 1 reports 0x608F = 1048576/1",
        ),
        (
            "rated_current_A",
            2.5,
            "drive.rated_current_A: 2.5 A, but drive node 1 reports 0x6075 = 2000 mA",
        ),
        (
            "rated_torque_Nm",
            0.05,
            "drive.rated_torque_Nm: 0.05 Nm, but drive node 1 reports 0x6076 = 32 mNm",
        ),
    ],
)
def test_a_scenario_that_disagrees_with_the_drives_is_refused(tmp_path, field, value, expect):
    emulated = hil_scenario(duration_s=0.1)
    wrong = dataclasses.replace(
        emulated, drive=dataclasses.replace(emulated.drive, **{field: value})
    )
    with pytest.raises(DriveMismatch) as info:
        run_hil(tmp_path, wrong, scenario_for_emulator=emulated)
    text = str(info.value)
    assert expect in text
    assert "\n" not in text


def test_log_rotation_by_time_reads_back_as_one_run(tmp_path):
    run = run_hil(tmp_path, hil_scenario(duration_s=0.5), daemon={"record.rotate_s": 0.2})
    assert run.report.exit_code == ExitCode.OK
    paths = run.report.log_paths
    assert len(paths) >= 3 and paths[0].endswith("run_0000.mcap")
    c = run.log.cycles
    assert np.array_equal(c.seq, np.arange(500))
    assert all(f.complete for f in run.log.files)
    assert run.log.metadata["scenario"] == "hil_fig9c"


def test_a_refused_realtime_knob_is_one_clear_warning(tmp_path):
    run = run_hil(tmp_path, hil_scenario(duration_s=0.1), daemon={"realtime.cpus": (4095,)})
    assert run.report.exit_code == ExitCode.OK
    warnings = [t for t in event_texts(run.log) if t.startswith("CPU affinity [4095] not applied")]
    assert len(warnings) == 1


def test_idle_poll_runs_a_poller_per_control_cpu_for_the_run_only(tmp_path):
    cpus = sorted(os.sched_getaffinity(0))
    run = run_hil(tmp_path, hil_scenario(duration_s=0.1), daemon={"realtime.idle_poll": True})
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    texts = event_texts(run.log)
    assert f"idle poll on CPUs {cpus}" in texts
    # no realtime.priority: the control thread is SCHED_OTHER, which the pollers hurt
    warned = "realtime.idle_poll with the control thread SCHED_OTHER"
    assert any(t.startswith(warned) for t in texts)
    assert idle_pollers_of(os.getpid()) == []


def test_the_run_gives_back_the_thread_and_the_cpu_latency_it_took(tmp_path):
    """The daemon's knobs change the thread that calls run(), here the test's; a caller that
    goes on (the demo, the benchmarks) gets it back as it was, and the latency request ends."""
    thread_before, latency_before = calling_thread_scheduling(), cpu_latency_now_us()
    knobs = {
        "realtime.priority": 10,
        "realtime.cpus": [0],
        "realtime.timer_slack_ns": 1,
        "realtime.cpu_latency_us": 7,
    }
    run = run_hil(tmp_path, hil_scenario(duration_s=0.1), daemon=knobs)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    texts = event_texts(run.log)
    if os.access("/dev/cpu_dma_latency", os.W_OK):
        assert any(t.startswith("CPU wake-up latency held at 7 µs") for t in texts), texts
    else:
        assert any(t.startswith("CPU wake-up latency 7 µs not held") for t in texts), texts
    assert calling_thread_scheduling() == thread_before
    assert cpu_latency_now_us() == latency_before


def test_the_cycle_is_written_to_0x60c2_and_a_drive_on_another_refuses_it(tmp_path):
    """Bring-up writes the cycle as CiA 402's interpolation time period (0x60C2, where the EDS
    has it: config/drive.eds); the emulated drive refuses a period that is not its own."""
    emulated = hil_scenario(duration_s=0.1)
    for folder in ("same", "other"):
        (tmp_path / folder).mkdir()
    run = run_hil(tmp_path / "same", emulated)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    other = dataclasses.replace(emulated, period_s=0.002)
    run = run_hil(tmp_path / "other", other, scenario_for_emulator=emulated)
    assert run.report.exit_code == ExitCode.FAULT
    assert "interpolation time index 0x60C2:02" in run.report.fault, run.report.fault
    assert "0x06090030" in run.report.fault


def test_a_drive_under_local_control_stops_bring_up_saying_so(tmp_path, monkeypatch):
    """Drive 2 switched to local control (its panel or a vendor tool): statusword bit 9
    (remote) 0, the controlword ignored. Bring-up stops at the first transition it waits for,
    naming the state and the bit, rather than only a timeout."""
    from sim_device.node import DriveNode

    words, steps = DriveNode.statusword, DriveNode.on_controlword

    def local_word(node):
        sw = words.fget(node)
        return sw & ~cia402.SW.REMOTE if node.node_id == 2 else sw

    def local_step(node, controlword, now):
        if node.node_id != 2:
            steps(node, controlword, now)

    monkeypatch.setattr(DriveNode, "statusword", property(local_word))
    monkeypatch.setattr(DriveNode, "on_controlword", local_step)
    run = run_hil(tmp_path, hil_scenario(duration_s=0.1), daemon={"drives.state_timeout_s": 0.2})
    assert run.report.exit_code == ExitCode.FAULT
    assert run.report.fault == (
        "drive node 2: CiA 402 SWITCH ON DISABLED -> OPERATION ENABLED: still SWITCH ON "
        "DISABLED (statusword 0x0040) after 0.2 s; bit 9 (remote) is 0: the drive is under "
        "local control and ignores the controlword"
    )
    assert run.report.cycles == 0
