"""`stepper.step_counts` on a Sample's tuples: link by link on Python numbers, and the numbers
of the elementwise numpy path (`from_counts`, then `step` on arrays) bit for bit.

The daemon hands the core the drives' counts as the frames gave them (a tuple of ints) and
keeps its counts per revolution as a tuple; `simulate` hands int arrays. Both must be the
arithmetic `replay` and a sweep do on arrays, to the last bit, through a wrap of the int32
register, a catch-up after skipped cycles and a measured velocity.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dedc_hil.compose import controller_params
from dedc_hil.control import stepper, units
from tests.unit.helpers import scenario

# 2500 lines, quadrature: not a power of two, so c * (2 pi / k) and c * 2 pi / k differ
ENCODER = {"drive.encoder_counts_per_rev": 10_000}
FIELDS = ("q", "dq", "q_ref", "dq_ref", "u_pd", "u_cons", "u_outer", "d_hat", "u", "saturated")


def _readings(cpr: np.ndarray, n_cycles: int) -> tuple[np.ndarray, np.ndarray]:
    """Raw int32 counts of a move whose link 1 crosses the register's wrap a third of the way
    in, and 0x606C."""
    t = np.arange(n_cycles)[:, None] * 1e-3
    y = np.array([-1.5707963, 0.3, 0.1]) + t * np.array([1.0, -0.5, 0.25])
    total = np.rint(y * (cpr / units.TWO_PI)).astype(np.int64)
    total[:, 0] += units.I32_MAX - total[n_cycles // 3, 0]
    velocity = np.rint(np.array([1.0, -0.5, 0.25]) * (cpr / units.TWO_PI)).astype(np.int64)
    return units.wrap_i32(total), np.broadcast_to(velocity, total.shape)


@pytest.mark.parametrize("measured_velocity", [False, True])
def test_step_counts_on_tuples_is_the_array_path_bit_for_bit(measured_velocity):
    sc = scenario("hil_fig9c", **ENCODER)
    p = controller_params(sc)
    if measured_velocity:
        p = dataclasses.replace(p, velocity_from_position=False)
    cpr = np.array([d.counts_per_link_rev for d in sc.drive_units()])
    raw, velocity = _readings(cpr, 900)
    assert (np.diff(raw[:, 0]) < units.I32_MIN).any()  # the register wrapped
    cycles = [k for k in range(900) if not 400 <= k < 403]  # three skipped: a catch-up
    on_tuples, on_arrays = stepper.Along(), stepper.Along()
    held = None
    for k in cycles:
        v = velocity[k] if measured_velocity else None
        on_tuples, out = stepper.step_counts(
            p,
            on_tuples,
            k,
            tuple(raw[k].tolist()),
            tuple(cpr.tolist()),
            None if v is None else tuple(v.tolist()),
        )
        held, y, dq = stepper.from_counts(held, raw[k], cpr, v)
        on_arrays, ref = stepper.step(p, on_arrays, k, y, dq)
        for name in FIELDS:
            assert out.values(name) == getattr(ref, name).tolist(), (k, name)
        assert out.values("target_torque") == ref.target_torque.tolist(), k
        assert on_tuples.core.z == on_arrays.core.z, k
    assert on_tuples.counts.total == held.total.tolist()


def test_counts_per_rev_as_an_array_a_tuple_or_one_number():
    """`units.per_link`: the daemon's tuple as it is, an array per link, one for all."""
    assert units.per_link((4096.0, 2048.0), 2) == (4096.0, 2048.0)
    assert units.per_link(np.array([4096.0, 2048.0]), 2) == (4096.0, 2048.0)
    assert units.per_link(np.float64(4096.0), 3) == (4096.0,) * 3
    assert units.per_link(4096, 2) == (4096, 4096)
    sc = scenario("hil_fig9c")
    p = controller_params(sc)
    cpr = np.array([d.counts_per_link_rev for d in sc.drive_units()])
    raw = (1000, -2000, 3000)
    _, a = stepper.step_counts(p, stepper.Along(), 0, raw, cpr)
    _, b = stepper.step_counts(p, stepper.Along(), 0, np.array(raw), tuple(cpr.tolist()))
    assert a.values("u") == b.values("u") and a.values("q") == b.values("q")
