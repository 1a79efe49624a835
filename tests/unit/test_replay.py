"""`dedc-hil replay`: a lockstep log replays bit for bit; a changed gain is found where it acts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from dedc_hil.analysis.replay import replay_log
from dedc_hil.cli import main
from dedc_hil.recorder.reader import read_log
from tests.unit.helpers import SCENARIOS


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def scenario_file(folder: Path, name: str, **changes) -> Path:
    """A shipped scenario with dotted-key changes, written out as YAML."""
    data = yaml.safe_load((SCENARIOS / f"{name}.yaml").read_text())
    for dotted, value in changes.items():
        node = data
        *path, last = dotted.split(".")
        for key in path:
            node = node[key]
        node[last] = value
    out = folder / f"{name}_{len(list(folder.iterdir()))}.yaml"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def simulate(folder: Path, scenario: Path, out_name: str) -> Path:
    out = folder / out_name
    assert main(["simulate", str(scenario), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def fig9a(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("replay")
    return simulate(folder, SCENARIOS / "fig9a_pd.yaml", "fig9a.mcap")


def test_simulate_log_replays_bit_for_bit(tmp_path: Path, capsys) -> None:
    log = simulate(tmp_path, SCENARIOS / "fig9c_consensus_de.yaml", "fig9c.mcap")
    assert main(["replay", str(log)]) == 0
    out = capsys.readouterr().out
    assert "MATCH" in out and "15000 commands (5000 cycles)" in out
    result = replay_log(log)
    assert result.matched and result.first_by_field == {} and result.differing_cycles == 0


def test_drive_units_log_replays_bit_for_bit(tmp_path: Path) -> None:
    # Encoder counts and per-mille currents: velocity is the core's own position difference.
    short = scenario_file(tmp_path, "hil_fig9c", duration_s=1.0)
    log = simulate(tmp_path, short, "hil.mcap")
    result = replay_log(log)
    assert result.cycles == 1000 and result.matched, result.first
    assert result.first_by_field == {}  # dq included: the core derives it here


def test_daemon_lockstep_log_replays_bit_for_bit(tmp_path: Path, capsys) -> None:
    # The daemon against the emulator on a virtual bus, lockstep: what `dedc-hil demo` runs.
    log = tmp_path / "demo.mcap"
    code = main(["demo", "--out", str(log), "--duration", "0.5"])
    capsys.readouterr()
    assert code == 0
    assert read_log(log).metadata["mode"] == "lockstep"
    assert main(["replay", str(log), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["match"] and result["cycles"] == 500


def test_one_gain_changed_reports_the_first_differing_cycle(tmp_path: Path, fig9a, capsys) -> None:
    kp_new = 7.9
    other = scenario_file(tmp_path, "fig9a_pd", **{"controller.pd.kp": kp_new})
    assert main(["replay", str(fig9a), "--config", str(other), "--json"]) == 1
    report = json.loads(capsys.readouterr().out)

    # PD only, no limit reached: the command is kp (q_ref - q) + kd (dq_ref - dq) on the
    # logged measurements, in the core's order of operations, so the bits are predictable.
    c = read_log(fig9a).cycles
    kd = 0.7336
    expected = kp_new * (c.q_ref - c.q) + kd * (c.dq_ref - c.dq)
    differs = bits(expected) != bits(c.u)
    row, link = np.argwhere(differs)[0]
    first = report["first_difference"]
    assert report["match"] is False and report["config"] == str(other)
    assert (first["row"], first["seq"], first["link"]) == (row, c.seq[row], link + 1)
    assert first["logged"] == c.u[row, link] and first["replayed"] == expected[row, link]
    assert first["logged_hex"] == float(c.u[row, link]).hex()
    assert report["differing_cycles"] == int(differs.any(axis=1).sum())
    assert report["first_difference_by_field"]["u_pd"]["seq"] == first["seq"]
    assert main(["replay", str(fig9a), "--config", str(other)]) == 1
    text = capsys.readouterr().out
    assert f"DIFFERENT  first at cycle {row} (seq {c.seq[row]}" in text
    assert f"link {link + 1}" in text and repr(float(c.u[row, link])) in text


def test_replay_of_a_truncated_log_uses_the_recovered_cycles(tmp_path: Path, fig9a, capsys):
    blob = fig9a.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(blob[: len(blob) * 2 // 3])
    recovered = read_log(cut).recovered_cycles
    assert 0 < recovered < 5000
    assert main(["replay", str(cut)]) == 0
    out = capsys.readouterr().out
    assert f"{recovered} cycles" in out and "truncated" in out and "MATCH" in out


def test_bad_config_is_one_line_exit_2(tmp_path: Path, fig9a, capsys) -> None:
    one_link = SCENARIOS / "fig7a_estimation.yaml"
    assert main(["replay", str(fig9a), "--config", str(one_link)]) == 2
    err = capsys.readouterr().err.strip()
    assert "1 links, the log 3" in err and err.count("\n") == 0
    assert main(["replay", str(fig9a), "--config", str(tmp_path / "none.yaml")]) == 2
    assert capsys.readouterr().err.count("\n") == 1


@pytest.mark.parametrize("n_links", [6, 12])
def test_many_links_replay_and_a_difference_names_its_link(tmp_path: Path, n_links, capsys):
    from dedc_hil.recorder.writer import McapLog
    from tests.unit.many_links import scenario_file as many_links_file

    log = simulate(tmp_path, many_links_file(tmp_path, n_links), "many.mcap")
    assert main(["replay", str(log)]) == 0
    assert (
        f"all {5000 * n_links} commands (5000 cycles) are bit-identical" in capsys.readouterr().out
    )
    # The same log with one command changed on the last link: found at that cycle and link.
    data = read_log(log)
    c = data.cycles
    row, link = 1234, n_links - 1
    edited = tmp_path / "edited.mcap"
    with McapLog(edited, data.metadata) as sink:
        for k in range(len(c)):
            rec = {name: getattr(c, name)[k] for name in ("seq", "t", "q", "dq", "q_ref")}
            for name in ("dq_ref", "u_pd", "u_cons", "u_outer", "d_hat", "u", "saturated"):
                rec[name] = getattr(c, name)[k].copy()
            if k == row:
                rec["u"][link] = np.nextafter(rec["u"][link], np.inf)
            sink.write_cycle(rec, int(c.log_time_ns[k]))
    result = replay_log(edited)
    assert not result.matched and result.differing_cycles == 1
    assert (result.first.row, result.first.link) == (row, n_links)
    assert main(["replay", str(edited)]) == 1
    assert f"link {n_links}: logged u" in capsys.readouterr().out


def test_a_fault_on_buses_sharing_node_ids_takes_each_tpdo1_from_its_bus() -> None:
    # Two buses, nodes 1-3 on each: a /can record's `bus` says which bus's 0x181 it is; a
    # log whose records do not (from before the field) is not stepped from /can: the check
    # says why instead of mixing the links up.
    import json

    from dedc_hil.analysis.replay import Replayer, _check_fault, _FramesAfter
    from dedc_hil.compose import control_limits
    from dedc_hil.config import load_scenario
    from dedc_hil.fieldbus import cia402
    from dedc_hil.recorder.reader import CanFrame

    scenario = load_scenario(Path(__file__).parents[2] / "config/scenarios/hil_6arms_2buses.yaml")
    names = [f"{ch}:{n}" for ch in ("a", "b") for n in (1, 2, 3)]
    rows = [{"channel": ch, "node_ids": [1, 2, 3]} for ch in ("a", "b")]
    metadata = {"buses": json.dumps(rows), "daemon_config": "faults: {}\n"}

    def check(bus: str | None):
        limits = control_limits(scenario, names, "quick_stop", 0.5)
        replayer = Replayer(scenario, 6, limits)
        replayer.step(0, np.zeros(6), np.zeros(6))
        tail = _FramesAfter()
        tail.after(0, 0)
        jump = cia402.encode_tpdo1(0x27, 200_000, 0)  # node 1 of bus `bus` jumped
        tail.add([CanFrame(1_000_000, 0.001, cia402.tpdo1_id(1), jump, False, "rx", False, bus)])
        return _check_fault(replayer, "following error", tail, metadata)

    assert "do not say their bus" in check(None).note
    tripped = check("b")
    assert tripped.replayed is not None and tripped.replayed.startswith("drive node b:1: ")


def test_a_reload_after_the_last_cycle_is_said_so(tmp_path: Path) -> None:
    """The daemon takes a reload at the top of a cycle and may stop right after: its event,
    with its gains, follows the last cycle. Replay matches and says no cycle ran with it,
    not that its gains are missing (a review of the reload's replay)."""
    import dataclasses

    from dedc_hil import simulate as sim
    from dedc_hil.analysis.replay import format_result
    from dedc_hil.config import load_scenario, scenario_yaml
    from dedc_hil.config.scenario import reload_event_text
    from dedc_hil.recorder.schemas import LogLevel
    from dedc_hil.recorder.writer import McapLog

    path = SCENARIOS / "fig9c_consensus_de.yaml"
    scenario = dataclasses.replace(load_scenario(path), duration_s=0.2)
    meta = {
        "version": "t", "config": scenario_yaml(path), "scenario": scenario.name,
        "mode": "simulate",
    }  # fmt: skip
    log_path = tmp_path / "end.mcap"
    with McapLog(log_path, meta) as log:
        sim.run(scenario, log)
        last_ns = 199 * 1_000_000  # simulate's log time of the last cycle, seq x period
        log.write_event(int(LogLevel.INFO), reload_event_text(str(path), scenario), last_ns)
    r = replay_log(log_path)
    assert r.matched and (r.reloads, r.reloads_replayed, r.reloads_after_end) == (1, 0, 1)
    assert "1 after the last logged cycle (no cycle ran with it)" in format_result(r)
    assert "without their gains" not in format_result(r)
