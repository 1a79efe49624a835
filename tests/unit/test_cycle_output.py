"""`CycleOutput` on the float path: the step's own numbers, arrays made only when read.

The daemon's cycle takes the numbers as lists (`values`): its command, its control checks and
the recorder's encoding. They must be the arrays' values bit for bit, and taking them must
not make the arrays (that was a quarter of the step for three links, issue 14).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from dedc_hil.compose import control_limits, controller_params
from dedc_hil.control import controller as ctl
from dedc_hil.control import stepper, supervision, units
from dedc_hil.recorder.encoding import encode_cycle, encode_cycle_of
from tests.unit.helpers import cycle_output, scenario

FIELDS = ctl.CycleOutput._fields


def _outputs(n_cycles: int = 600) -> list[ctl.CycleOutput]:
    """hil_fig9c's first cycles (the move, DE and consensus on, drive quantised) from the
    counts an encoder would give of a slowly moving arm."""
    sc = scenario("hil_fig9c")
    p = controller_params(sc)
    cpr = np.array([d.counts_per_link_rev for d in sc.drive_units()])
    along, outs = stepper.Along(), []
    for k in range(n_cycles):
        y = np.array([-1.5707963, 0.3, 0.1]) + 1e-3 * k * np.array([1.0, -0.5, 0.25])
        along, out = stepper.step_counts(p, along, k, units.rad_to_counts(y, cpr), cpr)
        outs.append(out)
    return outs


def test_the_float_paths_numbers_are_the_arrays_values_bit_for_bit():
    outs = _outputs()
    for out in outs:
        lists = {name: out.values(name) for name in FIELDS}
        assert out._arrays is None  # no array made by taking the numbers
        for name in FIELDS:
            a = getattr(out, name)
            assert lists[name] == a.tolist(), name
            kind = {"saturated": bool, "target_torque": int}.get(name, float)
            assert all(type(v) is kind for v in lists[name]), name
        assert out.q.dtype == np.float64 and out.target_torque.dtype == np.int64
    q = outs[-1].values("q")
    q.append(99.0)  # a caller's list is its own: the core's state keeps the positions
    assert outs[-1].values("q") == outs[-1].q.tolist()


def test_the_cycle_record_from_the_numbers_is_the_one_from_the_arrays():
    """The recorder's thread encodes from `values`; the bytes are those of the arrays' record."""
    for k, out in enumerate(_outputs(200)):
        payload = encode_cycle_of(k, k * 0.001, out, late_us=12.5)
        assert out._arrays is None
        old = {"seq": k, "t": k * 0.001}
        old.update({name: getattr(out, name).tolist() for name in FIELDS[:-1]})
        old["late_us"] = 12.5
        assert payload == encode_cycle(old)
        assert list(json.loads(payload))[:12] == ["seq", "t", *FIELDS[:-1]]


def test_the_control_checks_make_no_array_and_trip_as_before():
    sc = scenario("hil_fig9c")
    limits = control_limits(sc, (1, 2, 3), "quick_stop", 0.5, 0.5)
    sat_run = supervision.no_saturation(3)
    for k, out in enumerate(_outputs(100)):
        sat_run, trip = supervision.check_control(limits, sat_run, k, out)
        assert trip is None and out._arrays is None
    assert sat_run == (0, 0, 0)


def test_a_position_that_is_not_a_number_trips_the_following_error():
    limits = supervision.control_limits(
        node_ids=(4, 5, 6),
        reaction="quick_stop",
        period_s=0.001,
        max_following_error_rad=0.5,
        max_saturated_s=None,
        has_pd=True,
    )

    def trip_of(q):
        return supervision.check_control(limits, (0, 0, 0), 3, cycle_output(q, [0.0] * 3))[1]

    assert (trip_of([0.0, 0.9, np.nan]).node_id, trip_of([0.0, 0.9, 0.7]).node_id) == (6, 5)
    assert trip_of([0.0, 0.9, 0.7]).kind == "following_error"  # NaN first, then the furthest
    assert trip_of([0.0, 0.5, -0.5]) is None  # at the limit is within it


def test_the_saturation_trip_names_the_first_link_of_the_longest_run():
    limits = supervision.control_limits(
        node_ids=(4, 5, 6),
        reaction="quick_stop",
        period_s=0.001,
        max_following_error_rad=None,
        max_saturated_s=0.003,  # 3 cycles
        has_pd=True,
    )
    at_limit = cycle_output([0.0] * 3, [0.0] * 3, (False, True, True), u=(0.0, 2.5, -2.5))
    sat_run = (0, 2, 2)
    sat_run, trip = supervision.check_control(limits, sat_run, 9, at_limit)
    assert sat_run == (0, 3, 3) and trip is None  # 3 cycles at the limit are allowed
    sat_run, trip = supervision.check_control(limits, sat_run, 10, at_limit)
    assert sat_run == (0, 4, 4)
    assert (trip.kind, trip.node_id, trip.seq) == ("saturation", 5, 10)
    assert trip.reason.startswith("drive node 5: current at the limit (2.5 A) for 4 cycles")
    released = cycle_output([0.0] * 3, [0.0] * 3, (False, False, True))
    assert supervision.check_control(limits, (0, 3, 3), 11, released)[0] == (0, 0, 4)


@pytest.mark.filterwarnings("ignore:invalid value encountered in cast:RuntimeWarning")
def test_a_torque_that_is_not_a_number_is_as_the_array_has_it():
    """Never from a finite law; if it were, the list is the int64 array's, not an exception."""
    flat = (0.0,) * 8 + (float("nan"),)
    out = ctl.CycleOutput.of_floats([0.0], flat, (False,), quantised=True)
    assert out.values("target_torque") == np.array([np.nan]).astype(np.int64).tolist()


@pytest.mark.parametrize("quantised", [True, False])
def test_an_output_made_of_arrays_gives_their_values(quantised):
    """The batch path and the tests build outputs from arrays: `values` is their tolist."""
    rng = np.random.default_rng(1)
    arrays = [rng.standard_normal(4) for _ in range(9)]
    torque = rng.integers(-1000, 1000, 4) if quantised else None
    out = ctl.CycleOutput(*arrays, rng.random(4) < 0.5, torque)
    for name in FIELDS:
        a = getattr(out, name)
        assert out.values(name) == (None if a is None else a.tolist())
