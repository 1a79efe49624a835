"""Many members in one numpy pass per cycle: the core's batch axis (`control.folded`).

A chunk of B members of N links each runs as one plant bank of B*N links (its parameters
concatenated, `merged_plant`) and one folded law of B members, (B, N) arrays
(`folded.fold_batch`). What cannot differ between members is a value per scenario (the
period, duration, trajectory, drive units, consensus kp/kv, the DE's C(s) and compensate):
members are grouped by it (`group_key`).

Bit-identity with `simulate` of each member holds by construction: the plant is elementwise
per link, the law runs the same scalar operations on a member's (B, N) row as a single run
runs on its floats (`folded`), and the measurement goes through the same unit conversions
(elementwise). Disturbance terms of the members are merged per (position in the member's
list, timing) with zeros outside the member's links: x + 0.0 is x, so each link sees its own
terms in its own order.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from typing import TypeVar

import numpy as np

from dedc_hil.analysis.sweep.members import CYCLE_COLUMNS, Columns
from dedc_hil.compose import controller_params
from dedc_hil.config import Disturbance, Plant, Scenario, per_link, to_plain
from dedc_hil.control import folded, start, stepper
from dedc_hil.control.controller import ControllerParams
from dedc_hil.plant.links import LinkBank

T = TypeVar("T")

# Parts of a scenario that may differ between the members of one pass (per-link arrays).
_PER_LINK_CONTROLLER = ("desired_model", "current_limit_A", "pd", "open_loop")


def group_key(scenario: Scenario) -> str:
    """Members with the same key can share a pass: the scenario less its per-link parts."""
    skip = ("name", "description", "plant", "disturbances")  # asdict of these is most of it
    doc = {
        f.name: to_plain(_plain(getattr(scenario, f.name)))
        for f in dataclasses.fields(scenario)
        if f.name not in skip
    }
    c = doc.get("controller") or {}
    for key in _PER_LINK_CONTROLLER:
        c[key] = c.get(key) is not None  # which parts exist, not their values
    if c.get("consensus"):
        c["consensus"] = {**c["consensus"], "graph": None}
    return json.dumps(doc, sort_keys=True)


def _plain(value):
    return dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value


def merged_plant(scenarios: Sequence[Scenario]) -> Scenario:
    """One scenario whose plant is every member's links and disturbances, side by side."""
    links = tuple(link for s in scenarios for link in s.plant.links)
    total = len(links)
    merged: dict[tuple, list[float]] = {}
    offset = 0
    for s in scenarios:
        n = s.n_links
        for i, d in enumerate(s.disturbances):
            value = per_link(d.value, n)
            if d.links is not None:
                value = tuple(v if j + 1 in d.links else 0.0 for j, v in enumerate(value))
            key = (i, d.signal, d.kind, d.t_s, d.t_end_s, d.freq_hz)
            full = merged.setdefault(key, [0.0] * total)
            full[offset : offset + n] = value
        offset += n
    terms = tuple(
        Disturbance(signal=k[1], kind=k[2], t_s=k[3], value=tuple(v), t_end_s=k[4], freq_hz=k[5])
        for k, v in sorted(merged.items(), key=lambda kv: kv[0][0])
    )
    return dataclasses.replace(
        scenarios[0],
        plant=Plant(links=links),
        disturbances=terms,
        controller=None,
        trajectory=None,
    )


def run_pass(
    scenarios: Sequence[Scenario], consume: Callable[[int, Columns, np.ndarray], T]
) -> list[T]:
    """``consume(i, columns, last true position)`` of every member i, from one pass over the
    cycles. The columns are views into buffers the next pass reuses (`_buffers`): consume
    them there. The scenarios must share a `group_key`."""
    params = [controller_params(s) for s in scenarios]
    plant = merged_plant(scenarios)
    bank = LinkBank(plant)
    first = scenarios[0]
    cpr = bank.counts_per_rev
    n_cycles, n, b = first.n_cycles, first.n_links, len(scenarios)
    # Member-major, so each member's columns are C-contiguous views at the end; written
    # through a time-major block (writing B strided rows per cycle is what costs at large B).
    store, block = _buffers(b, n_cycles, n)
    counts = prev = z = batch = truth = None
    for k in range(n_cycles):
        m = bank.measure()
        # the measurement as `control.stepper` turns it into radians, on every link at once
        if cpr is None:
            y, dq = m.y_rad, m.dq_rad_s
        else:
            counts, y, dq = stepper.from_counts(counts, m.counts, cpr, m.velocity_counts)
        y = y.reshape(b, n)
        if batch is None:
            batch = folded.fold_batch(params, _starts(params, y))
            z = folded.initial_batch_z(batch, y)
        dq = folded.velocity(batch.shape, prev, y, None if dq is None else dq.reshape(b, n))
        z, out = folded.step_batch(batch, k, z, y, dq)
        prev = y
        # u is what the drive applies (the per-mille path's current, when modelled)
        truth = bank.apply(out[6].reshape(-1))
        row = k % _BLOCK_CYCLES
        block["q"][row] = y
        for name, value in zip(_STORED, (out[0], out[5], out[6], out[7]), strict=True):
            block[name][row] = value
        if row == _BLOCK_CYCLES - 1 or k == n_cycles - 1:
            k0 = k - row
            for name, a in block.items():
                store[name][:, k0 : k + 1] = a[: row + 1].transpose(1, 0, 2)
    t = np.arange(n_cycles) * first.period_s
    q_final = truth.q.reshape(b, n)
    return [
        consume(i, Columns(t, *(store[name][i] for name in CYCLE_COLUMNS)), q_final[i].copy())
        for i in range(b)
    ]


_BUFFERS: dict[tuple[int, int, int], tuple[dict, dict]] = {}


def _buffers(b: int, n_cycles: int, n: int) -> tuple[dict, dict]:
    """The pass's column store (member-major) and its time-major block, kept for the next
    pass of the same shape in this process: touching fresh memory cost more than the pass's
    arithmetic here (first-touch page faults in this VM: 2.4 s for 300 MB, BENCHMARKS.md)."""
    key = (b, n_cycles, n)
    if key not in _BUFFERS:
        _BUFFERS.clear()
        store = {name: np.empty((b, n_cycles, n)) for name in CYCLE_COLUMNS}
        store["saturated"] = np.empty((b, n_cycles, n), dtype=bool)
        block = {k: np.empty((_BLOCK_CYCLES, b, n), dtype=a.dtype) for k, a in store.items()}
        _BUFFERS[key] = (store, block)
    return _BUFFERS[key]


_BLOCK_CYCLES = 256
_STORED = ("q_ref", "d_hat", "u", "saturated")  # the CYCLE_COLUMNS besides q, from step_batch


def _starts(params: Sequence[ControllerParams], y0: np.ndarray) -> np.ndarray:
    """Where each member's reference starts (`controller.initial_state`)."""
    return np.stack(
        [
            start.start_positions(
                p.trajectory.q0_rad, y, p.position_quantum_rad, p.start_from_measured
            )
            for p, y in zip(params, y0, strict=True)
        ]
    )


def groups(scenarios: dict[int, Scenario], size: int) -> list[list[int]]:
    """Member ids in passes of at most ``size`` members sharing a group key, in id order."""
    by_key: dict[str, list[int]] = {}
    for member, s in scenarios.items():
        by_key.setdefault(group_key(s), []).append(member)
    out = []
    for ids in by_key.values():
        out.extend(ids[i : i + size] for i in range(0, len(ids), size))
    return out


__all__ = ["run_pass", "groups", "group_key", "merged_plant"]
