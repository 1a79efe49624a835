"""A safe start (issue 12): the reference starts where the links are; a demanded start
(start.require_q0) the links are not at is refused before any enable. The daemon runs against
one emulator several times in a row (in-process, virtual bus), as after a service restart."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dedc_hil import simulate
from dedc_hil.analysis.replay import Replayer, logged_scenario, replay_log
from dedc_hil.cli import main as hil_main
from dedc_hil.config import ConfigError, ExitCode, Start
from dedc_hil.fieldbus import cia402
from dedc_hil.runtime.startup import StartRefused
from tests.integration.test_daemon_support import (
    REPO,
    Bench,
    enabling_frames,
    event_texts,
    hil_scenario,
    run_hil,
)

FOLLOWING_ERROR_RAD = 0.5  # the shipped config's check: a 1 rad start error would trip it
CHECKED = {"faults.max_following_error_rad": FOLLOWING_ERROR_RAD}
ENABLE_OPERATION = int(cia402.Controlword.ENABLE_OPERATION)


@pytest.fixture
def bench(tmp_path):
    b = Bench(tmp_path, hil_scenario())
    yield b
    b.close()


def test_the_second_run_starts_where_the_first_left_the_links(bench):
    """Run 1 moves the links 0 -> 1 rad; run 2, whose trajectory says q0 = 0 again, starts its
    reference at the measured ~1 rad: no following-error fault, exit 0."""
    first, _ = bench.run(hil_scenario(duration_s=1.2), **CHECKED)  # the move ends at 1 s
    assert first.exit_code == ExitCode.OK, first.fault
    left_at = first.last_output.q
    assert np.all(np.abs(left_at - 1.0) < 0.05), left_at

    second, log = bench.run(hil_scenario(duration_s=0.5), **CHECKED)
    assert second.exit_code == ExitCode.OK, second.fault
    c = log.cycles
    assert c.seq[0] == 0
    # The reference starts at the measurement (the trajectory's q0_rad is 0.0) ...
    assert np.array_equal(c.q_ref[0], c.q[0])
    assert np.all(np.abs(c.q[0] - 1.0) < 0.05)
    # ... and moves from there to q1 = 1 rad: never farther from it than the start.
    assert np.all(np.abs(c.q_ref - 1.0) <= np.abs(c.q[0] - 1.0) + 1e-12)
    assert np.max(np.abs(c.q - c.q_ref)) < FOLLOWING_ERROR_RAD
    lines = [t for t in event_texts(log) if t.startswith("reference starts at")]
    assert len(lines) == 1, event_texts(log)
    assert lines[0].startswith("reference starts at the measured position: link 1: measured ")
    for j in range(3):
        assert f"link {j + 1}: measured {float(c.q[0][j])!r} rad" in lines[0]
        assert f"offset {float(c.q[0][j])!r} rad" in lines[0]  # q0_rad = 0
    # replay takes the same start from the log (its first measurement): bit for bit.
    result = replay_log(second.log_paths)
    assert result.matched and result.first_by_field == {}, result.first
    replayer = Replayer(logged_scenario(log.metadata), 3)
    replayer.step(0, c.q[0])
    assert np.array_equal(replayer.state.start_q_rad, c.q[0])


def test_a_demanded_start_the_links_are_not_at_is_refused_before_any_enable(bench):
    first, _ = bench.run(hil_scenario(duration_s=1.2), **CHECKED)
    assert first.exit_code == ExitCode.OK, first.fault
    before = len(bench.frames)
    demanding = dataclasses.replace(
        hil_scenario(duration_s=0.5), start=Start(require_q0=True, tolerance_rad=0.05)
    )
    with pytest.raises(StartRefused) as info:
        bench.run(demanding, **CHECKED)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith("embedded scenario hil_fig9c: start.require_q0: link 1 (drive node 1)")
    assert "not within 0.05 rad of the trajectory's q0_rad 0; nothing was enabled" in text
    # Bring-up happened (reset, SDO), but no NMT start and no controlword 0x0F: nothing enabled.
    during = bench.frames[before:]
    assert any(0x601 <= m.arbitration_id <= 0x603 for m in during)  # it did talk SDO
    assert enabling_frames(during) == []
    assert enabling_frames(bench.frames[:before])  # the check sees the first run's enables
    for node in bench.emulator.status()["nodes"].values():
        assert node["nmt"] == "PRE_OPERATIONAL" and node["applied_per_mille"] == 0


def test_a_demanded_start_the_links_are_at_runs_as_written(bench):
    demanding = dataclasses.replace(
        hil_scenario(duration_s=0.3), start=Start(require_q0=True, tolerance_rad=0.05)
    )
    report, log = bench.run(demanding, **CHECKED)
    assert report.exit_code == ExitCode.OK, report.fault
    assert np.array_equal(log.cycles.q_ref[0], np.zeros(3))
    assert any(
        t.startswith("reference starts at q0_rad (start.require_q0)") for t in event_texts(log)
    )


APART_RAD = (0.75, -0.38, 0.23)  # where a stopped run left the loaded links (a review's)


def _at(q0_rad, duration_s: float):
    """hil_fig9c with the links standing at q0_rad (the plant's; one for all or one per link),
    the trajectory still from 0."""
    s = hil_scenario(duration_s=duration_s)
    each = np.broadcast_to(q0_rad, (len(s.plant.links),))
    links = tuple(
        dataclasses.replace(link, q0_rad=float(q))
        for link, q in zip(s.plant.links, each, strict=True)
    )
    return dataclasses.replace(s, plant=dataclasses.replace(s.plant, links=links))


def test_links_started_apart_get_no_step_from_the_coupling():
    """Each link's reference starts where it stands; the consensus couples the positions less
    that shift (until the min_jerk ends, where the shift does): at the first cycle it commands
    nothing, and the run tracks as the run from q0. Before, kp L y0 commanded -12.7, 13.4 and
    -0.7 A at once (the drives are rated 2 A), and the tracking error reached 0.43 rad."""
    from_q0 = simulate.run(hil_scenario(duration_s=3.0), keep_trace=True).cycle
    apart = simulate.run(_at(APART_RAD, 3.0), keep_trace=True).cycle
    assert np.array_equal(apart["q_ref"][0], apart["q"][0])
    assert np.all(np.abs(apart["u_cons"][0]) < 1e-9), apart["u_cons"][0]
    for run in (from_q0, apart):
        run["error"] = np.abs(run["q"] - run["q_ref"]).max(axis=0)
        run["peak"] = np.abs(run["u"]).max(axis=0)
    np.testing.assert_allclose(apart["error"], from_q0["error"], rtol=0.01)
    np.testing.assert_allclose(apart["peak"], from_q0["peak"], rtol=0.01)
    # past the move the law is eq. 27 on the positions again: the links agree as from q0
    np.testing.assert_allclose(apart["q"][-1], from_q0["q"][-1], atol=1e-4)


@pytest.mark.parametrize("q0_rad", [1.0, APART_RAD], ids=["together", "apart"])
def test_hil_from_a_measured_start_is_bit_identical_to_simulate(tmp_path, q0_rad):
    scenario = _at(q0_rad, duration_s=1.6)
    run = run_hil(tmp_path, scenario, daemon={"faults.max_following_error_rad": 0.5})
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    trace = simulate.run(scenario, keep_trace=True)
    c = run.log.cycles
    for name in ("u", "q_ref", "dq_ref", "d_hat"):
        assert np.array_equal(getattr(c, name), trace.cycle[name]), name
    assert not np.array_equal(c.q_ref[0], np.zeros(3))  # it did start elsewhere than q0


def test_simulate_refuses_a_demanded_start_the_plant_is_not_at():
    scenario = dataclasses.replace(_at(0.2, 0.1), start=Start(require_q0=True, tolerance_rad=0.1))
    refused = r"start.require_q0: link 1 at 0.19999\d rad, .* not within 0.1 rad of"
    with pytest.raises(ConfigError, match=refused):
        simulate.run(scenario)
    within = dataclasses.replace(scenario, start=Start(require_q0=True, tolerance_rad=0.25))
    trace = simulate.run(within, keep_trace=True)
    assert np.array_equal(trace.cycle["q_ref"][0], np.zeros(3))  # as written, from q0 = 0


def test_simulate_cli_refuses_with_one_line_exit_2_and_no_log(tmp_path, capsys):
    text = (REPO / "config" / "scenarios" / "fig10_link2_unstable_de.yaml").read_text()
    path = tmp_path / "demand.yaml"
    # The links stand at 1.0 rad (plant q0_rad); a trajectory from 0 that demands its start.
    path.write_text(
        text.replace("q0_rad: 1.0, q1_rad: 1.2", "q0_rad: 0.0, q1_rad: 1.2")
        + "start: {require_q0: true, tolerance_rad: 0.05}\n"
    )
    out = tmp_path / "o.mcap"
    assert hil_main(["simulate", str(path), "--out", str(out)]) == ExitCode.USAGE
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "start.require_q0: link 1 at 1.000000 rad, not within 0.05 rad" in err[0]
    assert not out.exists()
