"""The plant physics (dedc_hil.plant: LinkBank over physics.py) against closed forms of the link.

Link: ``J q'' + B q' = K i - tau`` held constant over each period (ZOH). From rest at q0 with
constant current i and constant load torque tau, with ``a = (K i - tau) / B`` and
``p = B / J``:

    dq(t) = a (1 - exp(-p t))
    q(t)  = q0 + a (t - (1 - exp(-p t)) / p)

and for B = 0: ``q(t) = q0 + (K i - tau) t^2 / (2 J)``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dedc_hil.config import Scenario, from_mapping
from dedc_hil.control import units
from dedc_hil.plant.links import LinkBank
from dedc_hil.plant.physics import G_M_S2
from tests.unit.helpers import TABLE_II


def scenario(links=None, period_s=0.001, drive=None, disturbances=()) -> Scenario:
    links = links if links is not None else TABLE_II
    return from_mapping(
        Scenario,
        {
            "name": "plant test",
            "period_s": period_s,
            "duration_s": 1.0,
            "plant": {"links": list(links)},
            "controller": {
                "desired_model": {"K": 0.0259, "J": 0.0005, "B": 0.001},
                "current_limit_A": 10.0,
                "open_loop": {"current_A": 0.0},
            },
            "trajectory": {"kind": "hold"},
            "disturbances": list(disturbances),
            "drive": drive,
        },
    )


def closed_form(K, J, B, i, t, q0=0.0, tau=0.0):
    t = np.asarray(t, dtype=float)
    if B == 0:
        acc = (K * i - tau) / J
        return q0 + 0.5 * acc * t**2, acc * t
    a = (K * i - tau) / B
    p = B / J
    return q0 + a * (t - (1.0 - np.exp(-p * t)) / p), a * (1.0 - np.exp(-p * t))


def run_steps(bank: LinkBank, i_A, n: int):
    q, dq = [], []
    for _ in range(n + 1):
        m = bank.measure()
        q.append(m.y_rad.copy())
        dq.append(m.dq_rad_s.copy())
        bank.apply(np.asarray(i_A, dtype=float))
    return np.array(q), np.array(dq)


@pytest.mark.parametrize("period_s", [0.001, 0.0005, 0.01])
def test_current_step_matches_closed_form_to_1e9(period_s):
    bank = LinkBank(scenario(period_s=period_s))
    i = np.array([0.5, -0.8, 1.2])
    n = int(round(1.0 / period_s))
    q, dq = run_steps(bank, i, n)
    t = np.arange(n + 1) * period_s
    for j, link in enumerate(TABLE_II):
        q_cf, dq_cf = closed_form(link["K"], link["J"], link["B"], i[j], t)
        assert np.max(np.abs(q[:, j] - q_cf)) < 1e-9
        assert np.max(np.abs(dq[:, j] - dq_cf)) < 1e-9
    assert abs(q[-1, 0]) > 1.0  # the test moved the link a long way, not a few ulps


def test_double_integrator_without_friction():
    link = {"K": 0.02, "J": 0.0004, "B": 0.0}
    bank = LinkBank(scenario(links=[link]))
    q, dq = run_steps(bank, [0.3], 500)
    t = np.arange(501) * 0.001
    q_cf, dq_cf = closed_form(0.02, 0.0004, 0.0, 0.3, t)
    assert np.max(np.abs(q[:, 0] - q_cf)) < 1e-9
    assert np.max(np.abs(dq[:, 0] - dq_cf)) < 1e-9


def test_step_that_starts_late_is_the_closed_form_shifted():
    bank = LinkBank(scenario())
    n0, n = 137, 600
    for _ in range(n0):
        bank.apply(np.zeros(3))
    assert bank.measure().y_rad.tolist() == [0.0, 0.0, 0.0]
    q, _ = run_steps(bank, [1.0, 1.0, 1.0], n)
    t = np.arange(n + 1) * 0.001
    for j, link in enumerate(TABLE_II):
        q_cf, _ = closed_form(link["K"], link["J"], link["B"], 1.0, t)
        assert np.max(np.abs(q[:, j] - q_cf)) < 1e-9


def test_truth_record_holds_state_at_tk_and_input_over_the_period():
    bank = LinkBank(scenario())
    rec0 = bank.apply(np.array([0.1, 0.2, 0.3]))
    rec1 = bank.apply(np.array([0.0, 0.0, 0.0]))
    assert (rec0.k, rec0.t) == (0, 0.0)
    assert rec1.k == 1 and rec1.t == pytest.approx(0.001)
    assert rec0.q.tolist() == [0.0, 0.0, 0.0]
    assert rec0.i.tolist() == [0.1, 0.2, 0.3]
    link = TABLE_II[0]
    q1, _ = closed_form(link["K"], link["J"], link["B"], 0.1, 0.001)
    assert rec1.q[0] == pytest.approx(q1, abs=1e-15)
    assert set(rec0.as_dict()) == {"t", "q", "dq", "i", "d_in", "d_out"}


# -- quantisation and wrap-around -----------------------------------------------------------


def test_encoder_quantisation_is_the_nearest_count():
    cpr = 4096
    drive = {"encoder_counts_per_rev": cpr, "rated_current_A": 2.0}
    bank = LinkBank(scenario(drive=drive))
    i = np.array([0.05, 0.05, 0.05])
    n = 400
    t = np.arange(n + 1) * 0.001
    counts = []
    for _ in range(n + 1):
        counts.append(bank.measure().counts.copy())
        bank.apply(i)
    counts = np.array(counts)
    for j, link in enumerate(TABLE_II):
        q_cf, _ = closed_form(link["K"], link["J"], link["B"], 0.05, t)
        exact = q_cf * cpr / (2 * math.pi)
        assert np.max(np.abs(counts[:, j] - exact)) <= 0.5 + 1e-9
        # one count is 2 pi / 4096 rad: the reading is a step function of the true angle
        assert np.all(counts[:, j] == np.rint(exact).astype(np.int64))
    assert counts.dtype == np.int64 and len(np.unique(counts[:, 2])) > 10


def test_position_wraps_like_an_int32_register_and_unwraps():
    cpr = 1 << 20  # 1 Mi increments per revolution: 2**31 increments are 2048 revolutions
    q0 = (2**31 - 2000) * 2 * math.pi / cpr  # 2000 increments below the top of the register
    link = {"K": 0.05, "J": 0.0004, "B": 0.001, "q0_rad": q0}
    bank = LinkBank(
        scenario(links=[link], drive={"encoder_counts_per_rev": cpr, "rated_current_A": 1.0})
    )
    unwrap = units.PositionUnwrapper(1)
    raw, unwrapped, truth = [], [], []
    for _ in range(300):
        m = bank.measure()
        raw.append(int(m.counts[0]))
        unwrapped.append(int(unwrap.update(m.counts)[0]))
        truth.append(m.y_rad[0])
        bank.apply(np.array([1.0]))
    raw = np.array(raw)
    assert raw.min() >= -(2**31) and raw.max() <= 2**31 - 1
    assert raw[0] == 2**31 - 2000
    assert raw[-1] < 0  # wrapped past +2**31 - 1 to the negative end
    wrapped_at = int(np.argmax(raw < 0))
    assert raw[wrapped_at - 1] > 2**31 - 100_000 and raw[wrapped_at] < -(2**31) + 100_000
    exact = np.rint(np.array(truth) * cpr / (2 * math.pi)).astype(np.int64)
    assert np.array_equal(np.array(unwrapped), exact)  # multi-turn position recovered
    assert np.array_equal(units.wrap_i32(exact), raw)


def test_output_disturbance_and_glitch_offset_reach_the_reading_only():
    drive = {"encoder_counts_per_rev": 4096, "rated_current_A": 2.0}
    dist = [{"signal": "d_out", "kind": "step", "t_s": 0.0, "value": 0.01}]
    bank = LinkBank(scenario(drive=drive, disturbances=dist))
    m = bank.measure()
    assert np.allclose(m.y_rad, -0.01) and np.array_equal(bank.state.q_rad, np.zeros(3))
    base = m.counts.copy()
    bank.encoder_offset_counts = np.array([0, 500, 0])
    assert (bank.measure().counts - base).tolist() == [0, 500, 0]


# -- gravity load ---------------------------------------------------------------------------


@pytest.mark.parametrize("mass_kg", [0.0, 0.165, 0.279])  # the paper's experiment (kgf)
def test_gravity_load_holding_current_keeps_the_lever_level(mass_kg):
    K, lever = 0.0459, 0.1
    link = {"K": K, "J": 0.0003, "B": 0.001, "mass_kg": mass_kg, "lever_m": lever}
    bank = LinkBank(scenario(links=[link]))
    i_hold = mass_kg * G_M_S2 * lever / K
    q, dq = run_steps(bank, [i_hold], 1000)
    assert np.max(np.abs(q)) < 1e-12 and np.max(np.abs(dq)) < 1e-12
    assert bank.load_torque_Nm()[0] == pytest.approx(mass_kg * G_M_S2 * lever)


@pytest.mark.parametrize("mass_kg", [0.165, 0.279])
def test_gravity_load_first_period_is_the_zoh_of_the_load_torque(mass_kg):
    K, J, B, lever = 0.0459, 0.0003, 0.001, 0.1
    link = {"K": K, "J": J, "B": B, "mass_kg": mass_kg, "lever_m": lever}
    bank = LinkBank(scenario(links=[link]))
    bank.apply(np.array([0.0]))
    tau = mass_kg * G_M_S2 * lever  # m g l cos(0), held over [0, T)
    q1, dq1 = closed_form(K, J, B, 0.0, 0.001, tau=tau)
    assert bank.state.q_rad[0] == pytest.approx(q1, abs=1e-12)
    assert bank.state.dq_rad_s[0] == pytest.approx(dq1, abs=1e-12)
    assert q1 < 0  # it falls


def test_gravity_load_settles_hanging_down():
    # No current: the lever falls and, with friction, comes to rest hanging (q = -pi/2).
    link = {"K": 0.0459, "J": 0.0003, "B": 0.004, "mass_kg": 0.165, "lever_m": 0.05}
    bank = LinkBank(scenario(links=[link]))
    for _ in range(40000):
        bank.apply(np.array([0.0]))
    assert bank.state.q_rad[0] == pytest.approx(-math.pi / 2, abs=1e-3)


def test_mass_from_the_disturbance_schedule_adds_to_the_link():
    link = {"K": 0.0459, "J": 0.0003, "B": 0.001, "lever_m": 0.1}
    dist = [{"signal": "mass", "kind": "step", "t_s": 0.0, "value": 0.279}]
    bank = LinkBank(scenario(links=[link], disturbances=dist))
    assert bank.load_torque_Nm()[0] == pytest.approx(0.279 * G_M_S2 * 0.1)


# -- the drive's current limit --------------------------------------------------------------


def test_current_limit_clips_the_applied_current():
    link = dict(TABLE_II[0], current_limit_A=0.5)
    bank = LinkBank(scenario(links=[link]))
    rec = bank.apply(np.array([2.0]))
    assert rec.i.tolist() == [0.5]
    q1, _ = closed_form(link["K"], link["J"], link["B"], 0.5, 0.001)
    assert bank.state.q_rad[0] == pytest.approx(q1, abs=1e-15)


def test_per_mille_path_is_exact():
    """What the drive applies for target n is n * I_rated / 1000, the same float as the core's."""
    n = np.array([-1000, 0, 1, 333, 32767])
    i = units.per_mille_to_current(n, 2.0)
    assert i.tolist() == [x * 2.0 / 1000.0 for x in n.tolist()]
    assert units.current_to_per_mille(i, 2.0).tolist() == n.tolist()
