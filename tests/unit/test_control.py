"""The pure control core against closed forms: eq. (8), eq. (23), poles, consensus."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from dedc_hil import simulate
from dedc_hil.config import Scenario, from_mapping
from dedc_hil.control import consensus
from dedc_hil.control.link import LinkParams, tustin_tf, zoh_tf
from dedc_hil.control.trajectory import TrajectoryParams, reference
from tests.unit.helpers import EQ29, TABLE1, single_link

T = 0.001
P = np.polynomial.polynomial


def _mul(*polys):
    out = np.array([1.0])
    for p in polys:
        out = np.polymul(out, p)
    return out


def _add(a, b):
    return np.polyadd(a, b)


# The closed forms below are polynomials in z with poles at 0.9999 and 0.998: their double
# coefficients carry relative errors near 1e-7 in the response (the same loop evaluated in
# long double from those coefficients moves by that much). A one-sample modelling slip would
# differ by 1e-3, a discretisation change by 1e-2, so 1e-6 of the peak still pins the loop.
EXACT = 1e-6


def _dstep(num, den, n):
    """Response of a discrete TF (powers of z, highest first) to a unit step at k = 0."""
    _, (y,) = signal.dstep((num, den, T), n=n)
    return y[:, 0]


def _run(data: dict) -> simulate.Trace:
    return simulate.run(from_mapping(Scenario, data), keep_trace=True)


def _sampled_loop():
    """Discrete G (ZOH, current -> rad), G2 (ZOH, torque -> rad) and C (Tustin) of Table I."""
    link = LinkParams(**TABLE1)
    g = zoh_tf(*link.tf(), T)
    g2 = zoh_tf(np.array([1.0]), np.array([link.J, link.B, 0.0]), T)
    c = tustin_tf(np.array(EQ29["num"]), np.array(EQ29["den"]), T)
    return g, g2, c


def test_eq8_input_disturbance_matches_discrete_closed_form_and_continuous():
    # U = 0, compensation on: y / D_in = -G2 / (1 + C G) (eq. 8), sampled exactly.
    data = single_link()
    data["disturbances"] = [{"signal": "d_in", "kind": "step", "t_s": 0.0, "value": 0.02}]
    y = _run(data).cycle["q"][:, 0]
    (gn, gd), (g2n, g2d), (cn, cd) = _sampled_loop()
    # -G2/(1+CG) = -g2n cd gd / (g2d (cd gd + cn gn)) ; here gd == g2d so they cancel.
    num = -_mul(g2n, cd) * 0.02
    den = _add(_mul(cd, gd), _mul(cn, gn))
    expected = _dstep(num, den, len(y))
    np.testing.assert_allclose(y, expected, rtol=0, atol=EXACT * np.max(np.abs(expected)))

    # The continuous design of eq. (8) at 1 kHz: the same shape within 2 % of its peak.
    link = LinkParams(**TABLE1)
    g2c = (np.array([1.0]), np.array([link.J, link.B, 0.0]))
    cnum, cden = np.array(EQ29["num"]), np.array(EQ29["den"])
    gnum, gden = link.tf()
    cont_num = -_mul(g2c[0], cden) * 0.02
    cont_den = _add(_mul(cden, gden), _mul(cnum, gnum))
    t = np.arange(len(y)) * T
    _, y_cont = signal.step((cont_num, cont_den), T=t)
    peak = np.max(np.abs(y_cont))
    assert peak > 1e-4
    assert np.max(np.abs(y - y_cont)) < 0.02 * peak


def test_eq8_output_disturbance_matches_discrete_closed_form():
    # y / D_out = -1 / (1 + C G): the measured output jumps by -D_out and returns. The step
    # comes at 0.1 s, after the DE has taken the link's starting position as its own.
    k0 = 100
    data = single_link()
    data["disturbances"] = [{"signal": "d_out", "kind": "step", "t_s": k0 * T, "value": 5.0}]
    y = _run(data).cycle["q"][:, 0]
    (gn, gd), _, (cn, cd) = _sampled_loop()
    num = -_mul(cd, gd) * 5.0
    den = _add(_mul(cd, gd), _mul(cn, gn))
    expected = np.concatenate([np.zeros(k0), _dstep(num, den, len(y) - k0)])
    np.testing.assert_allclose(y, expected, rtol=0, atol=EXACT * 5.0)
    assert y[k0] == -5.0
    assert abs(y[-1]) < 0.1 * 5.0  # recovering (the slow pole at -0.125 takes seconds)


def test_eq23_shaping_error_matches_discrete_closed_form_and_continuous():
    # Plant Table I, desired model of Section VI-A.3, U = 1 A from t = 0. eq. (23):
    # E = G* U - y with E/U = (G* - G) / (1 + G C). Both G and G* hold an integrator, which
    # cancels against the one in 1/(1 + G C); it is divided out here, not left to rounding.
    desired = {"K": 0.1, "J": 0.001, "B": 0.003}
    data = single_link(desired_model=desired, open_loop={"current_A": 1.0})
    y = _run(data).cycle["q"][:, 0]
    n = len(y)
    t = np.arange(n) * T

    def open_loop_step(m):  # a constant current held exactly by the ZOH: closed form
        a = m["B"] / m["J"]
        return m["K"] / m["B"] * (t + np.expm1(-a * t) / a)

    # As a cascade: (G* - G) U exactly, then the sampled 1/(1 + G C). Multiplied out into one
    # polynomial pair the same closed form is worse conditioned (its poles crowd z = 1) and
    # moves by 4e-5 of the peak; the cascade agrees with the simulator to 6e-6.
    (gn, gd), _, (cn, cd) = _sampled_loop()
    w = open_loop_step(desired) - open_loop_step(TABLE1)
    _, e_expected = signal.dlsim((_mul(gd, cd), _add(_mul(gd, cd), _mul(gn, cn)), T), w)
    e_expected = e_expected[:, 0]
    e_sim = open_loop_step(desired) - y
    scale = np.max(np.abs(e_expected))
    assert scale > 1e-2
    np.testing.assert_allclose(e_sim, e_expected, rtol=0, atol=2e-5 * scale)

    # The continuous eq. (23) at 1 kHz: the same error within 2 % of its peak, and decaying.
    link, model = LinkParams(**TABLE1), LinkParams(**desired)
    a_s = np.array([link.J, link.B])
    b_s = np.array([model.J, model.B])
    cnum, cden = np.array(EQ29["num"]), np.array(EQ29["den"])
    e_num_c = _mul(_add(model.K * a_s, -link.K * b_s), cden)
    e_den_c = _mul(b_s, _add(_mul([1.0, 0.0], a_s, cden), link.K * cnum))
    _, e_cont = signal.step((e_num_c, e_den_c), T=t)
    assert np.max(np.abs(e_sim - e_cont)) < 0.02 * scale
    # y is being shaped into G* U; slowly, through the design's pole at -0.125 (PAPER.md)
    assert abs(e_sim[-1]) < 0.6 * scale and abs(e_sim[-1]) < abs(e_sim[n // 2])


def test_poles_of_one_plus_cg_are_the_papers():
    link = LinkParams(**TABLE1)
    gnum, gden = link.tf()
    cnum, cden = np.array(EQ29["num"]), np.array(EQ29["den"])
    char = _add(_mul(cden, gden), _mul(cnum, gnum))
    poles = np.sort_complex(np.roots(char / char[0]))
    expected = np.sort_complex(np.array([-2.0, -0.1253, -74.94 + 42.72j, -74.94 - 42.72j]))
    np.testing.assert_allclose(poles, expected, atol=0.01)
    # Sampled at 1 kHz (Tustin C, ZOH G): all inside |z| < 1, and mapped back by log(z)/T each
    # lands within 5 % of a continuous pole (Tustin's warping and the hold move them a little).
    (gn, gd), _, (cn, cd) = _sampled_loop()
    zpoles = np.roots(_add(_mul(cd, gd), _mul(cn, gn)))
    assert np.all(np.abs(zpoles) < 1.0)
    mapped = np.log(zpoles) / T
    for p in expected:
        assert np.min(np.abs(mapped - p)) < 0.05 * abs(p)


def test_d_hat_is_exactly_zero_with_matched_model_and_no_disturbance():
    # PD + consensus + DE on three identical Table I links following a move: nothing to estimate.
    data = single_link(
        open_loop=None,
        pd={"kp": 7.722, "kd": 0.7336},
        consensus={"graph": "complete", "kp": 400.0, "kv": 10.0},
    )
    data["plant"] = {"links": [dict(TABLE1)] * 3}
    data["trajectory"] = {"kind": "min_jerk", "q1_rad": 1.0, "t1_s": 1.0}
    trace = _run(data)
    assert np.all(trace.cycle["d_hat"] == 0.0)
    assert np.max(np.abs(trace.cycle["q"][-1] - 1.0)) < 1e-6


def test_de_cancels_input_disturbance_in_closed_loop():
    data = single_link(open_loop=None, pd={"kp": 7.722, "kd": 0.7336})
    data["duration_s"] = 40.0
    data["disturbances"] = [{"signal": "d_in", "kind": "step", "t_s": 0.5, "value": 0.02}]
    trace = _run(data)
    # Steady state: D_hat carries the whole load, D_in / K, and the position returns to 0.
    assert trace.cycle["d_hat"][-1, 0] == pytest.approx(0.02 / 0.0259, rel=1e-3)
    assert abs(trace.cycle["q"][-1, 0]) < 1e-3


def test_saturation_does_not_wind_up_the_estimator():
    # The load needs 0.772 A but the limit is 0.5 A: the link is dragged away, yet D_hat settles
    # at the true disturbance (not beyond), and when the load goes, the DE lets go at once.
    data = single_link(open_loop=None, pd={"kp": 7.722, "kd": 0.7336}, current_limit_A=0.5)
    data["duration_s"] = 60.0
    data["disturbances"] = [
        {"signal": "d_in", "kind": "pulse", "t_s": 0.5, "t_end_s": 30.0, "value": 0.02}
    ]
    trace = _run(data)
    d_hat = trace.cycle["d_hat"][:, 0]
    k_end = 30000
    assert trace.cycle["saturated"][k_end - 1, 0]
    assert d_hat[k_end - 1] == pytest.approx(0.02 / 0.0259, rel=2e-3)
    assert np.max(d_hat) < 0.02 / 0.0259 * 1.05
    assert not trace.cycle["saturated"][-1, 0]
    assert abs(trace.cycle["q"][-1, 0]) < 0.05


def test_de_states_stay_bounded_over_a_long_run():
    # 200 s of a sine with a load: the single-sub-model form keeps every internal state bounded.
    from dedc_hil.compose import controller_params
    from dedc_hil.control import controller as ctl

    data = single_link(open_loop=None, pd={"kp": 7.722, "kd": 0.7336})
    data["trajectory"] = {"kind": "sine", "amplitude_rad": 1.0, "freq_hz": 0.5}
    data["disturbances"] = [{"signal": "d_in", "kind": "step", "t_s": 0.0, "value": 0.02}]
    params = controller_params(from_mapping(Scenario, data))
    state = ctl.initial_state(params, np.zeros(1))
    from dedc_hil.plant.links import LinkBank

    bank = LinkBank(from_mapping(Scenario, data))
    peak = 0.0
    for k in range(200_000):
        m = bank.measure()
        state, out = ctl.step(params, state, m.y_rad, m.dq_rad_s)
        bank.apply(out.u)
        if k % 1000 == 0:
            s = state.de
            peak = max(peak, np.max(np.abs(s.model_q)), np.max(np.abs(s.c_x)))
    assert peak < 1e3


@pytest.mark.parametrize("missed", [1, 7, 50, 51, 500])
def test_catch_up_steps_through_skipped_cycles_with_the_measurement_held(missed):
    from dedc_hil.compose import controller_params
    from dedc_hil.control import controller as ctl

    data = single_link(open_loop=None, pd={"kp": 7.722, "kd": 0.7336})
    params = controller_params(from_mapping(Scenario, data))
    y, dq = np.array([0.3]), np.array([0.1])
    state = ctl.initial_state(params, np.zeros(1))
    for _ in range(10):
        state, _ = ctl.step(params, state, y, dq)
    caught = ctl.catch_up(params, state, state.k + missed, y, dq)
    assert caught.k == state.k + missed
    expect = state
    if missed <= ctl.CATCH_UP_MAX_CYCLES:  # stepped, commands discarded
        for _ in range(missed):
            expect, _ = ctl.step(params, expect, y, dq)
    np.testing.assert_array_equal(caught.de.model_q, expect.de.model_q)
    np.testing.assert_array_equal(caught.de.c_x, expect.de.c_x)
    if missed > ctl.CATCH_UP_MAX_CYCLES:  # only the reference's phase moves
        assert caught.z is state.z
    assert ctl.catch_up(params, state, state.k + missed, None).z is state.z


def test_laplacian_rows_sum_to_zero_for_every_graph():
    for graph in ("complete", "ring", "path", "none"):
        for n in (1, 2, 3, 5):
            lap = consensus.laplacian(consensus.adjacency(graph, n))
            np.testing.assert_array_equal(lap @ np.ones(n), np.zeros(n))
    a = np.array([[0, 1, 0], [1, 0, 2], [0, 2, 0]], dtype=float)
    lap = consensus.laplacian(a)
    np.testing.assert_array_equal(lap @ np.ones(3), np.zeros(3))
    assert lap[1, 1] == 3.0
    with pytest.raises(ValueError):
        consensus.adjacency(np.ones((2, 3)), 2)


def test_consensus_brings_double_integrators_to_agreement():
    lap = consensus.laplacian(consensus.adjacency("complete", 3))
    x = np.array([0.0, 1.0, -2.0])
    v = np.array([0.5, 0.0, 0.0])
    mean_x, mean_v = x.mean(), v.mean()
    dt = 1e-4
    for _ in range(50_000):  # 5 s
        a = consensus.consensus_accel(lap, 400.0, 10.0, x, v)
        v = v + a * dt
        x = x + v * dt
    assert np.ptp(x) < 1e-6 and np.ptp(v) < 1e-6
    # The complete graph keeps the mean velocity; the agreed state moves with it.
    assert v.mean() == pytest.approx(mean_v, abs=1e-9)
    assert x.mean() == pytest.approx(mean_x + mean_v * 5.0, abs=1e-3)


def test_min_jerk_reference_endpoints_and_peak_velocity():
    traj = TrajectoryParams(kind="min_jerk", q0_rad=0.0, q1_rad=1.0, t0_s=0.0, t1_s=1.0)
    assert reference(traj, 0.0) == (0.0, 0.0)
    assert reference(traj, 1.0) == (1.0, 0.0)
    assert reference(traj, 2.0) == (1.0, 0.0)
    q, dq = reference(traj, 0.5)
    assert q == pytest.approx(0.5) and dq == pytest.approx(1.875)
    h = 1e-6
    q1, _ = reference(traj, 0.3 + h)
    q0, _ = reference(traj, 0.3 - h)
    assert reference(traj, 0.3)[1] == pytest.approx((q1 - q0) / (2 * h), rel=1e-6)


def test_pd_gains_place_the_desired_poles():
    # Kp = 7.722, Kd = 0.7336 on G*: J s^2 + (B + K Kd) s + K Kp -> a double pole at -20.
    k, j, b = TABLE1["K"], TABLE1["J"], TABLE1["B"]
    # (a double pole is ill-conditioned as roots; compare the monic polynomial instead)
    char = np.array([j, b + k * 0.7336, k * 7.722]) / j
    np.testing.assert_allclose(char, [1.0, 40.0, 400.0], rtol=1e-4)
