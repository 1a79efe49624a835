"""Open-loop current excitation and its position window: the schema, the core and the one
|q - q_ref| check of `control.supervision` (following error under the PD, window in open loop)."""

from __future__ import annotations

import numpy as np
import pytest

from dedc_hil import simulate
from dedc_hil.compose import control_limits, controller_params
from dedc_hil.config import ConfigError
from dedc_hil.control import controller as ctl
from dedc_hil.control import supervision
from dedc_hil.control.trajectory import excitation, reference
from tests.unit.helpers import cycle_output, scenario

Q0 = -1.5707963
OPENLOOP = "identify_openloop"


def _limits(**kw):
    base = dict(
        node_ids=(4, 5, 6),
        reaction="quick_stop",
        period_s=0.001,
        max_following_error_rad=None,
        max_saturated_s=None,
    )
    base.update(kw)
    return supervision.control_limits(**base)


def test_window_trips_naming_the_link_node_and_window_and_only_beyond_it():
    limits = _limits(has_pd=False, window_rad=1.0)
    sat = supervision.no_saturation(3)
    hold = [Q0] * 3
    inside = cycle_output([Q0, Q0 + 0.999, Q0 - 1.0], hold)
    _, trip = supervision.check_control(limits, sat, 7, inside)
    assert trip is None  # 1.0 rad away is still inside: the window is closed
    outside = cycle_output([Q0, Q0 - 1.25, Q0 + 1.01], hold)
    _, trip = supervision.check_control(limits, sat, 8, outside)
    assert trip is not None
    assert (trip.kind, trip.node_id, trip.seq, trip.reaction) == (
        "position_window",
        5,
        8,
        "quick_stop",
    )
    assert trip.reason == (
        "drive node 5: link 2 left the position window at cycle 8: q -2.8208 rad is 1.2500 rad "
        "from the hold -1.5708 rad (window +-1.0 rad)"
    )


def test_one_check_the_following_error_under_the_pd_the_window_in_open_loop():
    """A window means nothing under the PD, a following error nothing in open loop: each limit
    is kept only where it applies, and the following error's text is as before."""
    pd = _limits(has_pd=True, window_rad=1.0, max_following_error_rad=0.5)
    assert (pd.max_following_error_rad, pd.window_rad) == (0.5, None)
    ol = _limits(has_pd=False, window_rad=1.0, max_following_error_rad=0.5)
    assert (ol.max_following_error_rad, ol.window_rad) == (None, 1.0)
    assert not _limits(has_pd=False).active and ol.active
    out = cycle_output([0.0, 0.6, 0.0], [0.0, 0.0, 0.0])
    _, trip = supervision.check_control(pd, supervision.no_saturation(3), 3, out)
    assert trip.kind == "following_error"
    assert trip.reason == (
        "drive node 5: following error 0.6000 rad at cycle 3 (q 0.6000 rad, q_ref 0.0000 rad; "
        "limit 0.5 rad)"
    )
    _, trip = supervision.check_control(ol, supervision.no_saturation(3), 3, out)
    assert trip is None  # 0.6 rad is inside the open-loop window


def test_control_limits_take_the_window_from_the_scenario():
    s = scenario(OPENLOOP)
    limits = control_limits(s, (1, 2, 3), "disable", 0.5, 0.25)
    assert limits.window_rad == 1.0 and limits.max_following_error_rad is None
    assert limits.max_saturated_s == 0.25 and limits.reaction == "disable"
    assert control_limits(s).node_ids == (1, 2, 3)  # simulate: links numbered from 1
    closed = scenario("identify_table2")
    assert not control_limits(closed).active  # no window in closed loop, no daemon config


def test_open_loop_excitation_is_a_current_on_the_constant_and_the_reference_holds():
    s = scenario(OPENLOOP, **{"controller.open_loop.current_A": 0.25})
    p = controller_params(s)
    assert p.trajectory.excites == "current" and p.trajectory.excites_current
    state = ctl.initial_state(p)
    y = np.full(3, Q0)
    for _ in range(1501):
        state, out = ctl.step(p, state, y)
    t_s = 1500 * p.period_s
    e, _ = excitation(p.trajectory, t_s)
    assert e != 0.0 and abs(e) < 0.2
    np.testing.assert_array_equal(out.u_outer, 0.25 + e)
    np.testing.assert_array_equal(out.q_ref, np.full(3, Q0))  # the window's centre
    np.testing.assert_array_equal(out.dq_ref, np.zeros(3))
    assert reference(p.trajectory, t_s) == (Q0, 0.0)
    # the same kind under the PD is a position added to the hold (amplitudes in rad)
    closed = controller_params(scenario("identify_table2"))
    assert closed.trajectory.excites == "position" and not closed.trajectory.excites_current


def test_the_hard_current_limit_applies_to_the_excitation():
    s = scenario(OPENLOOP, **{"trajectory.amplitude_A": 0.5, "controller.current_limit_A": 0.3})
    p = controller_params(s)
    state = ctl.initial_state(p)
    peak = 0.0
    for _ in range(4000):
        state, out = ctl.step(p, state, np.full(3, Q0))
        peak = max(peak, float(np.max(np.abs(out.u))))
        assert np.all(np.abs(out.u) <= 0.3)
    assert peak == pytest.approx(0.3, abs=0.002)  # reached: the limit did clip


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (
            {"trajectory.amplitude_rad": 0.1, "trajectory.amplitude_A": 0.0},
            "trajectory.amplitude_rad: in open loop the excitation is a current: give "
            "amplitude_A",
        ),
        (
            {"controller.open_loop.window_rad": None},
            "controller.open_loop.window_rad: needed for an open-loop multisine",
        ),
        (
            {"controller.open_loop": None, "controller.pd": {"kp": 1.0, "kd": 0.1}},
            "trajectory.amplitude_A: a current excitation needs open_loop",
        ),
        ({"trajectory.amplitudes_A": [0.1, 0.2]}, "amplitudes_A: has 2 entries for 7"),
        ({"controller.open_loop.window_rad": 0.0}, "window_rad: must be > 0"),
    ],
)
def test_schema_refuses_an_excitation_in_the_wrong_unit_or_without_window(changes, message):
    with pytest.raises(ConfigError) as err:
        scenario(OPENLOOP, **changes)
    assert message in str(err.value)


def test_a_window_without_an_excitation_is_allowed_and_existing_open_loop_files_load():
    s = scenario("fig7a_estimation", **{"controller.open_loop.window_rad": 2.0})
    assert s.controller.open_loop.window_rad == 2.0
    assert scenario("fig7a_estimation").controller.open_loop.window_rad is None


class Events:
    def __init__(self):
        self.events: list[tuple[int, str, int]] = []
        self.cycles = 0

    def write_cycle(self, record, log_time_ns):
        self.cycles += 1

    def write_truth(self, record, log_time_ns):
        pass

    def write_event(self, level, message, log_time_ns):
        self.events.append((int(level), message, log_time_ns))


def test_simulate_stops_at_the_window_with_a_fault_event():
    s = scenario(OPENLOOP, **{"trajectory.amplitude_A": 0.1, "duration_s": 3.0})
    sink = Events()
    with pytest.raises(simulate.Stopped) as stop:
        simulate.run(s, sink, keep_trace=True)
    trip = stop.value.trip
    assert trip.kind == "position_window" and trip.node_id == 1
    assert str(stop.value).startswith("drive node 1: link 1 left the position window at cycle ")
    # the tripping cycle is neither recorded nor kept; everything before it is
    assert sink.cycles == trip.seq == len(stop.value.trace.t)
    q = stop.value.trace.cycle["q"]
    assert np.all(np.abs(q - Q0) <= 1.0)
    level, message, t_ns = sink.events[-1]
    assert (level, message, t_ns) == (4, f"FAULT: {trip.reason}", trip.seq * 1_000_000)
    assert trip.seq < s.n_cycles
