"""The controller folded into two matrix products per cycle, for B members at once.

Everything in the controller is linear except the current limit and the drive's per-mille
quantisation (`controller` states the law). So per member, with the DE's states
``z = [model_q (N), model_dq (N), c_x (N x nc, row by link)]`` and the cycle's input

    x = [z | y (N) | dq (N) | r0 r1 r2 | e | 1 | u (N)]

(``r`` the trajectory's basis at t, `basis`; ``e`` a current excitation; ``u`` the applied
current, filled in after the limit), one product gives every output before the limit,

    OUTPUTS @ x = [q_ref, dq_ref, u_pd, u_cons, u_outer, d_hat, u_cmd]   (7N rows),

then the limit and the quantisation (elementwise), then one product gives the DE's next
state ``z+ = ADVANCE @ x`` (the u columns of OUTPUTS are zero, those of ADVANCE the hold of
the applied current through G*). The matrices are made once per (parameters, start), by
`fold`.

Members have different matrices (J, K and the gains vary), so the products are numpy's
stacked matmul ``(B, r, c) @ (B, c, 1)``: every member's product is the same BLAS call on its
own matrix whatever B is (measured on this OpenBLAS for B = 1 .. 3333 at any offset, and
checked by tests/unit/test_folded.py), and every other operation is elementwise: a member's
bits do not depend on the batch it runs in. A single run is B = 1 on the same path, so
`simulate` of a sweep's member K and the sweep's row K agree bit for bit by construction.
No reduction over the member axis is ever taken (its summation order would depend on B).

Folding moves the numbers by rounding against the unfolded law (the products are summed in
another order, gains multiplied together in advance): see BENCHMARKS.md, "The core's step".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dedc_hil.control import units
from dedc_hil.control.trajectory import TrajectoryParams, _min_jerk_shape, excitation_current
from dedc_hil.control.trajectory import reference as _reference

if TYPE_CHECKING:
    from dedc_hil.control.controller import ControllerParams

N_BASIS = 3  # r0 r1 r2 of `basis`
OUTPUTS = ("q_ref", "dq_ref", "u_pd", "u_cons", "u_outer", "d_hat", "u_cmd")


def basis(traj: TrajectoryParams, t_s: float) -> tuple[float, float, float, float]:
    """The trajectory at ``t_s`` as (r0, r1, r2, e): q_ref and dq_ref of a link are
    ``coefficients(start) @ r`` (`reference_coefficients`), e the current excitation (A).

    min_jerk: (1 - shape, shape, slope / span), so before the move q_ref is exactly the
    start and in the hold exactly q1_rad; every other kind: (q(t), 1, dq(t)) and the link's
    offset start - q0_rad on the 1 (0 for a link started at q0_rad: `reference` itself)."""
    e = excitation_current(traj, t_s)
    if traj.kind == "min_jerk":
        if t_s <= traj.t0_s:
            return 1.0, 0.0, 0.0, e
        if t_s >= traj.t1_s:
            return 0.0, 1.0, 0.0, e
        span = traj.t1_s - traj.t0_s
        shape, slope = _min_jerk_shape((t_s - traj.t0_s) / span)
        return 1.0 - shape, shape, slope / span, e
    q, dq = _reference(traj, t_s)
    return q, 1.0, dq, e


def reference_coefficients(
    traj: TrajectoryParams, start_q_rad: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) rows that turn `basis` into each link's q_ref and dq_ref (`trajectory.
    reference_from`: a min_jerk moves from the start to q1_rad, other kinds are shifted)."""
    n = len(start_q_rad)
    cq, cdq = np.zeros((n, N_BASIS)), np.zeros((n, N_BASIS))
    if traj.kind == "min_jerk":
        cq[:, 0] = start_q_rad
        cq[:, 1] = traj.q1_rad
        cdq[:, 2] = traj.q1_rad - start_q_rad
    else:
        cq[:, 0] = 1.0
        cq[:, 1] = start_q_rad - traj.q0_rad
        cdq[:, 2] = 1.0
    return cq, cdq


@dataclass(frozen=True)
class Layout:
    """Where each part sits in x and z for N links and a C(s) of order nc."""

    n: int
    nc: int
    has_de: bool

    @property
    def nz(self) -> int:
        return self.n * (2 + self.nc) if self.has_de else 0

    @property
    def y(self) -> int:
        return self.nz

    @property
    def dq(self) -> int:
        return self.nz + self.n

    @property
    def r(self) -> int:
        return self.nz + 2 * self.n

    @property
    def e(self) -> int:
        return self.r + N_BASIS

    @property
    def one(self) -> int:
        return self.e + 1

    @property
    def u(self) -> int:
        return self.one + 1

    @property
    def nx(self) -> int:
        return self.u + self.n


def layout(p: ControllerParams) -> Layout:
    nc = 0 if p.de is None else p.de.c_a_t.shape[0]
    return Layout(p.n_links, nc, p.de is not None)


def member_matrices(p: ControllerParams, start_q_rad: np.ndarray) -> tuple[np.ndarray, ...]:
    """OUTPUTS (7N, nx) and ADVANCE (nz, nx) of one member."""
    lay = layout(p)
    n, nc = lay.n, lay.nc
    links = np.arange(n)
    out = np.zeros((len(OUTPUTS), n, lay.nx))  # [output, link, column]
    q_ref, dq_ref, u_pd, u_cons, u_outer, d_hat, u_cmd = range(len(OUTPUTS))
    r = slice(lay.r, lay.r + N_BASIS)
    cq, cdq = reference_coefficients(p.trajectory, np.asarray(start_q_rad, dtype=np.float64))
    out[q_ref, :, r] = cq
    out[dq_ref, :, r] = cdq
    if p.open_loop_A is None:
        out[u_pd, :, r] = p.pd_kp[:, None] * cq + p.pd_kd[:, None] * cdq
        out[u_pd, links, lay.y + links] = -p.pd_kp
        out[u_pd, links, lay.dq + links] = -p.pd_kd
        out[u_outer] = out[u_pd]
    else:
        out[u_outer, :, lay.one] = p.open_loop_A
        out[u_outer, :, lay.e] = 1.0
    if p.laplacian is not None:
        lap = np.asarray(p.laplacian.todense() if hasattr(p.laplacian, "todense") else p.laplacian)
        a2c = p.accel_to_current[:, None]
        out[u_cons, :, lay.y : lay.y + n] = a2c * (lap * -p.consensus_kp)
        out[u_cons, :, lay.dq : lay.dq + n] = a2c * (lap * -p.consensus_kv)
        out[u_outer] += out[u_cons]
    adv = np.zeros((lay.nz, lay.nx))
    if p.de is not None:
        de = p.de
        cx0 = 2 * n  # c_x of link j starts at cx0 + j * nc
        for j in range(n):
            cx = slice(cx0 + j * nc, cx0 + (j + 1) * nc)
            out[d_hat, j, cx] = de.c_c
        out[d_hat, links, links] = de.c_d
        out[d_hat, links, lay.y + links] = -de.c_d
        z = de.model_zoh
        gain = de.model_K / de.model_J  # acceleration per A of G*
        g_q, g_v = z.gam_q * gain, z.gam_v * gain
        # model_q+ = model_q + phi_qv model_dq + gam_q K*/J* (u - d_hat); model_dq+ alike
        adv[links, links] = 1.0
        adv[links, n + links] = z.phi_qv
        adv[links] -= g_q[:, None] * out[d_hat]
        adv[links, lay.u + links] += g_q
        adv[n + links, n + links] = z.phi_vv
        adv[n + links] -= g_v[:, None] * out[d_hat]
        adv[n + links, lay.u + links] += g_v
        # c_x+ = c_x A_c + (model_q - y) b_c, per link
        for j in range(n):
            rows = slice(cx0 + j * nc, cx0 + (j + 1) * nc)
            adv[rows, rows] = de.c_a_t.T
            adv[rows, j] = de.c_b
            adv[rows, lay.y + j] = -de.c_b
    out[u_cmd] = out[u_outer]
    if p.de is not None and p.compensate:
        out[u_cmd] += out[d_hat]
    return out.reshape(len(OUTPUTS) * n, lay.nx), adv


@dataclass(frozen=True, eq=False)
class Limits:
    """The limit on U' and the drive's per-mille path, per link, (B, N) or (N,)."""

    limit_A: np.ndarray
    minus_limit_A: np.ndarray
    rated_current_A: np.ndarray | None  # None: not quantised
    per_mille_per_A: np.ndarray | None  # 1000 / rated
    per_mille_max: np.ndarray | None  # float, largest |target torque| within the limit


def limits_of(p: ControllerParams) -> Limits:
    lim = np.asarray(p.current_limit_A, dtype=np.float64)
    if p.rated_current_A is None:
        return Limits(lim, -lim, None, None, None)
    rated = np.asarray(p.rated_current_A, dtype=np.float64)
    n_max = np.minimum(np.floor(lim * 1000.0 / rated), units.I16_MAX)
    return Limits(lim, -lim, rated, 1000.0 / rated, n_max)


def limit(
    lm: Limits, u_cmd_A: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(applied current, clipped, target torques or None): the limit, then the per-mille
    path when modelled. With the drive modelled the current is not clipped before the
    quantisation: per_mille_max = floor(limit * 1000 / rated) is below the rounding of any
    current beyond the limit, so clipping the per-mille value alone gives the same result."""
    saturated = np.abs(u_cmd_A) > lm.limit_A
    if lm.rated_current_A is None:
        return np.minimum(np.maximum(u_cmd_A, lm.minus_limit_A), lm.limit_A), saturated, None
    n = np.rint(u_cmd_A * lm.per_mille_per_A)
    np.minimum(n, lm.per_mille_max, out=n)
    np.maximum(n, -lm.per_mille_max, out=n)
    # the current the drive applies for n: units.per_mille_to_current, bit for bit
    return n * lm.rated_current_A / 1000.0, saturated, n.astype(np.int64)


@dataclass(frozen=True, eq=False)
class Folded:
    """B members' matrices, stacked, and what the step needs besides them."""

    lay: Layout
    outputs: np.ndarray  # (B, 7N, nx)
    advance: np.ndarray  # (B, nz, nx)
    limits: Limits  # arrays (B, N)
    trajectory: TrajectoryParams
    period_s: float
    velocity_from_position: bool


def fold(ps, starts: np.ndarray) -> Folded:
    """The folded model of members ``ps`` (ControllerParams, equal in everything but their
    per-link arrays) started at ``starts`` (B, N)."""
    first = ps[0]
    lay = layout(first)
    for p in ps[1:]:
        if layout(p) != lay or (p.trajectory, p.period_s, p.velocity_from_position) != (
            first.trajectory,
            first.period_s,
            first.velocity_from_position,
        ):
            raise ValueError("members of one fold differ in more than their per-link values")
    mats = [member_matrices(p, s) for p, s in zip(ps, starts, strict=True)]
    lms = [limits_of(p) for p in ps]

    def stack(name):
        values = [getattr(lm, name) for lm in lms]
        return None if values[0] is None else np.stack(values)

    return Folded(
        lay=lay,
        outputs=np.stack([m[0] for m in mats]),
        advance=np.stack([m[1] for m in mats]),
        limits=Limits(*(stack(f) for f in Limits.__dataclass_fields__)),
        trajectory=first.trajectory,
        period_s=first.period_s,
        velocity_from_position=first.velocity_from_position,
    )


def initial_z(lay: Layout, y0_rad: np.ndarray | None, b: int) -> np.ndarray:
    """The DE's sub-model starts where the links are (so a link not at 0 is no step)."""
    z = np.zeros((b, lay.nz))
    if lay.has_de and y0_rad is not None:
        z[:, : lay.n] = y0_rad
    return z


def step(
    f: Folded,
    k: int,
    z: np.ndarray,
    y: np.ndarray,
    dq: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Cycle k of B members from their measurements y and velocities dq, (B, N) each:
    (z+, the (B, 7N, 1) block of OUTPUTS, u, saturated, target torques or None)."""
    lay = f.lay
    b = y.shape[0]
    r0, r1, r2, e = basis(f.trajectory, k * f.period_s)
    tail = np.empty((b, N_BASIS + 2 + lay.n))
    tail[:] = (r0, r1, r2, e, 1.0, *(0.0,) * lay.n)
    x = np.concatenate((z, y, dq, tail), axis=1)
    xc = x[:, :, None]
    o = np.matmul(f.outputs, xc)
    n = lay.n
    u, saturated, target = limit(f.limits, o[:, 6 * n :, 0])
    x[:, lay.u :] = u
    z_next = np.matmul(f.advance, xc)[:, :, 0]
    return z_next, o, u, saturated, target
