"""Scenario (validated config) -> the core's parameter values. No I/O."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from dedc_hil.config import ConfigError, ModelParams, Scenario, per_link
from dedc_hil.control import supervision, units
from dedc_hil.control.consensus import adjacency, laplacian
from dedc_hil.control.controller import ControllerParams
from dedc_hil.control.de import make_de
from dedc_hil.control.link import LinkParams
from dedc_hil.control.trajectory import TrajectoryParams
from dedc_hil.fieldbus.profile import resolve_units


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
        drive = [resolve_units(d, "scenario: drive") for d in part.drive]
        # The core quantises u to per-mille of this current: the current of target torque
        # 1000 (0x6076 through K_t, or 0x6075 where the drive derives one from the other).
        kwargs["rated_current_A"] = np.array([d.full_scale_A for d in drive])
        measured = {d.velocity_measured for d in drive}
        if len(measured) > 1:
            raise ConfigError(
                "scenario: drive: every link's profile maps 0x606C velocity, or none does"
            )
        kwargs["velocity_from_position"] = not measured.pop()
        kwargs["position_quantum_rad"] = np.array(
            [units.TWO_PI / d.counts_per_link_rev for d in drive]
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
            # open loop has no position loop to add an excitation to: it is a current
            excites="position" if c.pd is not None else "current",
            amplitude_A=traj.amplitude_A,
            amplitudes_A=traj.amplitudes_A,
        ),
        current_limit_A=_vec(c.current_limit_A, n),
        **kwargs,
    )


def control_limits(
    scenario: Scenario,
    node_ids: Iterable[int] | None = None,
    reaction: str = "quick_stop",
    max_following_error_rad: float | None = None,
    max_saturated_s: float | None = None,
) -> supervision.ControlLimits:
    """The control checks of a run of this scenario: the daemon's (its faults section) and
    the scenario's own position window in open loop. Without node ids (simulate) the links
    are numbered from 1, as the default drives are."""
    part = scenario.controller_part()
    c = part.controller
    return supervision.control_limits(
        range(1, part.n_links + 1) if node_ids is None else node_ids,
        reaction,
        part.period_s,
        max_following_error_rad,
        max_saturated_s,
        has_pd=c.pd is not None,
        window_rad=None if c.open_loop is None else c.open_loop.window_rad,
    )


def _graph(graph):
    return np.array(graph, dtype=np.float64) if isinstance(graph, tuple) else graph


__all__ = ["control_limits", "controller_params", "desired_models", "ModelParams"]
