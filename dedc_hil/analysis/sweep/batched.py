"""Many members in one numpy pass per cycle, without a batch axis in the core.

A chunk of B members of N links each runs as one bank of B*N links: the plant and the
controller are per-link arrays already, so their parameters are concatenated, and the
consensus graph becomes block-diagonal, as a CSR matrix (links of different members never
couple). What cannot differ between links is a value per scenario (the period, duration,
trajectory, drive units, consensus kp/kv, the DE's C(s) and compensate): members are grouped
by it (`group_key`).

Bit-identity with `simulate` of each member, and why it holds: every step is elementwise per
link except three products. The consensus product runs over a member's own row of the CSR
matrix, in column order, as the member's dense 3x3 product does (a dense block-diagonal
matrix would not: its matrix-vector kernel sums in another order, measured); the DE's
``c_x @ c_a_t`` and ``c_x @ c_c`` are row-wise products whose kernel gave the same bits for
(3, 2) and (3B, 2) (measured, and checked on random members by the tests). Disturbance
terms of the members are merged per (position in the member's list, timing) with zeros
outside the member's links: x + 0.0 is x, so each link sees its own terms in its own order.
The loop mirrors `simulate.run` step for step; issue 14 gives the core a batch axis and
folds the two into one.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence

import numpy as np
from scipy import sparse

from dedc_hil import simulate
from dedc_hil.analysis.sweep.members import CYCLE_COLUMNS, Columns
from dedc_hil.compose import controller_params
from dedc_hil.config import Disturbance, Plant, Scenario, per_link, to_plain
from dedc_hil.control import de as de_mod
from dedc_hil.control import stepper
from dedc_hil.control.controller import ControllerParams
from dedc_hil.control.link import LinkZoh
from dedc_hil.plant.links import LinkBank

# Parts of a scenario that may differ between the members of one pass (per-link arrays).
_PER_LINK_CONTROLLER = ("desired_model", "current_limit_A", "pd", "open_loop")


def group_key(scenario: Scenario) -> str:
    """Members with the same key can share a pass: the scenario less its per-link parts."""
    doc = to_plain(dataclasses.asdict(scenario))
    for key in ("name", "description", "plant", "disturbances"):
        doc.pop(key, None)
    c = doc.get("controller") or {}
    for key in _PER_LINK_CONTROLLER:
        c[key] = c.get(key) is not None  # which parts exist, not their values
    if c.get("consensus"):
        c["consensus"] = {**c["consensus"], "graph": None}
    return json.dumps(doc, sort_keys=True)


def _combine_de(ds: Sequence[de_mod.DEParams]) -> de_mod.DEParams:
    first = ds[0]
    for d in ds[1:]:
        for name in ("c_a_t", "c_b", "c_c"):
            if not np.array_equal(getattr(d, name), getattr(first, name)):
                raise ValueError(f"members of one pass differ in the DE's {name}")
        if d.c_d != first.c_d:
            raise ValueError("members of one pass differ in the DE's c_d")
    zoh = LinkZoh(
        *(
            np.concatenate([getattr(d.model_zoh, f) for d in ds])
            for f in ("phi_qv", "phi_vv", "gam_q", "gam_v")
        )
    )
    return dataclasses.replace(
        first,
        model_K=np.concatenate([d.model_K for d in ds]),
        model_J=np.concatenate([d.model_J for d in ds]),
        model_zoh=zoh,
    )


def combine_params(ps: Sequence[ControllerParams]) -> ControllerParams:
    """One ControllerParams for the members' links side by side."""
    out = {}
    for f in dataclasses.fields(ControllerParams):
        values = [getattr(p, f.name) for p in ps]
        first = values[0]
        if f.name == "n_links":
            out[f.name] = sum(values)
        elif first is None:
            if any(v is not None for v in values):
                raise ValueError(f"members of one pass differ in {f.name}")
            out[f.name] = None
        elif f.name == "laplacian":
            out[f.name] = sparse.block_diag(values, format="csr")
        elif f.name == "de":
            out[f.name] = _combine_de(values)
        elif isinstance(first, np.ndarray):
            out[f.name] = np.concatenate(values)
        else:
            if any(v != first for v in values):
                raise ValueError(f"members of one pass differ in {f.name}")
            out[f.name] = first
    return ControllerParams(**out)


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
        scenarios[0], plant=Plant(links=links), disturbances=terms, controller=None,
        trajectory=None,
    )


def run_pass(scenarios: Sequence[Scenario]) -> list[tuple[Columns, np.ndarray]]:
    """Every member's /cycle columns and last true position, from one pass over the cycles.

    The scenarios must share a `group_key`."""
    params = combine_params([controller_params(s) for s in scenarios])
    plant = merged_plant(scenarios)
    bank = LinkBank(plant)
    first = scenarios[0]
    cpr = None if first.drive is None else first.drive.encoder_counts_per_rev
    n_cycles = first.n_cycles
    width = params.n_links
    store = {name: np.empty((n_cycles, width)) for name in CYCLE_COLUMNS}
    store["saturated"] = np.empty((n_cycles, width), dtype=bool)
    along = stepper.Along()
    truth = None
    for k in range(n_cycles):
        m = bank.measure()
        if cpr is None:
            along, out = stepper.step(params, along, k, m.y_rad, m.dq_rad_s)
        else:
            along, out = stepper.step_counts(params, along, k, m.counts, cpr)
        truth = bank.apply(simulate.applied_current(plant, out))
        for name in CYCLE_COLUMNS:
            store[name][k] = getattr(out, name)
    t = np.arange(n_cycles) * first.period_s
    results = []
    offset = 0
    for s in scenarios:
        cut = slice(offset, offset + s.n_links)
        cols = Columns(t, *(np.ascontiguousarray(store[name][:, cut]) for name in CYCLE_COLUMNS))
        results.append((cols, truth.q[cut].copy()))
        offset += s.n_links
    return results


def groups(scenarios: dict[int, Scenario], size: int) -> list[list[int]]:
    """Member ids in passes of at most ``size`` members sharing a group key, in id order."""
    by_key: dict[str, list[int]] = {}
    for member, s in scenarios.items():
        by_key.setdefault(group_key(s), []).append(member)
    out = []
    for ids in by_key.values():
        out.extend(ids[i : i + size] for i in range(0, len(ids), size))
    return out


__all__ = ["run_pass", "groups", "group_key", "combine_params", "merged_plant"]
