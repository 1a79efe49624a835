"""The control law as one sequence of scalar operations per link, for one run or B at once.

`controller` states the law. Here it is written once (`_law`), as statements of plain
arithmetic on the values of one link, and compiled when the parameters meet their start
(`fold`, `fold_batch`) into straight-line Python: for one run on floats, every link unrolled
and every gain a literal (the daemon, `simulate`, `replay`: the floor CPython allows, see
tools/bench/core.py), or on numpy arrays of shape (B, N), all links of B members at once (a
sweep's pass; also one run of many links, where B = 1).

Why both give the same bits: IEEE-754 doubles round every +, -, *, / and compare the same way in
a Python float and in a numpy elementwise ufunc (no contraction into FMAs, no reordering), and
both functions are compiled from the same statements. The sums over links
(consensus) and over C(s)'s states are taken term by term in index order, never by a BLAS
product or a numpy reduction (their summation order and FMA use depend on the shape and the
kernel). So a member's numbers do not depend on the batch it runs in, and a sweep's row K is
`simulate` of member K by construction (tests/unit/test_folded.py, the sweep engine tests).

Against the law's earlier numpy form only those sums moved, by rounding (the earlier form took
L @ s, c_x @ c_c and c_x @ A_c with BLAS): see BENCHMARKS.md, "The core's step". The
reference, PD, limit, per-mille path and the ZOH of G* are the same operations as before; the
DE's sub-model and the plant still step through the same expression (`link.zoh_step`), so a
matched model with no disturbance still leaves the estimation error exactly 0.0.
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

# One run of more links than this steps as a batch of one (numpy arrays over the links): the
# consensus sum is N^2 scalar operations, which Python floats do faster only for small N
# (a complete graph, measured: floats 24.5 / 32.6 / 52.5 µs at N = 12 / 16 / 24, the array
# form a flat ~39 µs of per-call overhead from N = 12 to 32).
# Beyond it the array form also takes that sum as one stacked product per member (B, N, N) @
# (B, N, 1) instead of 2N - 1 array operations: numpy's stacked matmul computes each member's
# product exactly as alone (one gemv per member, measured for B from 1 to 3333), so a member
# still has the bits of its run alone; only not those of the float form, which no run of that
# many links uses.
FLOAT_LINKS_MAX = 16


def basis(traj: TrajectoryParams, t_s: float) -> tuple[float, float, float, float, float]:
    """The trajectory at ``t_s`` as (r0, r1, r2, rd, span): each link's reference is
    ``q_ref = c0 r0 + c1 r1 + c2 r2`` and ``dq_ref = d rd / span`` with its coefficients
    (`reference_coefficients`), the operations of `trajectory.reference_from`, bit for bit:
    a min_jerk is (start, start-to-q1, q1) on (1, shape, 0) during the move, (1, 0, 0) before
    and (0, 0, 1) in the hold; every other kind is ``q(t) + (start - q0)`` on (q(t), 1, 0)."""
    if traj.kind == "min_jerk":
        if t_s <= traj.t0_s:
            return 1.0, 0.0, 0.0, 0.0, 1.0
        if t_s >= traj.t1_s:
            return 0.0, 0.0, 1.0, 0.0, 1.0
        span = traj.t1_s - traj.t0_s
        shape, slope = _min_jerk_shape((t_s - traj.t0_s) / span)
        return 1.0, shape, 0.0, slope, span
    q, dq = _reference(traj, t_s)
    return q, 1.0, 0.0, dq, 1.0


def reference_coefficients(traj: TrajectoryParams, start_q_rad: np.ndarray) -> np.ndarray:
    """(N, 4) per link: c0, c1, c2 of q_ref and d of dq_ref on `basis`."""
    start = np.asarray(start_q_rad, dtype=np.float64)
    c = np.zeros((len(start), 4))
    if traj.kind == "min_jerk":
        dist = traj.q1_rad - start
        c[:, 0], c[:, 1], c[:, 2], c[:, 3] = start, dist, traj.q1_rad, dist
    else:
        c[:, 0], c[:, 1], c[:, 3] = 1.0, start - traj.q0_rad, 1.0
    return c


@dataclass(frozen=True)
class Shape:
    """What the law has (the same for every link and every member of a batch)."""

    n: int
    pd: bool
    consensus: bool
    de: bool
    compensate: bool
    quantised: bool
    velocity_from_position: bool
    nc: int  # order of C(s); 0 without a DE
    trajectory: TrajectoryParams
    period_s: float
    consensus_kp: float
    consensus_kv: float
    c_c: tuple[float, ...]  # C(s) is one per run (a batch shares it)
    c_d: float
    c_a: tuple[tuple[float, ...], ...]  # c_a[i][m]: state i from state m
    c_b: tuple[float, ...]


# Per-link gains, in this order: `gain_table`'s rows, `Batch.gains` ((B, N) arrays).
GAINS = (
    "c0", "c1", "c2", "d", "kp", "kd", "open_A", "lim", "rated", "n_max", "a2c",
    "model_K", "model_J", "phi_qv", "phi_vv", "gam_q", "gam_v", "o0", "o1", "o2", "od",
)  # fmt: skip
OFFSETS = ("o0", "o1", "o2", "od")  # the link's own shift of the reference, on `basis`


def shape_of(p: ControllerParams) -> Shape:
    de = p.de
    return Shape(
        n=p.n_links,
        pd=p.open_loop_A is None,
        consensus=p.laplacian is not None,
        de=de is not None,
        compensate=de is not None and p.compensate,
        quantised=p.rated_current_A is not None,
        velocity_from_position=p.velocity_from_position,
        nc=0 if de is None else de.c_a_t.shape[0],
        trajectory=p.trajectory,
        period_s=p.period_s,
        consensus_kp=float(p.consensus_kp),
        consensus_kv=float(p.consensus_kv),
        c_c=() if de is None else tuple(float(v) for v in de.c_c),
        c_d=0.0 if de is None else float(de.c_d),
        c_a=() if de is None else tuple(tuple(float(v) for v in row) for row in de.c_a_t.T),
        c_b=() if de is None else tuple(float(v) for v in de.c_b),
    )


def gain_table(p: ControllerParams, start_q_rad: np.ndarray) -> np.ndarray:
    """(len(GAINS), N): every per-link gain of one run (0 where the part is absent)."""
    n = p.n_links
    g = np.zeros((len(GAINS), n))
    row = {name: i for i, name in enumerate(GAINS)}
    coefficients = reference_coefficients(p.trajectory, start_q_rad)
    g[[row["c0"], row["c1"], row["c2"], row["d"]]] = coefficients.T
    # The consensus couples the links' positions less their own shift of the reference (a
    # link started elsewhere than q0 by `control.start`): where every link starts at q0
    # (the paper's runs) these are 0 and eq. 27 is computed as written; a link started
    # elsewhere is no step in the coupling (before: kp L (y0 - y0_j) at the first cycle),
    # and after a min_jerk, whose shift ends with the move, the law is eq. 27 again.
    at_q0 = reference_coefficients(p.trajectory, np.full(n, p.trajectory.q0_rad))
    g[[row[name] for name in OFFSETS]] = (coefficients - at_q0).T
    if p.open_loop_A is None:
        g[row["kp"]], g[row["kd"]] = p.pd_kp, p.pd_kd
    else:
        g[row["open_A"]] = p.open_loop_A
    g[row["lim"]] = p.current_limit_A
    if p.rated_current_A is not None:
        g[row["rated"]] = p.rated_current_A
        g[row["n_max"]] = p.limits.per_mille_max
    if p.accel_to_current is not None:
        g[row["a2c"]] = p.accel_to_current
    if p.de is not None:
        z = p.de.model_zoh
        g[row["model_K"]], g[row["model_J"]] = p.de.model_K, p.de.model_J
        g[row["phi_qv"]], g[row["phi_vv"]] = z.phi_qv, z.phi_vv
        g[row["gam_q"]], g[row["gam_v"]] = z.gam_q, z.gam_v
    return g


def laplacian_of(p: ControllerParams) -> np.ndarray:
    lap = p.laplacian
    if lap is None:
        return np.zeros((p.n_links, p.n_links))
    return np.asarray(lap.todense() if hasattr(lap, "todense") else lap, dtype=np.float64)


# --- the arithmetic, once -------------------------------------------------------------------
#
# `_law` writes the law of one link as Python statements on names; `_compile` turns them into
# a function, either for floats (every link unrolled, the gains as literals) or for (B, N)
# arrays (all links at once, the gains as arrays). Both run the same operations in the same
# order; a sum over terms is one left-to-right expression (a*b + c*d + e*f is
# ((a*b) + (c*d)) + (e*f), in floats as in arrays).


def _law(
    sh: Shape, v, g, lap, clip, rint, zero: str, consensus_sum: str | None = None
) -> list[str]:
    """Statements of one link's cycle. ``v(name)``: the link's variable, ``g(name)``: its
    gain, ``lap(i)``: its Laplacian entry for link i (the consensus input ``s`` of link i is
    ``v(f"s{i}")``), ``clip``/``rint``: expression makers; ``consensus_sum``: the name of
    the row's Laplacian sum where it is computed before (else term by term)."""
    out = [
        f"{v('q_ref')} = {g('c0')} * r0 + {g('c1')} * r1 + {g('c2')} * r2",
        f"{v('dq_ref')} = {g('d')} * rd / span",
    ]
    if sh.pd:
        out += [
            f"{v('u_pd')} = {g('kp')} * ({v('q_ref')} - {v('y')})"
            f" + {g('kd')} * ({v('dq_ref')} - {v('dq')})",
            f"{v('u_outer')} = {v('u_pd')}",
        ]
    else:
        out += [f"{v('u_pd')} = {zero}", f"{v('u_outer')} = {g('open_A')} + e"]
    if sh.consensus:
        total = consensus_sum or " + ".join(f"{lap(i)} * {v(f's{i}')}" for i in range(sh.n))
        out += [
            f"{v('u_cons')} = {g('a2c')} * ({total})",
            f"{v('u_outer')} = {v('u_outer')} + {v('u_cons')}",
        ]
    else:
        out.append(f"{v('u_cons')} = {zero}")
    if sh.de:
        c_x = " + ".join(f"{v(f'cx{m}')} * {_lit(c)}" for m, c in enumerate(sh.c_c))
        out += [
            f"{v('err')} = {v('model_q')} - {v('y')}",
            f"{v('d_hat')} = {c_x} + {_lit(sh.c_d)} * {v('err')}",
            f"{v('u_cmd')} = {v('u_outer')} + {v('d_hat')}"
            if sh.compensate
            else f"{v('u_cmd')} = {v('u_outer')}",
        ]
    else:
        out += [f"{v('d_hat')} = {zero}", f"{v('u_cmd')} = {v('u_outer')}"]
    out += [
        f"{v('sat')} = abs({v('u_cmd')}) > {g('lim')}",
        f"{v('u')} = {clip(v('u_cmd'), g('-lim'), g('lim'))}",
    ]
    if sh.quantised:
        out += [
            f"{v('tt')} = {v('u')} * 1000.0 / {g('rated')}",
            f"{v('tt')} = {rint(v('tt'))}",
            f"{v('tt')} = {clip(v('tt'), g('-n_max'), g('n_max'))}",
            # units.per_mille_to_current: the current the drive applies
            f"{v('u')} = {v('tt')} * {g('rated')} / 1000.0",
        ]
    else:
        out.append(f"{v('tt')} = None")
    if sh.de:
        out += [
            f"{v('acc')} = {g('model_K')} * ({v('u')} - {v('d_hat')}) / {g('model_J')}",
            # link.zoh_step's expression, as the plant's
            f"{v('model_q_n')} = {v('model_q')} + {g('phi_qv')} * {v('model_dq')}"
            f" + {g('gam_q')} * {v('acc')}",
            f"{v('model_dq_n')} = {g('phi_vv')} * {v('model_dq')} + {g('gam_v')} * {v('acc')}",
        ]
        for i, (row, b) in enumerate(zip(sh.c_a, sh.c_b, strict=True)):
            terms = " + ".join(f"{v(f'cx{m}')} * {_lit(a)}" for m, a in enumerate(row))
            out.append(f"{v(f'cx{i}_n')} = {terms} + {_lit(b)} * {v('err')}")
    return out


def _lit(x: float) -> str:
    """A float as source text that reads back bit for bit."""
    x = float(x)
    return repr(x) if np.isfinite(x) else f"float('{x!r}')"


def _clip_float(x: str, lo: str, hi: str) -> str:
    return f"({hi} if {x} > {hi} else ({lo} if {x} < {lo} else {x}))"


def _clip_array(x: str, lo: str, hi: str) -> str:
    return f"minimum(maximum({x}, {lo}), {hi})"


def _rint_float(x: str) -> str:
    # round() is half to even like np.rint; beyond 2^52 every double is whole (inf and nan
    # pass through, as np.rint passes them)
    return f"(float(round({x})) if -4.5e15 < {x} < 4.5e15 else {x})"


def _de_names(sh: Shape, v) -> str:
    cx = ", ".join(v(f"cx{m}") for m in range(sh.nc))
    return f"({v('model_q')}, {v('model_dq')}, ({cx},))"


def _de_next(sh: Shape, v) -> str:
    cx = ", ".join(v(f"cx{m}_n") for m in range(sh.nc))
    return f"({v('model_q_n')}, {v('model_dq_n')}, ({cx},))"


def _compile(source: str, name: str, namespace: dict):
    exec(compile(source, f"<folded {name}>", "exec"), namespace)  # noqa: S102
    return namespace[name]


def _float_function(sh: Shape, table: np.ndarray, lap: np.ndarray):
    """The cycle of one run, every link unrolled: ``f(y, dq, z, r0, r1, r2, rd, span, e)``
    (``dq`` the previous positions where the velocity is taken by difference)
    -> (z+, the floats dq, q_ref, dq_ref, u_pd, u_cons, u_outer, d_hat, u (and the target
    torques when quantised) of every link, field after field; saturated per link)."""
    rows = {name: i for i, name in enumerate(GAINS)}
    n = sh.n
    ys, dqs = ", ".join(f"y{j}" for j in range(n)), ", ".join(f"dq{j}" for j in range(n))
    body = [f"({ys},) = y"]
    if sh.velocity_from_position:  # by difference of positions, 0 in the first cycle
        body += [
            "if dq is None:",
            f"    {' = '.join(f'dq{j}' for j in range(n))} = 0.0",
            "else:",
            f"    ({', '.join(f'p{j}' for j in range(n))},) = dq",
            *(f"    dq{j} = (y{j} - p{j}) / {_lit(sh.period_s)}" for j in range(n)),
        ]
    else:
        body.append(f"({dqs},) = dq")
    if sh.de:
        body.append(
            f"({', '.join(_de_names(sh, lambda s, j=j: f'{s}_{j}') for j in range(n))},) = z"
        )
    if sh.consensus:
        kp, kv = _lit(-sh.consensus_kp), _lit(sh.consensus_kv)
        rows_o = [rows[name] for name in OFFSETS]
        for i in range(n):
            o0, o1, o2, od = (_lit(table[r, i]) for r in rows_o)
            if any(table[r, i] != 0.0 for r in rows_o):
                body.append(
                    f"s{i} = {kp} * (y{i} - ({o0} * r0 + {o1} * r1 + {o2} * r2))"
                    f" - {kv} * (dq{i} - {od} * rd / span)"
                )
            else:
                body.append(f"s{i} = {kp} * y{i} - {kv} * dq{i}")
    for j in range(n):

        def v(name, j=j):
            # s{i} and y, dq are the run's; every other name is link j's
            return name if name.startswith("s") and name[1:].isdigit() else f"{name}_{j}"

        def g(name, j=j):
            sign = name.startswith("-")
            value = table[rows[name.lstrip("-")], j]
            return _lit(-value if sign else value)

        def var(name, j=j):
            return f"{name}{j}" if name in ("y", "dq") else v(name)

        body += _law(sh, var, g, lambda i, j=j: _lit(lap[j, i]), _clip_float, _rint_float, "0.0")
    per_link = ("q_ref", "dq_ref", "u_pd", "u_cons", "u_outer", "d_hat", "u")
    if sh.quantised:
        per_link += ("tt",)
    flat = ", ".join(
        [f"dq{j}" for j in range(n)] + [f"{name}_{j}" for name in per_link for j in range(n)]
    )
    z_next = (
        "(" + ", ".join(_de_next(sh, lambda s, j=j: f"{s}_{j}") for j in range(n)) + ",)"
        if sh.de
        else "None"
    )
    sat = ", ".join(f"sat_{j}" for j in range(n))
    body.append(f"return {z_next}, ({flat},), ({sat},)")
    source = "def law(y, dq, z, r0, r1, r2, rd, span, e):\n" + "".join(
        f"    {line}\n" for line in body
    )
    return _compile(source, "law", {})


def _array_function(sh: Shape, offsets: bool):
    """The cycle of B members at once: ``f(y, dq, z, r0, r1, r2, rd, span, e, gains, lap,
    zero)`` on (B, N) arrays -> (z+, the nine outputs of `_law`). ``offsets``: a member's
    link started elsewhere than q0 (the consensus takes its shift off, as the float form)."""
    n = sh.n
    body = [f"({', '.join(f'g_{name}' for name in GAINS)},) = gains"]
    body.append("g__lim = -g_lim")
    if sh.quantised:
        body.append("g__n_max = -g_n_max")
    by_product = _sum_by_product(sh)
    if sh.consensus:
        kp, kv = _lit(-sh.consensus_kp), _lit(sh.consensus_kv)
        if offsets:
            body.append(
                f"s = {kp} * (y - (g_o0 * r0 + g_o1 * r1 + g_o2 * r2))"
                f" - {kv} * (dq - g_od * rd / span)"
            )
        else:
            body.append(f"s = {kp} * y - {kv} * dq")
        if by_product:  # lap: (B, N, N)
            body.append("lap_s = matmul(lap, s[:, :, None])[:, :, 0]")
        else:  # lap: column i of every row, (B, N) each
            body.append(f"({', '.join(f'lap{i}' for i in range(n))},) = lap")
            body += [f"s{i} = s[:, {i}:{i + 1}]" for i in range(n)]
    if sh.de:
        body.append(f"{_de_names(sh, lambda s: s)} = z")

    def g(name):
        return "g__" + name[1:] if name.startswith("-") else "g_" + name

    body += _law(
        sh,
        lambda s: s,
        g,
        lambda i: f"lap{i}",
        _clip_array,
        lambda x: f"rint({x})",
        "zero",
        "lap_s" if by_product else None,
    )
    z_next = _de_next(sh, lambda s: s) if sh.de else "None"
    body.append(f"return {z_next}, (q_ref, dq_ref, u_pd, u_cons, u_outer, d_hat, u, sat, tt)")
    source = "def law(y, dq, z, r0, r1, r2, rd, span, e, gains, lap, zero):\n" + "".join(
        f"    {line}\n" for line in body
    )
    namespace = {
        "rint": np.rint, "minimum": np.minimum, "maximum": np.maximum, "matmul": np.matmul
    }  # fmt: skip
    return _compile(source, "law", namespace)


def _sum_by_product(sh: Shape) -> bool:
    """Whether the array form takes the consensus sum as a stacked product (FLOAT_LINKS_MAX)."""
    return sh.consensus and sh.n > FLOAT_LINKS_MAX


# --- one run on floats ----------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Folded:
    """One run's law folded for its start: its shape and its compiled float function, or a
    batch of one (many links)."""

    shape: Shape
    law: object  # `_float_function`'s
    batch: Batch | None  # set when the run steps as a batch of one


def fold(p: ControllerParams, start_q_rad: np.ndarray) -> Folded:
    sh = shape_of(p)
    if p.n_links > FLOAT_LINKS_MAX:
        return Folded(sh, None, fold_batch([p], np.asarray(start_q_rad)[None, :]))
    return Folded(sh, _float_function(sh, gain_table(p, start_q_rad), laplacian_of(p)), None)


def initial_z(f: Folded, y0_rad: np.ndarray | None):
    """The DE starts where the links are (so a link not at 0 is no output step)."""
    if f.batch is not None:
        return initial_batch_z(f.batch, None if y0_rad is None else np.asarray(y0_rad)[None, :])
    if not f.shape.de:
        return None
    y0 = [0.0] * f.shape.n if y0_rad is None else [float(v) for v in y0_rad]
    return tuple((q, 0.0, (0.0,) * f.shape.nc) for q in y0)


def _basis_at(sh: Shape, k: int) -> tuple[float, ...]:
    """`basis` and the current excitation (A, open loop only) at cycle k."""
    t_s = k * sh.period_s
    return (*basis(sh.trajectory, t_s), 0.0 if sh.pd else excitation_current(sh.trajectory, t_s))


def step_floats(f: Folded, k: int, z, y: list, dq: list | None):
    """One cycle of one run on floats: `_float_function`'s result. ``dq``: the measured
    velocity, or the previous position where it is taken by difference (None: the first)."""
    return f.law(y, dq, z, *_basis_at(f.shape, k))


# --- B members on arrays --------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Batch:
    """B members' laws side by side: gains (B, N) each, Laplacians (B, N, N)."""

    shape: Shape
    gains: tuple[np.ndarray, ...]  # GAINS order, (B, N) each
    # The Laplacians as the law takes them: (B, N, N) where the sum is a stacked product, else
    # column i of every row, (B, N) each (`_sum_by_product`).
    lap: np.ndarray | tuple[np.ndarray, ...]
    b: int
    law: object  # `_array_function`'s


def fold_batch(ps, starts: np.ndarray) -> Batch:
    """Members ``ps`` (ControllerParams alike but for their per-link values) started at
    ``starts`` (B, N)."""
    sh = shape_of(ps[0])
    for p in ps[1:]:
        if shape_of(p) != sh:
            raise ValueError("members of one batch differ in more than their per-link values")
    tables = np.stack([gain_table(p, s) for p, s in zip(ps, starts, strict=True)], axis=1)
    laps = np.stack([laplacian_of(p) for p in ps])
    offsets = bool(np.any(tables[[GAINS.index(name) for name in OFFSETS]] != 0.0))
    return Batch(
        shape=sh,
        gains=tuple(np.ascontiguousarray(t) for t in tables),
        lap=np.ascontiguousarray(laps)
        if _sum_by_product(sh)
        else tuple(np.ascontiguousarray(laps[:, :, i]) for i in range(sh.n)),
        b=len(ps),
        law=_array_function(sh, offsets),
    )


def initial_batch_z(bt: Batch, y0_rad: np.ndarray | None):
    if not bt.shape.de:
        return None
    shape = (bt.b, bt.shape.n)
    q = np.zeros(shape) if y0_rad is None else np.array(y0_rad, dtype=np.float64)
    return q, np.zeros(shape), tuple(np.zeros(shape) for _ in range(bt.shape.nc))


def step_batch(bt: Batch, k: int, z, y: np.ndarray, dq: np.ndarray):
    """One cycle of B members, y and dq (B, N): (z+, the outputs q_ref, dq_ref, u_pd, u_cons,
    u_outer, d_hat, u, saturated, target torques (int64 or None) as (B, N) arrays)."""
    z_next, out = bt.law(
        y, dq, z, *_basis_at(bt.shape, k), bt.gains, bt.lap, np.zeros(y.shape)
    )
    if out[8] is not None:
        out = (*out[:8], out[8].astype(np.int64))
    return z_next, out


def velocity(sh: Shape, prev_y: np.ndarray | None, y: np.ndarray, dq_measured):
    """The velocity the law uses, (B, N): by difference of positions (0 in the first
    cycle), or the measured one."""
    if sh.velocity_from_position:
        return np.zeros(y.shape) if prev_y is None else (y - prev_y) / sh.period_s
    if dq_measured is None:
        raise ValueError("this controller needs a measured velocity")
    return np.asarray(dq_measured, dtype=np.float64)


def limit(p: ControllerParams, u_cmd_A: np.ndarray):
    """`_law`'s limit and per-mille path alone, on (N,) arrays: (applied, clipped, target)."""
    lm = p.limits
    u = np.asarray(u_cmd_A, dtype=np.float64)
    saturated = np.abs(u) > lm.limit_A
    u = np.minimum(np.maximum(u, -lm.limit_A), lm.limit_A)
    if lm.rated_current_A is None:
        return u, saturated, None
    target = np.rint(u * 1000.0 / lm.rated_current_A)
    target = np.minimum(np.maximum(target, -lm.n_max), lm.n_max)
    return target * lm.rated_current_A / 1000.0, saturated, target.astype(np.int64)


@dataclass(frozen=True, eq=False)
class Limits:
    limit_A: np.ndarray
    rated_current_A: np.ndarray | None
    n_max: np.ndarray | None  # float: largest |target torque| within the limit (and int16)

    @property
    def per_mille_max(self) -> np.ndarray | None:
        return self.n_max


def limits_of(p: ControllerParams) -> Limits:
    lim = np.asarray(p.current_limit_A, dtype=np.float64)
    if p.rated_current_A is None:
        return Limits(lim, None, None)
    rated = np.asarray(p.rated_current_A, dtype=np.float64)
    n_max = np.minimum(np.floor(lim * 1000.0 / rated), units.I16_MAX)
    return Limits(lim, rated, n_max)
