"""The folded core: one run on floats and B members on arrays give the same bits.

Every shipped scenario (PD or open loop, with or without consensus and DE, measured or
differenced velocity, the per-mille path, excitations) is stepped along its own simulated
measurements once as a single run (`controller.step`: floats, links unrolled), and as member
1 of a batch of three whose other members have other gains, J and K (`folded.step_batch`):
every output of every cycle must be equal, bit for bit; the reference must be
`trajectory.reference_from`'s. And a run of more links than
`folded.FLOAT_LINKS_MAX` (a batch of one, the consensus sum a stacked product) must give a
member the same bits in a batch of any size.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dedc_hil import simulate
from dedc_hil.compose import controller_params
from dedc_hil.config import load_scenario
from dedc_hil.control import controller as ctl
from dedc_hil.control import folded
from dedc_hil.control.trajectory import TrajectoryParams, reference_from
from dedc_hil.resources import shipped

SCENARIOS = sorted(p.name for p in shipped("scenarios").iterdir() if p.suffix == ".yaml")
CYCLES = 400
FIELDS = ("q_ref", "dq_ref", "u_pd", "u_cons", "u_outer", "d_hat", "u", "saturated")


def _measurements(scenario):
    """The (y, dq) the core saw in the scenario's first cycles (dq None where differenced)."""
    scenario = dataclasses.replace(scenario, duration_s=CYCLES * scenario.period_s)
    trace = simulate.run(scenario, keep_trace=True)
    return trace.cycle["q"], trace.cycle["dq"]


def _other(p: ctl.ControllerParams, scale: float) -> ctl.ControllerParams:
    """Another member: every per-link gain scaled (the DE's G* too)."""
    changes: dict = {"current_limit_A": p.current_limit_A * scale}
    if p.pd_kp is not None:
        changes.update(pd_kp=p.pd_kp * scale, pd_kd=p.pd_kd / scale)
    if p.accel_to_current is not None:
        changes["accel_to_current"] = p.accel_to_current * scale
    if p.de is not None:
        changes["de"] = dataclasses.replace(p.de, model_K=p.de.model_K * scale)
    return dataclasses.replace(p, **changes)


def _single(p, ys, dqs, differenced):
    state = ctl.initial_state(p, ys[0])
    outs = []
    for y, dq in zip(ys, dqs, strict=True):
        state, out = ctl.step(p, state, y, None if differenced else dq)
        outs.append(out)
    return outs, state


@pytest.mark.parametrize("name", SCENARIOS)
def test_a_member_of_a_batch_is_the_single_run_bit_for_bit(name):
    scenario = load_scenario(shipped(f"scenarios/{name}"))
    p = controller_params(scenario)
    ys, dqs = _measurements(scenario)
    differenced = p.velocity_from_position
    outs, state = _single(p, ys, dqs, differenced)
    for k, out in enumerate(outs):  # the reference: trajectory.reference_from's bits
        q_ref, dq_ref = reference_from(p.trajectory, k * p.period_s, state.start_q_rad)
        assert np.array_equal(out.q_ref, q_ref) and np.array_equal(out.dq_ref, dq_ref), k

    members = [_other(p, 1.3), p, _other(p, 0.7)]
    shift = np.array([0.01, 0.0, -0.02])[:, None]  # the others measure elsewhere
    y_all = ys[:, None, :] + shift  # (cycles, B, N)
    dq_all = np.repeat(dqs[:, None, :], 3, axis=1)
    starts = np.stack(
        [ctl.initial_state(m, y).start_q_rad for m, y in zip(members, y_all[0], strict=True)]
    )
    batch = folded.fold_batch(members, starts)
    z = folded.initial_batch_z(batch, y_all[0])
    # member 0 starts 0.01 rad from q0: its reference and, in the consensus, its own shift
    # of it (folded.OFFSETS) are taken off in both forms alike
    outs_0, _ = _single(members[0], y_all[:, 0, :], dqs, differenced)
    prev = None
    for k in range(len(ys)):
        dq = folded.velocity(batch.shape, prev, y_all[k], None if differenced else dq_all[k])
        z, got = folded.step_batch(batch, k, z, y_all[k], dq)
        prev = y_all[k]
        for b, want in ((1, outs[k]), (0, outs_0[k])):
            assert np.array_equal(dq[b], want.dq), (name, k, "dq")
            for field, value in zip(FIELDS, got[:8], strict=True):
                assert np.array_equal(value[b], getattr(want, field)), (name, k, field, b)
            if want.target_torque is not None:
                assert np.array_equal(got[8][b], want.target_torque), (name, k, "target")
    if p.de is not None:
        de = state.de
        assert np.array_equal(z[0][1], de.model_q) and np.array_equal(z[1][1], de.model_dq)
        assert np.array_equal(np.stack([c[1] for c in z[2]], axis=1), de.c_x)


def test_many_links_step_as_a_batch_of_one_whose_members_keep_their_bits_in_any_batch():
    # 20 links of fig9c (ring consensus): beyond FLOAT_LINKS_MAX the run is a batch of one and
    # the consensus sum a stacked product; a member's numbers must not depend on the batch
    # (its size, its place in it), so a sweep's row is still the run alone.
    scenario = load_scenario(shipped("scenarios/fig9c_consensus_de.yaml"))
    p3 = controller_params(scenario)
    n = 20
    assert n > folded.FLOAT_LINKS_MAX
    lap = np.diag(np.full(n, 2.0)) - np.roll(np.eye(n), 1, axis=1) - np.roll(np.eye(n), -1, axis=1)
    tile = lambda a: np.resize(a, n)  # noqa: E731
    de = dataclasses.replace(
        p3.de,
        model_K=tile(p3.de.model_K),
        model_J=tile(p3.de.model_J),
        model_zoh=type(p3.de.model_zoh)(
            *(tile(getattr(p3.de.model_zoh, f)) for f in ("phi_qv", "phi_vv", "gam_q", "gam_v"))
        ),
    )
    p = dataclasses.replace(
        p3,
        n_links=n,
        current_limit_A=tile(p3.current_limit_A),
        pd_kp=tile(p3.pd_kp),
        pd_kd=tile(p3.pd_kd),
        laplacian=lap,
        accel_to_current=tile(p3.accel_to_current),
        de=de,
    )
    assert ctl.initial_state(p).fold.batch is not None
    rng = np.random.default_rng(5)
    cycles = 200
    ys = np.cumsum(rng.normal(0.0, 1e-3, (cycles, n)), axis=0)
    dqs = rng.normal(0.0, 0.5, (cycles, n))
    alone, _ = _single(p, ys, dqs, False)
    for size in (2, 5, 17):
        scales = rng.uniform(0.5, 2.0, size)
        place = int(rng.integers(size))
        scales[place] = 1.0
        members = [p if m == place else _other(p, scale) for m, scale in enumerate(scales)]
        y_all = np.repeat(ys[:, None, :], size, axis=1)
        dq_all = np.repeat(dqs[:, None, :], size, axis=1)
        starts = np.stack([ctl.initial_state(m, ys[0]).start_q_rad for m in members])
        batch = folded.fold_batch(members, starts)
        z = folded.initial_batch_z(batch, y_all[0])
        for k in range(cycles):
            z, got = folded.step_batch(batch, k, z, y_all[k], dq_all[k])
            for field, value in zip(FIELDS, got[:8], strict=True):
                assert np.array_equal(value[place], getattr(alone[k], field)), (size, k, field)


@pytest.mark.parametrize("rated", [None, 2.0])
def test_the_stop_ramps_limit_is_the_laws(rated):
    # controller.limit_command (the daemon's stop ramp) spells the law's limit and per-mille
    # path in numpy: an open loop commanding exactly these currents must agree bit for bit.
    u_cmd = np.array([0.0, 0.0011, 0.003, -0.003, 1.2345, 7.9999, 8.0, 8.0004, -9.0, 70.0])
    n = len(u_cmd)
    p = ctl.ControllerParams(
        n_links=n,
        period_s=0.001,
        trajectory=TrajectoryParams(kind="hold"),
        current_limit_A=np.full(n, 8.0) * np.linspace(0.5, 1.0, n),
        open_loop_A=u_cmd,
        rated_current_A=None if rated is None else np.full(n, rated),
    )
    state = ctl.initial_state(p, np.zeros(n))
    _, out = ctl.step(p, state, np.zeros(n), np.zeros(n))
    u, saturated, target = ctl.limit_command(p, u_cmd)
    assert np.array_equal(out.u, u) and np.array_equal(out.saturated, saturated)
    assert saturated.any() and not saturated.all()
    if rated is None:
        assert out.target_torque is None and target is None
    else:
        assert np.array_equal(out.target_torque, target) and target.dtype == np.int64
