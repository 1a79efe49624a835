"""The composed controller: a value and a step function (functional core).

Per cycle, from the measured position y (and velocity, or a difference of positions):

    U   = u_pd + u_cons                      (outer control signal, A)
    u_pd   = kp (q_ref - y) + kd (dq_ref - dq)   or, in open loop, a constant U plus the
                                               trajectory's current excitation (A), if any
    u_cons = (J*/K*) (-kp_c L (y - o) - kv_c L (dq - o'))   (eq. 27 through the desired
                                               model; o: each link's own shift of the
                                               reference by `start`, 0 from q0)
    U'  = U + D_hat  (DE compensating)  or  U
    u   = limit(U'), then quantised to the drive's 0.1 % of rated current when modelled
    DE advanced with v = u - D_hat          (the current actually applied)

Every part is switchable by leaving its parameters out. ``step`` has no I/O, no clock and no
hidden state: same inputs, same bits. It computes through `folded`: the law compiled for
these parameters and this start into straight-line float arithmetic (issue 14), the same
operations a sweep runs on B members at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

from dedc_hil.control import de as de_mod
from dedc_hil.control import folded
from dedc_hil.control.start import start_positions
from dedc_hil.control.trajectory import TrajectoryParams


@dataclass(frozen=True)
class ControllerParams:
    n_links: int
    period_s: float
    trajectory: TrajectoryParams
    current_limit_A: np.ndarray  # (N,) limit on U'
    pd_kp: np.ndarray | None = None  # (N,) A/rad; None with open loop
    pd_kd: np.ndarray | None = None  # (N,) A·s/rad
    open_loop_A: np.ndarray | None = None  # (N,) constant U instead of PD
    laplacian: np.ndarray | None = None  # (N, N); None = no consensus
    consensus_kp: float = 0.0  # s^-2
    consensus_kv: float = 0.0  # s^-1
    accel_to_current: np.ndarray | None = None  # (N,) J*/K*, A per rad/s²
    de: de_mod.DEParams | None = None
    compensate: bool = True
    rated_current_A: np.ndarray | None = None  # (N,) quantise u to 0.1 % of this
    velocity_from_position: bool = False  # dq by backward difference of y
    # The reference starts where the first measurement has the links (control.start); False:
    # at the trajectory's q0_rad, as written (a scenario's start.require_q0).
    start_from_measured: bool = True
    position_quantum_rad: np.ndarray | None = None  # (N,) one encoder count; None = exact

    def __post_init__(self):
        if (self.pd_kp is None) == (self.open_loop_A is None):
            raise ValueError("give exactly one of pd gains or an open-loop current")
        if self.trajectory.excites_current and self.open_loop_A is None:
            raise ValueError("a current excitation needs open loop (under the PD it is a position)")
        if self.laplacian is not None and self.accel_to_current is None:
            raise ValueError("consensus needs accel_to_current (J*/K* of the desired model)")

    @property
    def per_mille_max(self) -> np.ndarray | None:
        """Largest target torque that stays within the current limit (and int16)."""
        n = self.limits.per_mille_max
        return None if n is None else n.astype(np.int64)

    @cached_property
    def limits(self) -> folded.Limits:
        """The limit and per-mille path, computed once (`folded.limit`)."""
        return folded.limits_of(self)


class ControllerState(NamedTuple):
    """A value, like every state of the core (a NamedTuple: cheap to make once per cycle)."""

    k: int
    prev_y_rad: np.ndarray | None  # the batch path's last measurement (the float path: None)
    z: object  # the DE's states in `folded`'s form (None without a DE)
    start_q_rad: np.ndarray | None = None  # (N,) where the reference started (control.start)
    fold: folded.Folded | None = None  # the law folded for this start ...
    folded_from: ControllerParams | None = None  # ... from these parameters
    prev_y_floats: list | None = None  # the float path's last measurement (its difference)

    @property
    def de(self) -> de_mod.DEState | None:
        """The DE's states as the paper names them: model_q, model_dq (N,), c_x (N, nc)."""
        if self.z is None:
            return None
        if self.fold.batch is not None:
            q, dq, c_x = self.z
            return de_mod.DEState(q[0], dq[0], np.stack([c[0] for c in c_x], axis=1))
        q, dq, c_x = zip(*self.z, strict=True)
        return de_mod.DEState(np.array(q), np.array(dq), np.array(c_x).reshape(len(q), -1))


# The float path's numbers after q, field after field (`folded`'s law returns them so).
_FLAT_FIELDS = ("dq", "q_ref", "dq_ref", "u_pd", "u_cons", "u_outer", "d_hat", "u")
_FLAT_AT = {name: i for i, name in enumerate(_FLAT_FIELDS)}
_TORQUE_AT = len(_FLAT_FIELDS)  # the target torques follow them, when quantised


class CycleOutput:
    """Everything the cycle computed, in the units and names of the /cycle record.

    Each field is an (N,) ndarray: q, dq, q_ref, dq_ref, u_pd, u_cons, u_outer, d_hat, u (U'
    commanded after the limit and quantisation, A), saturated (bool) and target_torque (int64
    per-mille commands when the drive is modelled, else None). A value: nothing changes it.

    The float path's output (`of_floats`) keeps the Python numbers the step computed and makes
    the arrays only when a field is first read. The daemon's cycle reads none: its checks,
    its command and the recorder's thread take the numbers as lists (`values`), and making the
    eleven arrays was a quarter of the step for three links (issue 14; BENCHMARKS.md, Round 7).
    """

    __slots__ = ("_arrays", "_y_floats", "_flat", "_sat", "_quantised")
    _fields = (
        "q",
        *_FLAT_FIELDS,
        "saturated",
        "target_torque",
    )

    def __init__(
        self, q, dq, q_ref, dq_ref, u_pd, u_cons, u_outer, d_hat, u, saturated, target_torque
    ):
        fields = (q, dq, q_ref, dq_ref, u_pd, u_cons, u_outer, d_hat, u, saturated, target_torque)
        self._arrays, self._flat = fields, None

    @classmethod
    def of_floats(
        cls, y_floats: list, flat: tuple, saturated: tuple, quantised: bool
    ) -> CycleOutput:
        """From the float law's numbers: ``y_floats`` = q, and ``flat`` = dq, q_ref, ..., u
        (and the target torques when ``quantised``), N each, field after field."""
        out = object.__new__(cls)
        out._arrays = None
        out._y_floats, out._flat, out._sat = y_floats, flat, saturated
        out._quantised = quantised
        return out

    def _made(self) -> tuple:
        b = np.array(self._flat)  # one block, the fields views of it, as the batch has them
        n = len(self._y_floats)
        fields = [b[i * n : (i + 1) * n] for i in range(_TORQUE_AT)]
        torque = b[_TORQUE_AT * n :].astype(np.int64) if self._quantised else None
        self._arrays = (np.array(self._y_floats), *fields, np.array(self._sat), torque)
        return self._arrays

    def values(self, name: str) -> list | None:
        """Field ``name`` as a list of Python floats (bools for saturated, ints for
        target_torque; None where the field is): the numbers themselves on the float path,
        ``.tolist()`` of the array otherwise. The same values either way, bit for bit."""
        flat = self._flat
        if flat is None:
            a = getattr(self, name)
            return None if a is None else a.tolist()
        n = len(self._y_floats)
        if name == "q":
            return list(self._y_floats)  # a copy: the core's state holds this list
        if name == "saturated":
            return list(self._sat)
        if name == "target_torque":
            if not self._quantised:
                return None
            try:  # whole floats: int() is astype(int64)'s value
                return [int(v) for v in flat[_TORQUE_AT * n :]]
            except (ValueError, OverflowError):  # nan or inf: as the array has them
                return self.target_torque.tolist()
        i = _FLAT_AT[name]
        return list(flat[i * n : (i + 1) * n])

    def as_record(self, seq: int, period_s: float) -> dict:
        """The /cycle message of DESIGN.md (lists ordered by link)."""
        record: dict = {"seq": seq, "t": seq * period_s}
        for name in self._fields[:-1]:
            record[name] = self.values(name)
        return record

    def __repr__(self) -> str:
        return f"CycleOutput({', '.join(f'{k}={getattr(self, k)!r}' for k in self._fields)})"


def _field(i: int, name: str) -> property:
    def get(out: CycleOutput):
        a = out._arrays
        return (a if a is not None else out._made())[i]

    get.__name__ = name
    return property(get)


for _i, _name in enumerate(CycleOutput._fields):
    setattr(CycleOutput, _name, _field(_i, _name))
del _i, _name


def initial_state(p: ControllerParams, y0_rad: np.ndarray | None = None) -> ControllerState:
    q0 = p.trajectory.q0_rad
    if y0_rad is None:
        start = np.full(p.n_links, q0)
    else:
        start = start_positions(q0, y0_rad, p.position_quantum_rad, p.start_from_measured)
    f = folded.fold(p, start)
    return ControllerState(0, None, folded.initial_z(f, y0_rad), start, f, p)


def step(
    p: ControllerParams,
    s: ControllerState,
    y_rad: np.ndarray,
    dq_rad_s: np.ndarray | None = None,
) -> tuple[ControllerState, CycleOutput]:
    """One control cycle at t = k * period from the measurement of that instant
    (`folded`: on floats, link after link; as a batch of one for many links)."""
    y = np.asarray(y_rad, dtype=np.float64)
    dq = None if dq_rad_s is None else np.asarray(dq_rad_s, dtype=np.float64)
    f = _fold_of(p, s)
    if f.batch is not None:
        return _step_as_batch(p, s, f, y, dq)
    return _step_floats(p, s, f, y.tolist(), None if dq is None else dq.tolist())


def step_on_floats(
    p: ControllerParams, s: ControllerState, y_floats: list, dq_floats: list | None = None
) -> tuple[ControllerState, CycleOutput]:
    """`step` from the measurement as lists of Python floats (what `stepper` has from the
    drives' counts), the same bits: no array is made on the float path."""
    f = _fold_of(p, s)
    if f.batch is not None:
        dq = None if dq_floats is None else np.array(dq_floats, dtype=np.float64)
        return _step_as_batch(p, s, f, np.array(y_floats, dtype=np.float64), dq)
    return _step_floats(p, s, f, y_floats, dq_floats)


def _fold_of(p: ControllerParams, s: ControllerState) -> folded.Folded:
    # parameters reloaded between cycles: fold them for the same start
    return s.fold if s.folded_from is p else folded.fold(p, s.start_q_rad)


def _step_floats(p, s: ControllerState, f, y_floats: list, dq_floats) -> tuple:
    if p.velocity_from_position:
        dq_floats = s.prev_y_floats  # the law takes the difference
    elif dq_floats is None:
        raise ValueError("this controller needs a measured velocity")
    z, flat, saturated = folded.step_floats(f, s.k, s.z, y_floats, dq_floats)
    out = CycleOutput.of_floats(y_floats, flat, saturated, f.shape.quantised)
    # tuple.__new__: the NamedTuple's own __new__ is a Python function, a third of the cost.
    # prev_y_rad stays None: the float path keeps the floats (prev_y_floats).
    return _new(ControllerState, (s.k + 1, None, z, s.start_q_rad, f, p, y_floats)), out


_new = tuple.__new__


def _step_as_batch(p, s, f, y, dq_rad_s) -> tuple[ControllerState, CycleOutput]:
    # (the number of links, so the form, is the run's: a batch state came from a batch step)
    prev = None if s.prev_y_rad is None else s.prev_y_rad[None, :]
    dq = folded.velocity(f.shape, prev, y[None, :], dq_rad_s)
    dq = dq.reshape(1, -1)
    z, o = folded.step_batch(f.batch, s.k, s.z, y[None, :], dq)
    out = CycleOutput(y, dq[0], *(None if v is None else v[0] for v in o))
    return ControllerState(s.k + 1, y, z, s.start_q_rad, f, p), out


def limit_command(
    p: ControllerParams, u_cmd_A: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """A commanded current through the limit and, when the drive is modelled, the per-mille
    path: (the current the drive applies, which links were clipped, the target torques).
    `step` and the daemon's stop ramp both command through here (`folded.limit`)."""
    return folded.limit(p, u_cmd_A)


CATCH_UP_MAX_CYCLES = 50  # skipped cycles the core is stepped through (see catch_up)


def catch_up(
    p: ControllerParams,
    s: ControllerState,
    seq: int,
    y_held_rad: np.ndarray | None,
    dq_held_rad_s: np.ndarray | None = None,
) -> ControllerState:
    """The state for cycle ``seq`` after the cycles ``s.k .. seq - 1`` were skipped (a
    realtime overrun): stepped through them with the last measurement held (and the last
    velocity, where it is measured), as for a missing TPDO, their commands discarded (they
    would be late).

    The discrete filters (DE, velocity difference, trajectory time) assume one period per
    step; one step for several periods of plant time would leave them behind the plant.
    Beyond CATCH_UP_MAX_CYCLES the drives' watchdogs have cut the current anyway: only the
    reference's phase is restored. The daemon and `replay` both go through here, so a
    realtime log with overruns replays bit for bit.
    """
    missed = seq - s.k
    if y_held_rad is None or not 0 < missed <= CATCH_UP_MAX_CYCLES:
        return s._replace(k=seq)
    for _ in range(missed):
        s, _ = step(p, s, y_held_rad, dq_held_rad_s)
    return s
