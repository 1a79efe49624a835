"""`physics.step` skips the terms a bank does not have (no current limit, gravity load,
Coulomb friction or current lag). It must give the bits of the full expression, which every
logged figure, the truth logs and the lockstep HIL = simulate identity were made with.

The reference below is the full expression as `step` had it before the skipping (one numpy
operation per term, always). Random banks mix links with and without each term; states and
inputs include -0.0, whose sign the full expression's ``+ 0.0`` terms clear.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dedc_hil.config import PlantLink
from dedc_hil.control.link import zoh_step
from dedc_hil.plant import physics


def full_step(model, state, i_cmd_A, d_in_Nm, extra_mass_kg=None):
    i_cmd = np.clip(i_cmd_A, -model.current_limit_A, model.current_limit_A)
    tau_ext = -np.asarray(d_in_Nm, dtype=np.float64)
    if model.mass_kg.any() or (extra_mass_kg is not None and extra_mass_kg.any()):
        extra = np.zeros(model.n_links) if extra_mass_kg is None else extra_mass_kg
        tau_ext = tau_ext - physics.load_torque_Nm(model, state.q_rad, extra)
    dev_A = np.where(model.decay > 0, state.i_A - i_cmd, 0.0)
    if model.coulomb_Nm.any():
        tau_ext = tau_ext - physics._coulomb(model, state, i_cmd + dev_A, tau_ext)
    accel = (model.K * i_cmd + tau_ext) / model.J
    q, dq = zoh_step(model.zoh, state.q_rad, state.dq_rad_s, accel)
    q = q + model.lag_q * dev_A
    dq = dq + model.lag_v * dev_A
    return physics.PlantState(q_rad=q, dq_rad_s=dq, i_A=i_cmd + dev_A * model.decay)


def value(scale: float):
    return st.one_of(
        st.just(0.0), st.just(-0.0), st.floats(-scale, scale, allow_nan=False, width=64)
    )


link = st.builds(
    PlantLink,
    K=st.floats(0.01, 1.0),
    J=st.floats(1e-4, 1e-2),
    B=st.one_of(st.just(0.0), st.floats(0.0, 0.1)),
    mass_kg=st.one_of(st.just(0.0), st.floats(0.0, 2.0)),
    lever_m=st.one_of(st.just(0.0), st.floats(0.0, 0.5)),
    coulomb_Nm=st.one_of(st.just(0.0), st.floats(0.0, 0.05)),
    current_limit_A=st.one_of(st.none(), st.floats(0.5, 10.0)),
    current_tau_s=st.one_of(st.just(0.0), st.floats(1e-4, 1e-2)),
)


@st.composite
def cases(draw):
    links = draw(st.lists(link, min_size=1, max_size=5))
    n = len(links)
    vec = lambda scale: np.array(draw(st.lists(value(scale), min_size=n, max_size=n)))  # noqa: E731
    state = physics.PlantState(q_rad=vec(3.0), dq_rad_s=vec(30.0), i_A=vec(12.0))
    extra = draw(st.one_of(st.none(), st.just(np.zeros(n)), st.builds(lambda: vec(1.0) ** 2)))
    return links, state, vec(12.0), vec(0.5), extra


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.tobytes() == b.tobytes()  # -0.0 is not 0.0 here


@settings(max_examples=600, deadline=None)
@given(cases(), st.integers(1, 5))
def test_step_has_the_bits_of_the_full_expression(case, n_steps):
    links, state, i_cmd, d_in, extra = case
    model = physics.make_plant(links, 1e-3)
    ours = theirs = state
    for _ in range(n_steps):
        ours = physics.step(model, ours, i_cmd, d_in, extra)
        theirs = full_step(model, theirs, i_cmd, d_in, extra)
        for name in ("q_rad", "dq_rad_s", "i_A"):
            assert same_bits(getattr(ours, name), getattr(theirs, name)), name


def test_the_flags_say_what_the_links_have():
    ideal = PlantLink(K=0.03, J=5e-4, B=1e-3)
    model = physics.make_plant([ideal, ideal], 1e-3)
    assert not (model.limited or model.loaded or model.sticky or model.lagging)
    real = PlantLink(
        K=0.03, J=5e-4, B=1e-3, mass_kg=0.2, lever_m=0.1, coulomb_Nm=0.01,
        current_limit_A=5.0, current_tau_s=1e-3,
    )  # fmt: skip
    model = physics.make_plant([ideal, real], 1e-3)
    assert model.limited and model.loaded and model.sticky and model.lagging


def test_wrap_i32_is_the_residue_over_the_whole_int64_range():
    """`units.wrap_i32` casts through int32; the register's definition is the residue."""
    from dedc_hil.control import units

    rng = np.random.default_rng(32)
    ends = (units.I32_MIN, units.I32_MAX, 0, 1 << 32, -(1 << 33))
    edges = [e + d for e in ends for d in range(-3, 4)]
    c = np.concatenate([
        rng.integers(-(1 << 62), 1 << 62, 100_000), np.array(edges), np.array([2**63 - 1, -(2**63)])
    ])  # fmt: skip
    residue = (c - units.I32_MIN) % units.I32_SPAN + units.I32_MIN
    wrapped = units.wrap_i32(c)
    assert wrapped.dtype == np.int64 and np.array_equal(wrapped, residue)
    assert units.wrap_i32(1 << 31) == units.I32_MIN and np.ndim(units.wrap_i32(5)) == 0
