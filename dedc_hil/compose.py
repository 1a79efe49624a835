"""Scenario (validated config) -> the core's parameter values. No I/O."""

from __future__ import annotations

import numpy as np

from dedc_hil.config import ModelParams, Scenario, per_link
from dedc_hil.control import units
from dedc_hil.control.consensus import adjacency, laplacian
from dedc_hil.control.controller import ControllerParams
from dedc_hil.control.de import make_de
from dedc_hil.control.link import LinkParams
from dedc_hil.control.trajectory import TrajectoryParams


def desired_models(scenario: Scenario) -> tuple[LinkParams, ...]:
    part = scenario.controller_part()
    dm = part.controller.desired_model
    models = dm if isinstance(dm, tuple) else (dm,) * part.n_links
    return tuple(LinkParams(K=m.K, J=m.J, B=m.B) for m in models)


def _vec(value, n: int) -> np.ndarray:
    return np.array(per_link(value, n), dtype=np.float64)


def controller_params(scenario: Scenario) -> ControllerParams:
    """The core's parameters from the scenario's controller part (the plant is not read)."""
    part = scenario.controller_part()
    n = part.n_links
    c = part.controller
    models = desired_models(scenario)
    traj = part.trajectory
    kwargs: dict = {}
    if c.pd is not None:
        kwargs["pd_kp"] = np.full(n, c.pd.kp)
        kwargs["pd_kd"] = np.full(n, c.pd.kd)
    else:
        kwargs["open_loop_A"] = _vec(c.open_loop.current_A, n)
    if c.consensus is not None:
        kwargs["laplacian"] = laplacian(adjacency(_graph(c.consensus.graph), n))
        kwargs["consensus_kp"] = c.consensus.kp
        kwargs["consensus_kv"] = c.consensus.kv
    kwargs["accel_to_current"] = np.array([m.J / m.K for m in models])
    if c.de is not None:
        kwargs["de"] = make_de(models, np.array(c.de.C.num), np.array(c.de.C.den), part.period_s)
        kwargs["compensate"] = c.de.compensate
    if part.drive is not None:
        kwargs["rated_current_A"] = np.array([d.rated_current_A for d in part.drive])
        kwargs["velocity_from_position"] = True
        kwargs["position_quantum_rad"] = np.array(
            [units.TWO_PI / d.encoder_counts_per_rev for d in part.drive]
        )
    kwargs["start_from_measured"] = not part.start.require_q0
    return ControllerParams(
        n_links=n,
        period_s=part.period_s,
        trajectory=TrajectoryParams(
            kind=traj.kind,
            q0_rad=traj.q0_rad,
            q1_rad=traj.q1_rad,
            t0_s=traj.t0_s,
            t1_s=traj.t1_s,
            amplitude_rad=traj.amplitude_rad,
            freq_hz=traj.freq_hz,
            f0_hz=traj.f0_hz,
            f1_hz=traj.f1_hz,
            duration_s=traj.duration_s,
            fade_s=traj.fade_s,
            clock_s=traj.clock_s,
            seed=traj.seed,
            freqs_hz=traj.freqs_hz,
            amplitudes_rad=traj.amplitudes_rad,
            phases_rad=traj.phases_rad,
        ),
        current_limit_A=_vec(c.current_limit_A, n),
        **kwargs,
    )


def _graph(graph):
    return np.array(graph, dtype=np.float64) if isinstance(graph, tuple) else graph


__all__ = ["controller_params", "desired_models", "ModelParams"]
