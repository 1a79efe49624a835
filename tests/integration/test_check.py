"""`dedc-hil check`: config, scenario, profiles and EDS validated together, offline; and
`dedc-hil run` refusing the same configs with the same lines before it opens the bus."""

from __future__ import annotations

import pytest
import yaml

from dedc_hil.cli import main as cli_main
from tests.integration.test_daemon_config import (  # noqa: F401 - fixtures
    _logging_back_to_real_stderr,
    _master_frames,
    _run,
    listener,
)
from tests.integration.test_daemon_support import HIL_FIG9C, REPO

DEFAULT = yaml.safe_load((REPO / "config" / "drives" / "cst_default.yaml").read_text())
EDS = str(REPO / "config" / "drive.eds")
FIXED_EDS = str(REPO / "config" / "drives" / "fixed_mapping.eds")


def _profile(tmp_path, name: str, **changes) -> str:
    data = {**DEFAULT, "name": name, "eds": EDS, **changes}
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def _logs(tmp_path) -> dict:
    """A record.folder that exists: `check` refuses a config whose log run could not write
    (the schema's /var/log/dedc-hil is made by the unit, and is not on a test machine)."""
    return {"record": {"folder": str(tmp_path)}}


def _tpdo(*entries):
    return [{"number": 1, "map": [{"index": i, "type": t} for i, t in entries]}]


STANDARD = ((0x6041, "u16"), (0x6064, "i32"), (0x6077, "i16"))

# case -> (profile changes, or None for a profile name that resolves to nothing; the line)
CASES = {
    "unmapped object": (
        {"tpdo": _tpdo(*STANDARD[:2], (0x6073, "u16"))},  # max current: PDOMapping=0
        "0x6073: TPDO1: not PDO-mappable (EDS PDOMapping=0)",
    ),
    "object missing from the EDS": (
        {"tpdo": _tpdo(*STANDARD[:2], (0x6074, "i16"))},  # torque demand: not in drive.eds
        "0x6074: TPDO1: missing from the EDS",
    ),
    "PDO over 8 bytes": (
        {"tpdo": _tpdo(*STANDARD, (0x6078, "i16"))},
        "TPDO1: maps 10 bytes; a PDO carries at most 8",
    ),
    "read-only startup SDO": (
        {"startup_sdo": [{"index": 0x6075, "value": 3000}]},  # motor rated current: ro
        "0x6075: startup SDO: read-only (AccessType=ro)",
    ),
    "node with no profile": (None, "node 2: no drive profile: "),
    # cst_default's TPDO1 (three objects) on a drive whose mapping is fixed at two
    "fixed mapping not the profile's": (
        {"eds": FIXED_EDS},
        "TPDO1: 0x1a00:00 is read-only and holds 0x2, the profile needs 0x3 (a fixed mapping",
    ),
}


def _config(tmp_path, case: str) -> str:
    changes, _ = CASES[case]
    if changes is None:
        profiles = ["cst_default", "no_such_drive", "cst_default"]
    else:
        profiles = _profile(tmp_path, "bad", **changes)
    data = {
        "scenario": str(HIL_FIG9C),
        "drives": {"profile": profiles},
        "record": {"folder": str(tmp_path)},
    }
    path = tmp_path / "dedc-hil.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.parametrize("case", list(CASES))
def test_check_one_line_per_problem_exit_2(tmp_path, capsys, case):
    config = _config(tmp_path, case)
    assert cli_main(["check", "--config", config]) == 2
    out = capsys.readouterr()
    lines = [ln for ln in out.err.splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    assert CASES[case][1] in lines[0]
    where = config if CASES[case][0] is None else str(tmp_path / "bad.yaml")
    assert lines[0].startswith(f"{where}: ")
    assert "node" in lines[0]
    assert out.out == ""


@pytest.mark.parametrize("case", list(CASES))
def test_run_refuses_the_same_before_the_bus(tmp_path, capsys, listener, case):  # noqa: F811
    channel, bus = listener
    config = _config(tmp_path, case)
    code, lines = _run(capsys, channel, "--config", config, "--out", str(tmp_path / "r.mcap"))
    assert code == 2
    assert len(lines) == 1, lines
    assert lines[0].startswith("dedc-hil run: ") and CASES[case][1] in lines[0]
    assert bus.recv(0.1) is None  # nothing sent: the bus was not opened
    assert _master_frames(bus) == []
    assert not (tmp_path / "r.mcap").exists()


@pytest.mark.parametrize(
    "profile", ["cst_default", "rated_torque_mismatch", "geared_velocity", "fixed_mapping"]
)
def test_check_of_each_shipped_profile_passes_with_a_summary(tmp_path, capsys, profile):
    path = tmp_path / "dedc-hil.yaml"
    data = {"scenario": str(HIL_FIG9C), "drives": {"profile": profile}, **_logs(tmp_path)}
    path.write_text(yaml.safe_dump(data))
    assert cli_main(["check", "--config", str(path)]) == 0
    out = capsys.readouterr()
    if profile == "geared_velocity":  # 10 frames per ms: 1030 bits, 103 % of 1 Mbit/s
        assert "bus socketcan vcan0: bus load 103%" in out.err
        assert "(bitrate not configured: 1 Mbit/s assumed)" in out.err
    else:
        assert out.err == ""
    assert "OK: 3 nodes [1, 2, 3]" in out.out and f"profiles {profile}" in out.out
    pdos = 9 if profile == "geared_velocity" else 6
    assert f"{pdos} PDOs per cycle, bus load" in out.out


def test_check_refuses_a_bus_load_over_100_percent_naming_the_bus(tmp_path, capsys):
    path = tmp_path / "dedc-hil.yaml"
    path.write_text(
        yaml.safe_dump(
            {
                "scenario": str(HIL_FIG9C),
                "bus": {"interface": "socketcan", "channel": "can1", "bitrate": 500000},
                "drives": {"profile": "geared_velocity"},
                **_logs(tmp_path),
            }
        )
    )
    assert cli_main(["check", "--config", str(path)]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1, lines
    assert "bus socketcan can1: the cyclic frames do not fit: bus load" in lines[0]


def _eds_with_608f(tmp_path, section: str) -> str:
    """drive.eds with its 0x608F (an ARRAY, as CiA 402 has it) written as ``section``."""
    text = (REPO / "config" / "drive.eds").read_text()
    start = text.index("[608F]\n")
    end = text.index("[60C2]\n")
    path = tmp_path / "encoder.eds"
    path.write_text(text[:start] + section + "\n" + text[end:])
    return str(path)


_608F_SUBS = """[608Fsub0]
ParameterName=Highest sub-index supported
ObjectType=0x7
DataType=0x0005
AccessType=ro
DefaultValue=2
PDOMapping=0

[608Fsub1]
ParameterName=Encoder increments
ObjectType=0x7
DataType=0x0007
AccessType=ro
DefaultValue=4096
PDOMapping=0

[608Fsub2]
ParameterName=Motor revolutions
ObjectType=0x7
DataType=0x0007
AccessType=ro
DefaultValue=1
PDOMapping=0
"""


@pytest.mark.parametrize(
    ("object_type", "refused"), [("0x8", False), ("0x9", False), ("0x7", True)]
)
def test_the_encoder_resolution_may_be_an_array_or_a_record_not_a_variable(
    tmp_path, capsys, object_type, refused
):
    """0x608F is an ARRAY in CiA 402 (Kollmorgen's and AMK's manuals list it so), a RECORD in
    some vendors' EDS files: both are sub-indices to bring-up. A VAR is another object."""
    if object_type == "0x7":
        section = (
            "[608F]\nParameterName=Position encoder resolution\nObjectType=0x7\n"
            "DataType=0x0007\nAccessType=ro\nDefaultValue=4096\nPDOMapping=0\n"
        )
    else:
        section = (
            f"[608F]\nParameterName=Position encoder resolution\nObjectType={object_type}\n"
            f"SubNumber=3\n\n{_608F_SUBS}"
        )
    eds = _eds_with_608f(tmp_path, section)
    config = tmp_path / "dedc-hil.yaml"
    profile = _profile(tmp_path, "encoder", eds=eds)
    data = {"scenario": str(HIL_FIG9C), "drives": {"profile": profile}, **_logs(tmp_path)}
    config.write_text(yaml.safe_dump(data))
    code = cli_main(["check", "--config", str(config)])
    err = capsys.readouterr().err
    if refused:
        assert code == 2
        assert "0x608f: expected a record or an array with sub-indices" in err, err
    else:
        assert code == 0, err


def _check_lines(
    tmp_path, capsys, eds_text: str, startup_sdo=(), **config
) -> tuple[int, list[str]]:
    """`dedc-hil check` of cst_default's profile on this EDS text: exit code, stderr lines."""
    (tmp_path / "ro.eds").write_text(eds_text)
    path = tmp_path / "dedc-hil.yaml"
    sdo = list(startup_sdo)
    profile = _profile(tmp_path, "ro", eds=str(tmp_path / "ro.eds"), startup_sdo=sdo)
    data = {"scenario": str(HIL_FIG9C), "drives": {"profile": profile}, **_logs(tmp_path)}
    path.write_text(yaml.safe_dump({**data, **config}))
    code = cli_main(["check", "--config", str(path)])
    return code, [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


def test_a_read_only_cob_id_is_checked_for_every_node(tmp_path, capsys):
    """A literal read-only COB-ID (0x181, no $NODEID) fits node 1 only: refused, naming the
    first node it does not fit; with $NODEID+0x180 it fits all three."""
    from tests.integration.test_drive_profiles import DRIVE_EDS, _with

    ro = _with(DRIVE_EDS, "1800sub1", "ro", key="AccessType")
    code, lines = _check_lines(tmp_path, capsys, _with(ro, "1800sub1", "0x181"))
    assert code == 2
    assert lines == [
        f"{tmp_path / 'ro.yaml'}: TPDO1: node 2: 0x1800:01 is read-only and holds 0x181, the "
        "profile needs 0x182 (a fixed mapping: write the profile's PDO as the drive has it) "
        "(nodes 1, 2, 3)"
    ]
    code, lines = _check_lines(tmp_path, capsys, ro)
    assert (code, lines) == (0, [])


@pytest.mark.parametrize(("mode", "refused"), [("lockstep", False), ("realtime", True)])
def test_a_read_only_rpdo_transmission_type_is_checked_for_the_runs_mode(
    tmp_path, capsys, mode, refused
):
    """0x1400:02 read-only at 1 (act at the next SYNC): lockstep's default; realtime's is 255
    (act on arrival), which that drive cannot take."""
    from tests.integration.test_drive_profiles import DRIVE_EDS, _with

    eds = _with(DRIVE_EDS, "1400sub2", "ro", key="AccessType")
    code, lines = _check_lines(tmp_path, capsys, eds, cycle={"mode": mode})
    if refused:
        assert code == 2
        assert lines == [
            f"{tmp_path / 'ro.yaml'}: RPDO1: 0x1400:02 is read-only and holds 0x1, the profile "
            "needs 0xff (a fixed mapping: write the profile's PDO as the drive has it) "
            "(nodes 1, 2, 3)"
        ]
    else:
        assert (code, lines) == (0, [])


def test_an_eds_that_leaves_the_motor_data_to_the_nameplate_is_checked_as_read_at_bring_up(
    tmp_path, capsys
):
    """Elmo's EDS gives 0x6075 and 0x6076 rw with default 0 (set from the motor's nameplate):
    the daemon reads them at bring-up, so `check` takes the file; a scenario that names the
    profile for its numbers (simulate, the emulator) is refused, saying why."""
    from tests.integration.test_drive_profiles import DRIVE_EDS, _with

    eds = DRIVE_EDS
    for section in ("6075", "6076"):
        eds = _with(_with(eds, section, "0"), section, "rw", key="AccessType")
    code, lines = _check_lines(tmp_path, capsys, eds)
    assert (code, lines) == (0, [])
    scenario = yaml.safe_load(HIL_FIG9C.read_text())
    scenario["drive"] = {"profile": str(tmp_path / "ro.yaml")}
    (tmp_path / "named.yaml").write_text(yaml.safe_dump(scenario))
    code, lines = _check_lines(tmp_path, capsys, eds, scenario=str(tmp_path / "named.yaml"))
    assert code == 2
    assert lines == [
        f"dedc-hil check: scenario hil_fig9c: drive: {tmp_path / 'ro.yaml'}: 0x6075, counts "
        "per revolution and gear must be positive (its profile's EDS gives the numbers "
        "simulate and the emulator use, and the daemon checks the drives against: state them "
        "in the scenario, or name the profile in the config's drives.profile only)"
    ]


def test_a_valid_pdo_the_drive_cannot_disable_is_a_warning(tmp_path, capsys):
    """rated_torque_mismatch's EDS ships TPDO2 valid; with its COB-ID read-only bring-up
    cannot make it invalid: `check` says so (not counted in the load), and exits 0."""
    from tests.integration.test_drive_profiles import _with

    text = (REPO / "config" / "drives" / "rated_torque_mismatch.eds").read_text()
    code, lines = _check_lines(tmp_path, capsys, _with(text, "1801sub1", "ro", key="AccessType"))
    assert code == 0
    assert lines == [
        f"{tmp_path / 'ro.eds'}: TPDO2: valid, COB-ID read-only: bring-up cannot disable it, "
        "and the bus load figure does not count its frames (nodes 1, 2, 3)"
    ]
    code, lines = _check_lines(tmp_path, capsys, text)  # as shipped: bring-up disables it
    assert (code, lines) == (0, [])


def test_an_interpolation_time_without_its_index_is_a_warning(tmp_path, capsys):
    """An 0x60C2 without sub-index 2: bring-up will not write the cycle to it (the drive's own
    unit), `check` says so and exits 0; with the cycle in the profile's startup SDOs, not."""
    from tests.integration.test_drive_profiles import eds_without_time_index

    code, lines = _check_lines(tmp_path, capsys, eds_without_time_index())
    assert code == 0
    assert lines == [
        f"{tmp_path / 'ro.eds'}: 0x60c2: no sub-index 2: bring-up does not write the cycle to "
        "the interpolation time period; give it in startup_sdo (nodes 1, 2, 3)"
    ]
    in_ms = [{"index": 0x60C2, "sub": 1, "value": 1}]  # the lab's drive counts in ms
    code, lines = _check_lines(tmp_path, capsys, eds_without_time_index(), startup_sdo=in_ms)
    assert (code, lines) == (0, [])


def test_a_device_type_that_differs_only_above_bit_15_is_a_warning(tmp_path, capsys):
    """CiA 301 0x1000: bits 0-15 the device profile, 16-31 additional information (Kollmorgen
    AKD: bits 28-31 manufacturer specific, and they may change). An EDS of 0x10020192 for a
    config of 0x00020192 is the same CiA 402 device: `check` says so and exits 0 (before:
    refused, exit 2); another profile number (0x0191) is still refused."""
    from tests.integration.test_drive_profiles import DRIVE_EDS, _with

    code, lines = _check_lines(tmp_path, capsys, _with(DRIVE_EDS, "1000", "0x10020192"))
    assert code == 0
    assert lines == [
        f"{tmp_path / 'ro.eds'}: 0x1000: EDS says 0x10020192, the config expects 0x00020192: "
        "the same device profile (bits 0-15), other additional information (bits 16-31); "
        "taken (nodes 1, 2, 3)"
    ]
    code, lines = _check_lines(tmp_path, capsys, _with(DRIVE_EDS, "1000", "0x00020191"))
    assert code == 2
    assert lines == [
        f"{tmp_path / 'ro.eds'}: 0x1000 device type: EDS says 0x00020191, the config expects "
        "0x00020192 (another device profile, bits 0-15) (nodes 1, 2, 3)"
    ]


def _exported(tmp_path, **changes) -> str:
    """`dedc-hil config export` into tmp_path/etc, with top-level sections of dedc-hil.yaml
    changed (each a mapping merged into the file's)."""
    from dedc_hil.resources import export_config

    etc = tmp_path / "etc"
    export_config(etc)
    path = etc / "dedc-hil.yaml"
    data = yaml.safe_load(path.read_text())
    for key, value in changes.items():
        data[key] = {**(data.get(key) or {}), **value} if isinstance(value, dict) else value
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.parametrize(
    ("changes", "line"),
    [
        ({"record": {"folder": "NOWHERE"}}, "record.folder: NOWHERE does not exist"),
        ({"bus": {"interface": "socketcann"}}, "bus.interface: unknown python-can interface"),
        (
            {
                "buses": [
                    {"channel": "can0", "node_ids": [1, 2]},
                    {"interface": "socketcann", "channel": "can1", "node_ids": [1]},
                ]
            },
            "buses[1].interface: unknown python-can interface 'socketcann'",
        ),
    ],
)
def test_check_refuses_what_run_refuses_with_the_same_line(tmp_path, capsys, changes, line):
    """Before, `check` said OK to a log folder that did not exist and to a misspelt python-can
    interface, which `run` refused (exit 2): the README's steps passed check, then failed."""
    nowhere = str(tmp_path / "nowhere")
    changes = yaml.safe_load(yaml.safe_dump(changes).replace("NOWHERE", nowhere))
    line = line.replace("NOWHERE", nowhere)
    config = _exported(tmp_path, **changes)
    assert cli_main(["check", "--config", config]) == 2
    checked = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    # run's config-only refusals, before any bus (this config's socketcan would be exit 1)
    assert cli_main(["run", "--config", config, "--duration", "0.1"]) == 2
    ran = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(checked) == 1 and line in checked[0], checked
    assert len(ran) == 1 and ran[0].endswith(checked[0].removeprefix("dedc-hil check: ")), ran


def test_the_shipped_config_passes_check_where_run_could_record(tmp_path, capsys):
    """config/dedc-hil.yaml logs to /var/log/dedc-hil, which the unit's LogsDirectory= makes:
    without it, check refuses as run would, and says who makes it; `--out` names the log as
    run's --out does, and then the rest of the shipped config passes."""
    config = str(REPO / "config" / "dedc-hil.yaml")
    code = cli_main(["check", "--config", config])
    err = capsys.readouterr().err
    from dedc_hil.config.outputs import folder_problem

    if folder_problem("/var/log/dedc-hil") is None:
        assert code == 0, err
    else:
        assert code == 2
        assert f"{config}: record.folder: /var/log/dedc-hil " in err
        assert "LogsDirectory=" in err
    assert cli_main(["check", "--config", config, "--out", str(tmp_path / "run.mcap")]) == 0
    out = capsys.readouterr()
    assert out.err == "" and "OK: 3 nodes [1, 2, 3], profiles cst_default" in out.out


@pytest.mark.parametrize("where", ["drives.profile", "scenario drive"])
def test_a_profile_found_nowhere_names_every_folder_searched_in_order(tmp_path, capsys, where):
    """A typo in an exported config's profile name: its own drives/ folder was searched first,
    then the shipped one; the message named only the shipped one."""
    from dedc_hil.fieldbus.profile import PROFILES_DIR

    if where == "drives.profile":
        config = _exported(tmp_path, drives={"profile": "cst_defualt"}, **_logs(tmp_path))
        prefix = f"{config}: nodes 1, 2, 3: no drive profile: "
    else:
        config = _exported(tmp_path, **_logs(tmp_path))
        scenario = tmp_path / "etc" / "scenarios" / "hil_fig9c.yaml"
        data = yaml.safe_load(scenario.read_text())
        scenario.write_text(yaml.safe_dump({**data, "drive": {"profile": "cst_defualt"}}))
        prefix = "dedc-hil check: "
    assert cli_main(["check", "--config", config]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    etc = tmp_path / "etc"
    assert lines == [
        f"{prefix}cst_defualt: drive profile not found (looked for "
        f"{etc / 'drives' / 'cst_defualt.yaml'}, then {PROFILES_DIR / 'cst_defualt.yaml'})"
    ]
