"""Scenarios and logs with more links than the paper's three, for the 6- and 12-link paths.

`repeated_fig9c(groups)` is fig9c with its three Table II links repeated `groups` times, each
group under its own load (fig9c's loads times 1, 0.5, 1.5, -1, ...); consensus over all links on
fig9c's complete graph. The 12-link case is the shipped `sim_12links` (a ring).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import yaml

from dedc_hil.recorder.reader import read_log
from dedc_hil.recorder.writer import McapLog
from tests.unit.helpers import SCENARIOS, scenario_dict

GROUP_LOAD_SCALE = (1.0, 0.5, 1.5, -1.0)


def repeated_fig9c(groups: int) -> dict:
    data = copy.deepcopy(scenario_dict("fig9c_consensus_de"))
    links = data["plant"]["links"]
    data["plant"]["links"] = [dict(link) for _ in range(groups) for link in links]
    (load,) = data["disturbances"]
    base = list(load["value"])
    load["value"] = [GROUP_LOAD_SCALE[g % 4] * v for g in range(groups) for v in base]
    data["name"] = f"fig9c_x{groups}"
    data["description"] = f"fig9c's links {groups} times over (tests)"
    return data


def scenario_file(folder: Path, n_links: int) -> Path:
    """A scenario YAML with `n_links` links: 12 is the shipped one, else fig9c repeated."""
    if n_links == 12:
        return SCENARIOS / "sim_12links.yaml"
    assert n_links % 3 == 0
    path = folder / f"fig9c_x{n_links // 3}.yaml"
    path.write_text(yaml.safe_dump(repeated_fig9c(n_links // 3), sort_keys=False))
    return path


def split_truth(
    log: Path, out: list[tuple[Path, list[int], bool]], *, seq: bool = True, rows: int = -1
) -> None:
    """Write the /sim/truth of `log` as one truth log per (path, links from 1, say which):
    what one emulator per bus records. `say which`: the metadata `links` key is written.
    `rows` >= 0: only the first `rows` samples (an emulator that stopped early)."""
    tr = read_log(log).truth
    n = len(tr) if rows < 0 else rows
    for path, links, claim in out:
        meta = {"version": "test", "config": "", "scenario": "split", "mode": "lockstep"}
        if claim:
            meta["links"] = json.dumps(links)
        cols = [j - 1 for j in links]
        with McapLog(path, meta) as sink:
            for k in range(n):
                rec: dict = {"t": float(tr.t[k])}
                if seq:
                    rec["seq"] = k
                for name in ("q", "dq", "i", "d_in", "d_out"):
                    rec[name] = np.asarray(getattr(tr, name)[k, cols])
                sink.write_truth(rec, int(tr.log_time_ns[k]))
