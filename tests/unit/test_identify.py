"""Excitation references and the identification fit, against closed forms and exact plants."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import yaml

from dedc_hil.analysis import identify as idf
from dedc_hil.config import ConfigError, Plant, Trajectory, from_mapping, load_scenario
from dedc_hil.control.link import link_zoh, zoh_step
from dedc_hil.control.trajectory import (
    PRBS_PERIOD,
    TrajectoryParams,
    prbs_levels,
    reference,
    schroeder_phases,
)
from dedc_hil.resources import shipped

PERIOD_S = 0.001


def test_chirp_sweeps_its_frequency_range_and_holds_outside():
    traj = TrajectoryParams(
        kind="chirp",
        q0_rad=-0.5,
        amplitude_rad=0.2,
        f0_hz=1.0,
        f1_hz=5.0,
        t0_s=1.0,
        duration_s=4.0,
    )
    assert reference(traj, 0.5) == (-0.5, 0.0)
    assert reference(traj, 5.0) == (-0.5, 0.0)  # the sweep has ended: the hold
    t = np.arange(1.0, 5.0, 1e-4)
    q = np.array([reference(traj, x)[0] for x in t])
    dq = np.array([reference(traj, x)[1] for x in t])
    np.testing.assert_allclose(np.gradient(q, t)[5:-5], dq[5:-5], atol=2e-3)
    # instantaneous frequency from the zero crossings: f0 + (f1 - f0) tau / duration
    up = np.flatnonzero((q[:-1] + 0.5 < 0) & (q[1:] + 0.5 >= 0))
    f_measured = 1.0 / np.diff(t[up])
    tau_mid = 0.5 * (t[up][1:] + t[up][:-1]) - 1.0
    np.testing.assert_allclose(f_measured, 1.0 + tau_mid, rtol=0.02)


def test_prbs_is_a_maximal_length_sequence_and_seeded():
    a = prbs_levels(1)
    assert len(a) == PRBS_PERIOD == 32767
    assert set(a) == {-1, 1}
    assert a.count(1) == 16384 and a.count(-1) == 16383  # an m-sequence's balance
    b = prbs_levels(12345)
    assert b != a
    head = b[:40]  # another seed starts the same sequence elsewhere
    (shift,) = [k for k in range(PRBS_PERIOD) if (a + a)[k : k + 40] == head]
    assert b == a[shift:] + a[:shift]
    with pytest.raises(ValueError):
        prbs_levels(0)
    traj = TrajectoryParams(kind="prbs", q0_rad=0.1, amplitude_rad=0.05, clock_s=0.01, seed=1)
    for k in range(0, 3000, 7):  # cycle times as the controller computes them
        q, dq = reference(traj, k * PERIOD_S)
        assert dq == 0.0
        assert q == 0.1 + 0.05 * a[k // 10]


def test_multisine_schroeder_phases_and_crest_factor():
    np.testing.assert_allclose(
        schroeder_phases((1.0,) * 4), [-math.pi * k * (k - 1) / 4 for k in range(1, 5)]
    )
    freqs = tuple(float(f) for f in range(1, 11))
    traj = TrajectoryParams(kind="multisine", freqs_hz=freqs, amplitude_rad=0.1)
    zero = TrajectoryParams(
        kind="multisine", freqs_hz=freqs, amplitude_rad=0.1, phases_rad=(0.0,) * 10
    )
    t = np.arange(0.0, 1.0, 1e-4)
    q = np.array([reference(traj, x)[0] for x in t])
    q0 = np.array([reference(zero, x)[0] for x in t])
    crest = np.abs(q).max() / np.sqrt(np.mean(q**2))
    assert crest < 0.6 * np.abs(q0).max() / np.sqrt(np.mean(q0**2))
    np.testing.assert_allclose(np.mean(q**2), 10 * 0.1**2 / 2, rtol=1e-6)  # Parseval


def test_fade_in_starts_from_the_hold_without_a_jump():
    traj = TrajectoryParams(
        kind="multisine",
        q0_rad=-0.6,
        t0_s=0.5,
        fade_s=1.0,
        freqs_hz=(0.3, 1.1),
        amplitudes_rad=(0.2, 0.1),
    )
    assert reference(traj, 0.5) == (-0.6, 0.0)
    t = np.arange(0.4, 2.0, 1e-4)
    q = np.array([reference(traj, x)[0] for x in t])
    dq = np.array([reference(traj, x)[1] for x in t])
    np.testing.assert_allclose(np.gradient(q, t)[1:-1], dq[1:-1], atol=1e-3)
    assert np.max(np.abs(np.diff(q))) < 1e-4


@pytest.mark.parametrize(
    "data, problem",
    [
        ({"kind": "chirp", "f0_hz": 1.0, "f1_hz": 2.0}, "duration_s: needed for a chirp"),
        ({"kind": "prbs", "amplitude_rad": 0.1}, "clock_s: must be > 0"),
        ({"kind": "prbs", "clock_s": 0.01, "seed": 0}, "seed: must be >= 1"),
        ({"kind": "multisine"}, "freqs_hz: needs at least one"),
        (
            {"kind": "multisine", "freqs_hz": [1.0, 2.0], "amplitudes_rad": [0.1]},
            "amplitudes_rad: has 1 entries for 2",
        ),
        ({"kind": "multisine", "freqs_hz": [1.0, -2.0]}, "freqs_hz: must be > 0"),
    ],
)
def test_bad_excitation_is_one_line_naming_the_field(data, problem):
    with pytest.raises(ConfigError) as exc:
        from_mapping(Trajectory, data, "trajectory")
    assert problem in str(exc.value) and "\n" not in str(exc.value)


def test_window_weights_integrate_by_parts_exactly_on_a_polynomial():
    m = 200
    w2, w1, area = idf.window_weights(m, PERIOD_S)
    assert area.sum() == pytest.approx(1.0, rel=1e-12)
    t = np.arange(m + 1) * PERIOD_S
    q = 0.3 + 2.0 * t - 5.0 * t**2 + 7.0 * t**3
    # int phi'' q = int phi q''  and  int phi' q = - int phi q'  (the right sides by the
    # midpoint of each period; both rules err by about (T / W)^2 = 2.5e-5 relative at most)
    mid = t[:-1] + PERIOD_S / 2
    assert w2 @ q == pytest.approx(area @ (-10.0 + 42.0 * mid), rel=1e-5)
    assert w1 @ q == pytest.approx(-(area @ (2.0 - 10.0 * mid + 21.0 * mid**2)), rel=1e-5)


def _exact_plant(theta, u, q0_rad=-0.6, quantum_rad=0.0):
    """The emulator's discretisation of q'' = K/J u - B/J q' - mgl/J cos q, optionally
    quantised as an encoder would."""
    k_j, b_j, _, g_j = theta
    zoh = link_zoh(1.0, b_j, PERIOD_S)
    q = np.empty(u.shape[0])
    qk, dqk = q0_rad, 0.0
    for k in range(u.shape[0]):
        q[k] = qk
        qk, dqk = zoh_step(zoh, qk, dqk, k_j * u[k] - g_j * math.cos(qk))
    return np.round(q / quantum_rad) * quantum_rad if quantum_rad else q


def _excitation_current(n, seed=3):
    """A current that holds the link near -0.6 rad against gravity and shakes it."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * PERIOD_S
    u = 0.4 * np.sin(2 * np.pi * 0.7 * t) + 0.2 * np.sin(2 * np.pi * 2.3 * t + 1.0)
    return u + 0.05 * rng.standard_normal(n)


def _fit_open_loop(theta, n=8000, quantum_rad=0.0):
    u = _excitation_current(n)
    q = _exact_plant(theta, u, quantum_rad=quantum_rad)
    zeros = np.zeros((n, 1), dtype=bool)
    return idf.identify_arrays(np.arange(n), q[:, None], u[:, None], zeros, None, PERIOD_S)


def test_fit_recovers_an_exact_plant_and_its_free_run():
    theta = np.array([40.0, 3.0, 0.0, 150.0])  # a pendulum about -pi/2, driven
    r = _fit_open_loop(theta)
    f = r.links[0]
    assert f.problem is None, f.problem
    # c/J = 0 to 1e-5 1/s^2 (K/J u is some 20 rad/s^2): the quadrature error of the method
    np.testing.assert_allclose(f.theta, theta, rtol=1e-5, atol=1e-5)
    assert f.nrmse < 1e-3  # the start velocity is a central difference


def test_fit_with_encoder_quantisation_is_inside_its_interval():
    theta = np.array([40.0, 3.0, 0.0, 150.0])
    r = _fit_open_loop(theta, quantum_rad=2 * math.pi / 2**20)
    f = r.links[0]
    ci = f.ci95()
    for p, true in zip(idf.PARAMS, theta, strict=True):
        assert ci[p][0] <= true <= ci[p][1], (p, true, ci[p])
    assert abs(f.theta[0] / theta[0] - 1) < 1e-3 and abs(f.theta[1] / theta[1] - 1) < 1e-2


def test_k_gives_the_physical_parameters_and_a_plant_fragment():
    theta = np.array([40.0, 3.0, 0.0, 150.0])
    u = _excitation_current(8000)
    q = _exact_plant(theta, u)
    zeros = np.zeros((8000, 1), dtype=bool)
    r = idf.identify_arrays(
        np.arange(8000), q[:, None], u[:, None], zeros, None, PERIOD_S, K=[0.02], K_source="--K"
    )
    r.lever_m = [0.05]
    phys = r.links[0].physical()
    assert phys["J"] == pytest.approx(0.02 / 40.0, rel=1e-6)
    assert phys["B"] == pytest.approx(3.0 * 0.0005, rel=1e-5)
    assert phys["mgl_Nm"] == pytest.approx(150.0 * 0.0005, rel=1e-6)
    plant = from_mapping(Plant, yaml.safe_load(idf.plant_fragment(r))["plant"], "plant")
    (link,) = plant.links
    assert link.K == 0.02 and link.lever_m == 0.05 and link.coulomb_Nm == 0.0
    assert link.mass_kg * 9.80665 * 0.05 == pytest.approx(0.075, rel=1e-5)
    # the exact plant's c/J is the method's rounding, below its resolution (written as 0);
    # 1 s^-2 of negative friction, far outside the interval and the resolution, is refused
    f = r.links[0]
    assert 0 < abs(f.theta[2]) < f.resolution[2] < 1e-3 and f.ci95()["coulomb_over_J"][1] < 1
    f.theta[2] = -1.0
    with pytest.raises(ConfigError, match="link 1: coulomb_Nm = -0.0005 is negative beyond"):
        idf.plant_fragment(r)


def test_refusals_name_the_link_and_the_reason():
    n = 8000
    theta = np.array([40.0, 3.0, 0.0, 150.0])
    u = _excitation_current(n)
    moving = _exact_plant(theta, u)
    still = np.full(n, -0.6)
    q = np.column_stack((moving, still, moving))
    uu = np.column_stack((u, u, u))
    sat = np.zeros((n, 3), dtype=bool)
    sat[::10, 2] = True  # 10 % of the cycles at the limit
    r = idf.identify_arrays(np.arange(n), q, uu, sat, None, PERIOD_S)
    assert not r.ok
    a, b, c = r.links
    assert a.problem is None
    assert b.problem.startswith("link 2: never moved") and b.theta is None
    assert c.problem.startswith("link 3: current saturated in 10.0 %") and c.theta is None
    assert r.as_dict()["links"][1]["K_over_J"] is None  # no made-up numbers


def test_a_hold_is_refused_even_after_a_settling_transient():
    n = 8000
    theta = np.array([40.0, 30.0, 0.0, 150.0])  # damped: settles within 0.3 s
    u = np.full(n, 0.5)  # constant current: the link settles where gravity balances it
    q = _exact_plant(theta, u, q0_rad=-1.0)
    r = idf.identify_arrays(
        np.arange(n), q[:, None], u[:, None], np.zeros((n, 1), bool), None, PERIOD_S
    )
    assert r.links[0].problem.startswith("link 1: not excited"), r.links[0].problem


def test_gaps_and_held_samples_break_windows_instead_of_entering_the_fit():
    n = 8000
    theta = np.array([40.0, 3.0, 0.0, 150.0])
    u = _excitation_current(n)
    q = _exact_plant(theta, u)
    seq = np.arange(n)
    keep = np.ones(n, dtype=bool)
    keep[1000:1010] = False  # skipped cycles (a realtime overrun)
    missed = np.zeros((n, 1), dtype=bool)
    q_held = q.copy()
    q_held[3000:3005] = q[2999]  # held TPDOs: a value that is not a measurement
    missed[3000:3005] = True
    r = idf.identify_arrays(
        seq[keep],
        q_held[keep, None],
        u[keep, None],
        np.zeros((keep.sum(), 1), bool),
        missed[keep],
        PERIOD_S,
    )
    f = r.links[0]
    # c/J = 0 to 1e-5 1/s^2 (K/J u is some 20 rad/s^2): the quadrature error of the method
    np.testing.assert_allclose(f.theta, theta, rtol=1e-5, atol=1e-5)


def test_a_current_that_does_not_explain_the_motion_is_refused():
    """q from one current, u another (a drive that clipped, a swapped cable): K/J's interval
    reaches 0, and the link is refused rather than written as a plant."""
    n = 8000
    theta = np.array([40.0, 3.0, 0.0, 150.0])
    q = _exact_plant(theta, _excitation_current(n, seed=3))
    unrelated = 0.3 * np.random.default_rng(11).standard_normal(n)
    r = idf.identify_arrays(
        np.arange(n), q[:, None], unrelated[:, None], np.zeros((n, 1), bool), None, PERIOD_S
    )
    f = r.links[0]
    assert f.problem is not None and f.theta is None, f.theta
    assert f.problem.startswith("link 1: the current does not explain the motion (K/J ")


def test_a_drives_own_limit_comes_from_the_scenario_and_the_drives_bring_up_answer():
    """The emulator's plant limit, and a daemon's log's 0x6073 (per-mille of 0x6075, as the
    torque of that current over the full scale): 500 of 2 A is 1 A on link 2."""
    import json

    scenario = load_scenario(shipped("scenarios/hil_fig9c.yaml"))
    links = list(scenario.plant.links)
    links[2] = dataclasses.replace(links[2], current_limit_A=2.5)
    plant = dataclasses.replace(scenario.plant, links=tuple(links))
    scenario = dataclasses.replace(scenario, plant=plant)
    assert idf.drive_limits_A({}, scenario).tolist() == [math.inf, math.inf, 2.5]
    info = {
        "device_type": 0, "encoder_increments": 4096, "gear_motor_revs": None,
        "gear_shaft_revs": None, "max_current_per_mille": None, "max_torque_per_mille": None,
        "mode_display": 10, "motor_revolutions": 1, "rated_current_mA": 2000,
        "rated_torque_mNm": None,
    }  # fmt: skip
    drives = {str(n): {**info, "node_id": n} for n in (1, 2, 3)}
    drives["2"]["max_current_per_mille"] = 500
    metadata = {
        "drives": json.dumps(drives),
        "daemon_config": "drives: {node_ids: [1, 2, 3]}\n",
    }
    assert idf.drive_limits_A(metadata, scenario).tolist() == [math.inf, 1.0, 2.5]
