"""The bank of emulated links: plant physics + disturbance schedule + the encoder.

One object serves both the emulator's drive nodes and offline ``simulate``, with the lockstep
semantics of DESIGN.md: ``measure()`` samples at ``t_k``; ``apply(i)`` holds ``i`` over
``[t_k, t_k+1)`` and advances to ``k+1``. Nothing here knows about a bus or a clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dedc_hil.config import DriveUnits, Scenario
from dedc_hil.control import units
from dedc_hil.plant import physics
from dedc_hil.plant.disturbance import Schedule


@dataclass(frozen=True)
class Measurement:
    k: int
    y_rad: np.ndarray  # q - D_out, what an ideal encoder reads
    dq_rad_s: np.ndarray  # the plant's own velocity (only an ideal measurement has it)
    counts: np.ndarray | None  # int32-wrapped encoder counts, when drive units are modelled
    velocity_counts: np.ndarray | None = None  # 0x606C in counts/s, where a profile maps it


@dataclass(frozen=True)
class TruthRecord:
    """One period of ground truth: state at t_k and the inputs held over [t_k, t_k+1)."""

    k: int
    t: float
    q: np.ndarray
    dq: np.ndarray
    i: np.ndarray
    d_in: np.ndarray
    d_out: np.ndarray

    def as_dict(self) -> dict:
        return {
            "t": self.t,
            "q": self.q.tolist(),
            "dq": self.dq.tolist(),
            "i": self.i.tolist(),
            "d_in": self.d_in.tolist(),
            "d_out": self.d_out.tolist(),
        }


class LinkBank:
    def __init__(self, scenario: Scenario):
        self.period_s = scenario.period_s
        self.model = physics.make_plant(scenario.plant.links, scenario.period_s)
        self.state = physics.initial_state(scenario.plant.links)
        self.schedule = Schedule(scenario.disturbances, scenario.n_links, scenario.period_s)
        per_link: tuple[DriveUnits, ...] | None = scenario.drive_units()
        if per_link is not None and not all(d.resolved for d in per_link):
            raise ValueError("LinkBank needs resolved drive units (fieldbus.profile)")
        # Encoder counts per link revolution (the motor's encoder through the gear), per link.
        self.counts_per_rev = (
            None
            if per_link is None
            else np.array([d.counts_per_link_rev for d in per_link], dtype=np.float64)
        )
        self.velocity_measured = per_link is not None and any(
            d.velocity_measured for d in per_link
        )
        self.k = 0
        # An encoder fault (freeze) or glitch is injected by the emulator through these.
        self.encoder_offset_counts = np.zeros(scenario.n_links, dtype=np.int64)

    @property
    def n_links(self) -> int:
        return self.model.n_links

    def measure(self) -> Measurement:
        d_out = self.schedule.at(self.k).d_out_rad
        y = self.state.q_rad - d_out
        counts = velocity = None
        if self.counts_per_rev is not None:
            cpr = self.counts_per_rev
            counts = units.wrap_i32(units.rad_to_counts(y, cpr) + self.encoder_offset_counts)
            if self.velocity_measured:
                velocity = units.rad_to_counts(self.state.dq_rad_s, cpr)  # 0x606C, counts/s
        return Measurement(self.k, y, self.state.dq_rad_s.copy(), counts, velocity)

    def apply(self, i_cmd_A: np.ndarray) -> TruthRecord:
        """Hold ``i_cmd_A`` over the current period and advance one cycle."""
        dist = self.schedule.at(self.k)
        before = self.state
        self.state = physics.step(
            self.model, before, np.asarray(i_cmd_A, float), dist.d_in_Nm, dist.mass_kg
        )
        # i: the command after the drive's limit, held over the period (with a current loop,
        # the value the current has reached at t_k+1).
        record = TruthRecord(
            self.k,
            self.k * self.period_s,
            before.q_rad,
            before.dq_rad_s,
            self.state.i_A,
            dist.d_in_Nm,
            dist.d_out_rad,
        )
        self.k += 1
        return record

    def load_torque_Nm(self) -> np.ndarray:
        extra = self.schedule.at(self.k).mass_kg
        return physics.load_torque_Nm(self.model, self.state.q_rad, extra)
