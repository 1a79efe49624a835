"""Drive profiles in process (virtual bus): the daemon against the emulator of each shipped
profile, bit-identical to `simulate` of the same scenario; the units of CiA 402 honoured."""

from __future__ import annotations

import dataclasses
import re
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
import yaml

from dedc_hil import simulate
from dedc_hil.config import DriveUnits, ExitCode
from dedc_hil.fieldbus import cia402, profile
from dedc_hil.fieldbus.bringup import DriveMismatch
from sim_device.config import DriveChecks, default_config
from sim_device.emulator import Emulator
from sim_device.truth import MemoryTruth
from tests.integration.test_daemon_support import (
    REPO,
    event_texts,
    hil_scenario,
    run_hil,
    wait_for,
)
from tests.integration.test_sim_physics import Rig, make_scenario
from tests.unit.helpers import TABLE_II

PROFILES = ["cst_default", "rated_torque_mismatch", "geared_velocity", "fixed_mapping"]


def _on_profile(name: str, duration_s: float):
    return dataclasses.replace(hil_scenario(duration_s=duration_s), drive=DriveUnits(profile=name))


@pytest.mark.parametrize("name", PROFILES)
def test_daemon_on_each_profile_is_bit_identical_to_simulate(tmp_path, name):
    scenario = _on_profile(name, 1.6)  # past the load step at 1.5 s
    truth = MemoryTruth()
    run = run_hil(tmp_path, scenario, truth=truth)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    c = run.log.cycles
    assert np.array_equal(c.seq, np.arange(scenario.n_cycles))
    assert c.missed is None
    expected = simulate.run(scenario, keep_trace=True)
    assert np.array_equal(c.u, expected.cycle["u"])
    applied = np.array([r.i for r in truth.records[: scenario.n_cycles]])
    assert np.array_equal(applied, expected.truth["i"])


def test_torque_is_per_mille_of_rated_torque_not_rated_current(tmp_path):
    """0x6076 = 120 mN·m, K_t = 0.05 N·m/A, 0x6075 = 2 A: the current the emulated drive
    applies (/sim/truth i) is the DE's u only if the master scales by 0x6076 / K_t = 2.4 A;
    scaled by the rated current it would be 1.2 x u."""
    units = profile.resolve_units(DriveUnits(profile="rated_torque_mismatch"), "test")
    assert units.full_scale_A == pytest.approx(2.4)
    assert units.rated_current_A == 2.0
    scenario = _on_profile("rated_torque_mismatch", 0.5)
    truth = MemoryTruth()
    run = run_hil(tmp_path, scenario, truth=truth)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    u = run.log.cycles.u
    applied = np.array([r.i for r in truth.records[: len(u)]])
    moving = np.abs(u) > 0.05
    assert moving.sum() > 100
    assert np.array_equal(applied[moving], u[moving])


def test_pdos_the_profile_does_not_name_are_disabled_at_bring_up(tmp_path):
    """rated_torque_mismatch's EDS ships TPDO2 (the statusword on every SYNC) valid, as vendors
    ship PDOs a profile does not use: bring-up makes it invalid, so no drive sends it while
    the run cycles; its own TPDO1 and RPDO1 stay."""
    seen = {}

    def look(daemon, emu):
        assert wait_for(lambda: daemon.report.cycles > 50)
        seen.update({n.node_id: [c.valid for c in n.tpdos + n.rpdos] for n in emu.nodes})

    scenario = _on_profile("rated_torque_mismatch", 0.3)
    with can.Bus(interface="virtual", channel=f"boot-{uuid.uuid4()}") as bus:
        powered_on = Emulator(default_config(), scenario, bus)  # before a master touched it
        assert {n.node_id: [c.valid for c in n.tpdos + n.rpdos] for n in powered_on.nodes} == {
            n: [True, True, True] for n in (1, 2, 3)  # TPDO1, TPDO2, RPDO1
        }
    run = run_hil(tmp_path, scenario, during=look)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    assert seen == {n: [True, False, True] for n in (1, 2, 3)}


def test_emulated_drive_limits_torque_in_the_standards_units():
    """0x6073 max current is per-mille of 0x6075 (2 A), target torque per-mille of 0x6076
    (120 mN·m = 2.4 A through K_t): a 1.5 A limit is 0x6073 = 750 but 625 per-mille of
    torque. Clipping the target at 750 (the two taken as one unit) would let 700 per-mille
    (1.68 A) through unlimited, without the internal-limit bit or the over-current trip."""
    links = [dict(link, current_limit_A=1.5) for link in TABLE_II]
    scenario = make_scenario(links=links, drive={"profile": "rated_torque_mismatch"})
    cfg = dataclasses.replace(default_config(), checks=DriveChecks(overcurrent_trip_syncs=3))
    with Rig(scenario, cfg) as rig:
        m = rig.master
        m.start_and_enable()
        below = {n: (0x0F, 620) for n in m.node_ids}  # 1.488 A
        for _ in range(5):
            rows = m.cycle(below)
        rows = m.cycle(below)
        assert all(not s.statusword & cia402.SW.INTERNAL_LIMIT for s in rows.values())
        assert [v["applied_per_mille"] for v in rig.emu.status()["nodes"].values()] == [620] * 3
        m.cycle({1: (0x0F, 700), 2: (0x0F, 620), 3: (0x0F, 620)})  # node 1 over the limit
        rows = m.cycle({1: (0x0F, 700), 2: (0x0F, 620), 3: (0x0F, 620)})
        assert rows[1].statusword & cia402.SW.INTERNAL_LIMIT
        assert rig.emu.status()["nodes"]["1"]["applied_per_mille"] == 625  # 1.5 A
        for _ in range(3):
            rows = m.cycle({1: (0x0F, 700), 2: (0x0F, 620), 3: (0x0F, 620)})
        assert (
            rig.emu.status()["nodes"]["1"]["error_code"] == cia402.EmcyCode.CONTINUOUS_OVER_CURRENT
        )
        assert rig.emu.status()["nodes"]["2"]["error_code"] == 0


@pytest.mark.parametrize(("drive_limit_A", "warned"), [(1.4, True), (1.5, False)])
def test_a_drive_that_clips_below_the_controller_is_warned_about_in_torque_units(
    tmp_path, drive_limit_A, warned
):
    """rated_torque_mismatch: 0x6073 is per-mille of 0x6075 (2 A), the controller's limit
    per-mille of target torque (full scale 2.4 A). A drive limited to 1.4 A holds 0x6073 =
    700, above the controller's 625 (1.5 A) taken as one unit, but clips at 583 per-mille of
    torque: warned. Limited to the controller's own 1.5 A (0x6073 = 750 = 625 of torque): not."""
    scenario = _on_profile("rated_torque_mismatch", 0.2)
    scenario = dataclasses.replace(
        scenario, controller=dataclasses.replace(scenario.controller, current_limit_A=1.5)
    )
    links = tuple(
        dataclasses.replace(link, current_limit_A=drive_limit_A) for link in scenario.plant.links
    )
    emulated = dataclasses.replace(scenario, plant=dataclasses.replace(scenario.plant, links=links))
    run = run_hil(tmp_path, scenario, scenario_for_emulator=emulated)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    texts = [t for t in event_texts(run.log) if "clipped by the drive" in t]
    if warned:
        assert len(texts) == 3, texts
        assert texts[0] == (
            "drive node 1: its limit, 583 per mille of target torque (0x6073 max current 700 "
            "per mille of 0x6075), is below the controller's (625 per mille): larger commands "
            "are clipped by the drive"
        )
    else:
        assert texts == []


def test_a_fixed_mapping_is_read_not_written_and_a_different_one_stops_bring_up(tmp_path):
    """fixed_mapping's EDS makes 0x1A00 read-only and maps two objects: the daemon's profile
    says so. A drive of another firmware holds three there (torque actual too), which no
    SDO write can change: bring-up stops at that PDO, naming the object, what the drive
    holds and what the profile needs, before a SYNC is sent."""
    shipped = profile.load_profile("fixed_mapping")
    eds = Path(shipped.eds).read_text()
    other = _with(eds, "1A00sub0", "3")
    other = _with(other, "1A00sub3", "0x60770010")
    (tmp_path / "other.eds").write_text(other)
    data = yaml.safe_load(Path(profile.profile_file("fixed_mapping")).read_text())
    (tmp_path / "other.yaml").write_text(yaml.safe_dump({**data, "eds": "other.eds"}))
    scenario = _on_profile("fixed_mapping", 0.2)
    emulated = dataclasses.replace(scenario, drive=DriveUnits(profile=str(tmp_path / "other.yaml")))
    run = run_hil(tmp_path, scenario, scenario_for_emulator=emulated)
    assert run.report.exit_code != ExitCode.OK
    assert run.report.fault == (
        "drive node 1: TPDO1 mapping 0x1800/0x1A00: 0x1a00:00 is read-only and holds 0x3, the "
        "profile needs 0x2 (a fixed mapping: write the profile's PDO as the drive has it)"
    )
    assert run.report.cycles == 0


def _edit_section(eds: str, section: str, edit) -> str:
    """The EDS text with the lines of ``[section]`` replaced by ``edit(lines)``."""
    head, found, rest = eds.partition(f"[{section}]\n")
    assert found, section
    body, sep, tail = rest.partition("\n\n")
    return f"{head}[{section}]\n" + "\n".join(edit(body.splitlines())) + f"{sep}{tail}"


def _with(eds: str, section: str, value: str, key: str = "DefaultValue") -> str:
    """The EDS text with ``key`` of ``[section]`` set to ``value``."""
    line = f"{key}={value}"
    return _edit_section(
        eds, section, lambda lines: [line if ln.startswith(f"{key}=") else ln for ln in lines]
    )


def _own_profile(tmp_path, name: str, eds: str, **changes) -> str:
    """A profile file of cst_default's with its own EDS text (a lab's drive)."""
    (tmp_path / f"{name}.eds").write_text(eds)
    data = yaml.safe_load(Path(profile.profile_file("cst_default")).read_text())
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump({**data, "name": name, "eds": f"{name}.eds", **changes}))
    return str(path)


DRIVE_EDS = (REPO / "config" / "drive.eds").read_text()
TPDO1_STATUS_POSITION = [
    {"number": 1, "map": [{"index": 0x6041, "type": "u16"}, {"index": 0x6064, "type": "i32"}]}
]


def _writes_counted(monkeypatch, lo: int, hi: int) -> list[tuple[int, int, int, int]]:
    """Every SDO write an emulated drive takes to an object lo..hi: (node, index, sub, value)."""
    from sim_device.node import DriveNode

    seen: list[tuple[int, int, int, int]] = []
    take = DriveNode._on_od_write

    def counted(node, index, subindex, od, data):
        if lo <= index <= hi:
            seen.append((node.node_id, index, subindex, od.decode_raw(data)))
        return take(node, index, subindex, od, data)

    monkeypatch.setattr(DriveNode, "_on_od_write", counted)
    return seen


def _mapping_writes_counted(monkeypatch) -> list[tuple[int, int, int, int]]:
    """Every SDO write an emulated drive takes to a PDO's mapping or communication object."""
    return _writes_counted(monkeypatch, 0x1400, 0x1BFF)


def test_a_drive_that_holds_the_profiles_mapping_is_not_written(tmp_path, monkeypatch):
    """Bring-up reads each PDO first: the emulated drives boot with the profile's mapping (as
    drives mapped and stored before), so no SDO write touches a PDO object."""
    writes = _mapping_writes_counted(monkeypatch)
    run = run_hil(tmp_path, _on_profile("cst_default", 0.1))
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    assert writes == []


def test_a_drive_out_of_the_box_is_remapped_in_cia301s_order(tmp_path, monkeypatch):
    """Drives booting with their EDS's mapping (TPDO1 = statusword, position, torque) run with
    a profile of TPDO1 = statusword, position: bring-up writes the mapping (COB-ID invalid,
    transmission type, count 0, the entries, the count, COB-ID valid) and the run is
    bit-identical to simulate."""
    writes = _mapping_writes_counted(monkeypatch)
    own = _own_profile(tmp_path, "own", DRIVE_EDS, tpdo=TPDO1_STATUS_POSITION)
    scenario = dataclasses.replace(hil_scenario(duration_s=0.3), drive=DriveUnits(profile=own))
    run = run_hil(tmp_path, scenario, sim={"boot_mapping": "eds"})
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    node_1 = [(i, s) for n, i, s, _ in writes if n == 1]
    assert node_1 == [(0x1800, 1), (0x1800, 2), (0x1A00, 0), (0x1A00, 1), (0x1A00, 2)] + [
        (0x1A00, 0),
        (0x1800, 1),
    ]  # RPDO1 is the drive's already: not written
    assert {n for n, *_ in writes} == {1, 2, 3}
    assert np.array_equal(run.log.cycles.u, simulate.run(scenario, keep_trace=True).cycle["u"])


def test_a_read_only_cob_id_locks_a_mapping_that_differs(tmp_path):
    """CiA 301 changes a mapping only while its PDO is invalid: with TPDO1's COB-ID read-only
    (and its mapping writable) a drive holding the profile's mapping runs, one holding
    another stops at bring-up naming both objects."""
    eds = _with(DRIVE_EDS, "1800sub1", "ro", key="AccessType")
    same = _own_profile(tmp_path, "same", eds)
    scenario = dataclasses.replace(hil_scenario(duration_s=0.1), drive=DriveUnits(profile=same))
    (tmp_path / "same").mkdir()
    run = run_hil(tmp_path / "same", scenario, sim={"boot_mapping": "eds"})
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    other = _own_profile(tmp_path, "other", eds, tpdo=TPDO1_STATUS_POSITION)
    scenario = dataclasses.replace(scenario, drive=DriveUnits(profile=other))
    run = run_hil(tmp_path, scenario, sim={"boot_mapping": "eds"})  # TPDO1: three objects
    assert run.report.fault == (
        "drive node 1: TPDO1 mapping 0x1800/0x1A00: 0x1a00:00 holds 0x3, the profile needs "
        "0x2, and 0x1800:01 is read-only: the mapping cannot change (a fixed mapping: write "
        "the profile's PDO as the drive has it)"
    )
    assert run.report.cycles == 0


def test_a_pdo_not_in_the_profile_with_a_read_only_cob_id_stays_valid_warned(tmp_path, caplog):
    """rated_torque_mismatch ships TPDO2 valid; with its COB-ID read-only bring-up cannot make
    it invalid: it says so and the run goes on."""
    shipped = profile.load_profile("rated_torque_mismatch")
    eds = _with(Path(shipped.eds).read_text(), "1801sub1", "ro", key="AccessType")
    (tmp_path / "ro.eds").write_text(eds)
    data = yaml.safe_load(Path(profile.profile_file("rated_torque_mismatch")).read_text())
    (tmp_path / "ro.yaml").write_text(yaml.safe_dump({**data, "eds": "ro.eds"}))
    scenario = _on_profile(str(tmp_path / "ro.yaml"), 0.1)
    with caplog.at_level("WARNING", logger="dedc_hil.fieldbus.bringup"):
        run = run_hil(tmp_path, scenario)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    warned = [r.getMessage() for r in caplog.records if "stays valid" in r.getMessage()]
    assert warned == [f"drive node {n}: TPDO2 stays valid: COB-ID read-only" for n in (1, 2, 3)]


def test_a_fixed_interpolation_time_index_is_read_and_the_value_given_in_it(tmp_path):
    """Elmo's 0x60C2:02 is read-only (-3: the period in ms): bring-up reads it and writes only
    0x60C2:01, the cycle in the drive's own index (1 at 1 kHz); the emulated drive checks it."""
    eds = _with(DRIVE_EDS, "60C2sub2", "ro", key="AccessType")
    own = _own_profile(tmp_path, "elmo_like", eds)
    scenario = dataclasses.replace(hil_scenario(duration_s=0.1), drive=DriveUnits(profile=own))
    run = run_hil(tmp_path, scenario)
    assert run.report.exit_code == ExitCode.OK, run.report.fault


@pytest.mark.parametrize(("period_s", "value"), [(0.01, 10), (0.001, 1)])
def test_a_drive_that_takes_only_ms_is_given_the_cycle_in_ms(
    tmp_path, monkeypatch, period_s, value
):
    """Nanotec PD4-E/-C ("must have the value -3") and Delta ASDA: 0x60C2:02 rw in the EDS
    (as config/drive.eds), but an index other than -3 is aborted (0x06090030). Bring-up reads
    the index first and gives the cycle in it: 10 ms is 10 x 10^-3, the index written back
    as it is (before: (1, -2), refused, bring-up stopped with the drive at 1 ms)."""
    written = _writes_counted(monkeypatch, 0x60C2, 0x60C2)
    scenario = dataclasses.replace(hil_scenario(duration_s=0.2), period_s=period_s)
    run = run_hil(tmp_path, scenario, sim={"interpolation_time_index": -3})
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    assert written == [(n, 0x60C2, sub, v) for n in (1, 2, 3) for sub, v in ((1, value), (2, -3))]


def test_a_device_type_with_other_additional_information_is_taken_and_said(tmp_path, caplog):
    """A drive whose 0x1000 sets bits the config's does not (0x10020192: Kollmorgen AKD's bits
    28-31 are manufacturer specific) is the same CiA 402 device profile (bits 0-15): one
    warning line per drive, naming both values, and the run goes on (before: refused, exit
    2). A drive of another profile (0x00020191) is still refused, naming both."""
    eds = _with(DRIVE_EDS, "1000", "0x10020192")
    scenario = dataclasses.replace(
        hil_scenario(duration_s=0.1), drive=DriveUnits(profile=_own_profile(tmp_path, "akd", eds))
    )
    with caplog.at_level("WARNING", logger="dedc_hil.fieldbus.bringup"):
        run = run_hil(tmp_path, scenario)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    warned = [r.getMessage() for r in caplog.records if "0x1000" in r.getMessage()]
    assert warned == [
        f"drive node {n}: 0x1000 = 0x10020192, drives.device_type 0x00020192: the same device "
        "profile (bits 0-15), other additional information (bits 16-31); taken"
        for n in (1, 2, 3)
    ]
    # and in the log's /events, where a lab reads the run (bring-up logs, the daemon records)
    texts = event_texts(run.log)
    assert [t for t in texts if "0x1000 = " in t] == warned
    other = tmp_path / "other.eds"
    other.write_text(_with(DRIVE_EDS, "1000", "0x00020191"))
    with pytest.raises(DriveMismatch) as info:
        run_hil(tmp_path, hil_scenario(duration_s=0.1), sim={"eds": str(other)})
    assert str(info.value).endswith(
        "drives.device_type: expects 0x00020192, drive node 1 reports 0x1000 = 0x00020191 "
        "(another device profile, bits 0-15)"
    )


def test_an_interpolation_time_without_its_index_is_not_written_and_said(tmp_path, caplog):
    """An 0x60C2 that lists only sub-index 1 (the value): in which power of ten the drive
    counts it is the drive's own, so bring-up writes neither sub-index, says so, and runs;
    a lab that gives the value in its startup SDOs is not told."""
    eds = eds_without_time_index()
    for startup_sdo, told in (([], True), ([{"index": 0x60C2, "sub": 1, "value": 1}], False)):
        caplog.clear()
        own = _own_profile(tmp_path, "no_index", eds, startup_sdo=startup_sdo)
        scenario = dataclasses.replace(
            hil_scenario(duration_s=0.1), drive=DriveUnits(profile=own)
        )
        with caplog.at_level("WARNING", logger="dedc_hil.fieldbus.bringup"):
            run = run_hil(tmp_path, scenario)
        assert run.report.exit_code == ExitCode.OK, run.report.fault
        warned = [r.getMessage() for r in caplog.records if "0x60C2" in r.getMessage()]
        assert warned == [
            f"drive node {n}: 0x60C2 not written: its EDS has no sub-index 2 (time index), "
            "so the unit of 0x60C2:01 is the drive's own; give the cycle in startup_sdo"
            for n in (1, 2, 3)
            if told
        ]


def test_an_interpolation_time_in_the_startup_sdos_is_the_labs(tmp_path, monkeypatch):
    """A profile whose startup SDOs write 0x60C2 keeps its values (the cycle as 10 x 10^-4 s):
    bring-up writes the cycle there (1 x 10^-3 s at 1 kHz) only where the lab has not, and
    where the lab gives only the index (the unit), the value in that unit."""
    written = _writes_counted(monkeypatch, 0x60C2, 0x60C2)
    in_100_us = [{"index": 0x60C2, "sub": 1, "value": 10}, {"index": 0x60C2, "sub": 2, "value": -4}]
    in_ms = [{"index": 0x60C2, "sub": 2, "value": -3}]  # the unit only: bring-up gives the value
    cases = (
        (in_100_us, [(1, 10), (2, -4)]),
        ([], [(1, 1), (2, -3)]),
        (in_ms, [(2, -3), (1, 1)]),  # before: the value was left as the drive held it
    )
    for startup_sdo, writes in cases:
        written.clear()
        own = _own_profile(tmp_path, "own", DRIVE_EDS, startup_sdo=startup_sdo)
        scenario = dataclasses.replace(
            hil_scenario(duration_s=0.1), drive=DriveUnits(profile=own)
        )
        run = run_hil(tmp_path, scenario)
        assert run.report.exit_code == ExitCode.OK, run.report.fault
        assert written == [(n, 0x60C2, sub, v) for n in (1, 2, 3) for sub, v in writes]


def test_a_dcfs_parameter_value_is_what_the_drive_holds_for_simulate_and_the_emulator(tmp_path):
    """A DCF (an EDS with the values configured: ParameterValue) for 0x608F:01 = 16384: the
    scenario's units resolve to what the emulated drive of that file reports, so the daemon
    finds no mismatch and the run is bit-identical to simulate."""
    eds = DRIVE_EDS.replace(
        "[608Fsub1]\nParameterName=Encoder increments\n",
        "[608Fsub1]\nParameterName=Encoder increments\nParameterValue=16384\n",
    )
    assert eds != DRIVE_EDS
    own = _own_profile(tmp_path, "dcf", eds)
    units = profile.resolve_units(DriveUnits(profile=own), "test")
    assert units.encoder_counts_per_rev == 16384
    scenario = dataclasses.replace(hil_scenario(duration_s=0.2), drive=DriveUnits(profile=own))
    run = run_hil(tmp_path, scenario)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    assert np.array_equal(run.log.cycles.u, simulate.run(scenario, keep_trace=True).cycle["u"])


def _drop(eds: str, index: str) -> str:
    """The EDS text without object ``index`` (its sections and its line in the object lists)."""
    eds = re.sub(rf"^\[{index}(sub[0-9A-F]+)?\]\n(?:[^\n]+\n)*\n?", "", eds, flags=re.M)
    return re.sub(rf"^\d+=0x{index}\n", "", eds, flags=re.M)


def eds_without_time_index() -> str:
    """drive.eds with an 0x60C2 of sub-index 1 only (the value; no time index)."""
    eds = re.sub(r"^\[60C2sub2\]\n(?:[^\n]+\n)*\n?", "", DRIVE_EDS, flags=re.M)
    return _with(_with(eds, "60C2", "2", key="SubNumber"), "60C2sub0", "1")


def _no_default(eds: str, section: str) -> str:
    return _edit_section(
        eds, section, lambda lines: [ln for ln in lines if not ln.startswith("DefaultValue=")]
    )


def _mapping_of_four(eds: str) -> str:
    for pdo_map in ("1600", "1A00"):
        for sub in range(5, 9):
            eds = re.sub(rf"^\[{pdo_map}sub{sub}\]\n(?:[^\n]+\n)*\n?", "", eds, flags=re.M)
        eds = _with(eds, pdo_map, "5", key="SubNumber")
    return eds


# Shapes of vendors' EDS files that canopen reads and the emulated drive must run as well:
# CiA 301 / 402 make these objects optional, and manuals list them without DefaultValue.
VENDOR_SHAPES = {
    "mapping records of four entries (Festo CMMP, Trinamic)": _mapping_of_four,
    "no DefaultValue on 0x1000, 0x1001, 0x1005 (Kollmorgen S300/S700)": lambda e: _no_default(
        _no_default(_no_default(e, "1000"), "1001"), "1005"
    ),
    "no DefaultValue on 0x6060 and TPDO1's COB-ID": lambda e: _no_default(
        _no_default(e, "6060"), "1800sub1"
    ),
    "no 0x1006, 0x1007, 0x1016, 0x1019, 0x6073": lambda e: _drop(
        _drop(_drop(_drop(_drop(e, "1006"), "1007"), "1016"), "1019"), "6073"
    ),
}


@pytest.mark.parametrize("shape", list(VENDOR_SHAPES))
def test_the_emulated_drive_runs_vendors_eds_shapes(tmp_path, shape):
    eds = VENDOR_SHAPES[shape](DRIVE_EDS)
    assert eds != DRIVE_EDS
    own = _own_profile(tmp_path, "vendor", eds)
    scenario = dataclasses.replace(hil_scenario(duration_s=0.1), drive=DriveUnits(profile=own))
    run = run_hil(tmp_path, scenario)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    assert run.report.cycles == scenario.n_cycles


def test_a_scenarios_profile_file_is_found_next_to_the_scenario(tmp_path, monkeypatch):
    """`drive: {profile: ../drives/own.yaml}` in etc/scenarios/x.yaml means etc/drives/own.yaml,
    from whatever folder the command runs (as a config's profile files are the config's)."""
    from dedc_hil.config import load_scenario

    (tmp_path / "etc" / "drives").mkdir(parents=True)
    (tmp_path / "etc" / "scenarios").mkdir()
    own = _own_profile(tmp_path / "etc" / "drives", "own", DRIVE_EDS)
    data = yaml.safe_load((REPO / "config" / "scenarios" / "hil_fig9c.yaml").read_text())
    data["drive"] = {"profile": "../drives/own.yaml"}
    path = tmp_path / "etc" / "scenarios" / "x.yaml"
    path.write_text(yaml.safe_dump(data))
    monkeypatch.chdir(tmp_path)
    scenario = load_scenario(path)
    assert Path(scenario.drive.profile).resolve() == Path(own).resolve()
    assert profile.resolve_scenario(scenario).drive_units()[0].encoder_counts_per_rev == 4096
