"""Fault injection: which faults are active on which node at which cycle of the physics clock.

A plan of `FaultSpec`s (from config/sim.yaml, the control socket or SIGUSR1) becomes a list of
`ActiveFault`s. The emulator asks at every SYNC what to do with each node's TPDO and its
encoder reading; the answers depend only on the cycle index and a seeded RNG per fault, so
a lockstep run with faults is as repeatable as one without.
"""

from __future__ import annotations

import logging
import random
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from sim_device.config import FaultSpec

log = logging.getLogger("sim_device")

ONE_SHOT = frozenset({"drive_fault", "reset"})  # fire once per node instead of acting per SYNC


class TpdoAction(Enum):
    SEND = "send"
    DROP = "drop"
    DELAY = "delay"
    WRONG_DLC = "wrong_dlc"


@dataclass
class ActiveFault:
    id: int
    spec: FaultSpec
    start: int  # first cycle
    until: int | None  # first cycle after the window
    nodes: frozenset[int]
    rng: random.Random
    frozen_counts: dict[int, int] = field(default_factory=dict)  # freeze_encoder
    fired: set[int] = field(default_factory=set)  # one-shot kinds: nodes already hit

    def covers(self, k: int) -> bool:
        return k >= self.start and (self.until is None or k < self.until)

    def as_dict(self) -> dict:
        return {
            "id": self.id,
            "kind": self.spec.kind,
            "nodes": sorted(self.nodes),
            "from_cycle": self.start,
            "until_cycle": self.until,
        }


class FaultInjector:
    def __init__(self, node_ids: tuple[int, ...], period_s: float, seed: int = 0):
        self.node_ids = node_ids
        self.period_s = period_s
        self.seed = seed
        self.faults: list[ActiveFault] = []
        self._next_id = 1
        self._column = {node_id: j for j, node_id in enumerate(node_ids)}

    @property
    def active(self) -> bool:
        return bool(self.faults)

    def add(self, spec: FaultSpec, now_cycle: int = 0) -> ActiveFault:
        """Activate ``spec``; without a start of its own it starts at ``now_cycle``."""
        fid = self._next_id
        self._next_id += 1
        start = spec.start_cycle(self.period_s, default=now_cycle)
        seed = spec.seed if spec.seed is not None else self.seed * 1_000_003 + fid
        nodes = frozenset(spec.nodes if spec.nodes is not None else self.node_ids)
        unknown = nodes - set(self.node_ids)
        if unknown:
            raise ValueError(f"nodes {sorted(unknown)} are not emulated")
        fault = ActiveFault(fid, spec, start, spec.until_cycle, nodes, random.Random(seed))
        self.faults.append(fault)
        log.warning(
            "fault #%d %s on nodes %s from cycle %d%s",
            fid,
            spec.kind,
            sorted(nodes),
            start,
            "" if spec.until_cycle is None else f" until {spec.until_cycle}",
        )
        return fault

    def clear(self, fault_id: int | None = None) -> int:
        """Remove one fault (or all); returns how many went."""
        before = len(self.faults)
        self.faults = [f for f in self.faults if fault_id is not None and f.id != fault_id]
        removed = before - len(self.faults)
        if removed:
            log.warning("faults cleared: %d", removed)
        return removed

    def listing(self) -> list[dict]:
        return [f.as_dict() for f in self.faults]

    def expire(self, k: int) -> None:
        """Forget faults whose window has passed (keeps the per-SYNC checks short)."""
        if any(f.until is not None and k >= f.until for f in self.faults):
            self.faults = [f for f in self.faults if f.until is None or k < f.until]

    # -- queries, in the emulator's order at SYNC k -----------------------------------------

    def silent(self, node_id: int, k: int) -> bool:
        return any(
            f.spec.kind == "silent" and node_id in f.nodes and f.covers(k) for f in self.faults
        )

    def encoder_offsets(self, k: int, n_links: int) -> np.ndarray:
        """The glitch offsets (increments) LinkBank adds to the readings of cycle k."""
        out = np.zeros(n_links, dtype=np.int64)
        for f in self.faults:
            if f.spec.kind == "glitch_encoder" and f.covers(k):
                for node_id in f.nodes:
                    out[self._column[node_id]] += f.spec.counts
        return out

    def freeze(self, k: int, counts: np.ndarray) -> np.ndarray:
        """Readings held at their value from the first cycle of a freeze window."""
        out = counts
        for f in self.faults:
            if f.spec.kind != "freeze_encoder":
                continue
            if not f.covers(k):
                f.frozen_counts.clear()
                continue
            if out is counts:
                out = counts.copy()
            for node_id in f.nodes:
                j = self._column[node_id]
                held = f.frozen_counts.setdefault(node_id, int(counts[j]))
                out[j] = held
        return out

    def events_due(self, k: int) -> list[tuple[int, FaultSpec]]:
        """(node, spec) of the one-shot faults (a drive fault, a reset) to fire now: each fires
        once per node, at the first SYNC of its window."""
        due = []
        for f in self.faults:
            if f.spec.kind in ONE_SHOT and f.covers(k):
                for node_id in sorted(f.nodes - f.fired):
                    f.fired.add(node_id)
                    due.append((node_id, f.spec))
        return due

    def tpdo_action(self, node_id: int, k: int) -> tuple[TpdoAction, float | int]:
        """What happens to this node's TPDO of cycle k (first matching fault wins)."""
        for f in self.faults:
            kind = f.spec.kind
            if node_id not in f.nodes or not f.covers(k):
                continue
            if kind == "drop_tpdo":
                if f.rng.random() < f.spec.probability:
                    return TpdoAction.DROP, 0
            elif kind == "delay_tpdo":
                if f.rng.random() < f.spec.probability:
                    return TpdoAction.DELAY, f.spec.delay_s
            elif kind == "wrong_dlc":
                return TpdoAction.WRONG_DLC, f.spec.dlc
        return TpdoAction.SEND, 0

    def floods(self, k: int) -> list[ActiveFault]:
        return [f for f in self.faults if f.spec.kind == "flood" and f.covers(k)]
