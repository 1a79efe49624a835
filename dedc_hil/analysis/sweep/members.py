"""One member's row: its scenario run by the core `simulate` runs, its figures by `inspect`'s.

The figures are `analysis.metrics.ControlMetrics` folded over the run's /cycle columns in
the batches `inspect` folds a log in (`inspect.BATCH_ROWS`; a sum's bits depend on where it
is split), so a row equals `simulate` + `inspect --json --after S` of the member's printed
scenario, bit for bit (tests/integration/test_sweep_engines.py). Per member, over links:

- tracking_after_max_rad, tracking_after_rms_rad: the worst link's max |q_ref - q| and RMS
  over t >= after_s (inspect: per_link tracking_after_*);
- disagreement_after_max_rad: max |q_i - q_j| over pairs and cycles t >= after_s
  (inspect: control.disagreement_after_max_rad);
- d_hat_error_final_A: max over links of |D_hat - D_true| at the last cycle, D_true the true
  total input disturbance in A of the plant's K, (D_in + m g l cos q) / K, with q the true
  position of that cycle (/sim/truth); NaN when the scenario states no input disturbance
  (no d_in or mass term, no plant mass on a lever);
- saturated_s: the most saturated link's time at the limit (inspect: saturated_s);
- tracking_max_rad: max |q_ref - q| over the whole run; diverged: that above the spec's
  diverged_rad, or any figure not finite.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dedc_hil import simulate
from dedc_hil.analysis.inspect import BATCH_ROWS
from dedc_hil.analysis.metrics import ControlMetrics
from dedc_hil.analysis.sweep.spec import Spec, member_scenario, member_values
from dedc_hil.config import Scenario
from dedc_hil.plant import physics
from dedc_hil.plant.disturbance import Schedule

CYCLE_COLUMNS = ("q", "q_ref", "d_hat", "u", "saturated")


@dataclass
class Columns:
    """The /cycle columns ControlMetrics reads, (n_cycles, N) each (C-contiguous, as decoded)."""

    t: np.ndarray
    q: np.ndarray
    q_ref: np.ndarray
    d_hat: np.ndarray
    u: np.ndarray
    saturated: np.ndarray

    def rows(self, start: int, stop: int) -> Columns:
        return Columns(*(getattr(self, f)[start:stop] for f in ("t", *CYCLE_COLUMNS)))


def control_metrics(cols: Columns, after_s: float, period_s: float) -> ControlMetrics:
    metrics = ControlMetrics(after_s=after_s, period_s=period_s)
    for start in range(0, cols.t.shape[0], BATCH_ROWS):
        metrics.add(cols.rows(start, start + BATCH_ROWS))
    return metrics


def input_disturbance_A(scenario: Scenario, q_final_rad: np.ndarray) -> np.ndarray | None:
    """(D_in + m g l cos q) / K per link at the last cycle; None where none is stated."""
    links = scenario.plant.links
    stated = any(d.signal in ("d_in", "mass") for d in scenario.disturbances)
    if not stated and not any(link.mass_kg * link.lever_m > 0 for link in links):
        return None
    schedule = Schedule(scenario.disturbances, scenario.n_links, scenario.period_s)
    dist = schedule.at(scenario.n_cycles - 1)
    model = physics.make_plant(links, scenario.period_s)
    torque = dist.d_in_Nm + physics.load_torque_Nm(model, q_final_rad, dist.mass_kg)
    return torque / model.K


def figures(
    spec: Spec, scenario: Scenario, cols: Columns, q_truth_final_rad: np.ndarray
) -> dict[str, Any]:
    """The metric columns of a row (see the module docstring)."""
    m = control_metrics(cols, spec.metrics.after_s, scenario.period_s)
    after = m.tracking_after
    nan = float("nan")
    d_true = input_disturbance_A(scenario, q_truth_final_rad)
    d_err = nan if d_true is None else float(np.max(np.abs(m.d_hat_final - d_true)))
    out = {
        "tracking_after_max_rad": nan if after.max_abs is None else float(after.max_abs.max()),
        "tracking_after_rms_rad": nan if after.rms is None else float(after.rms.max()),
        "disagreement_after_max_rad": _or_nan(m.disagreement_after.max_rad),
        "d_hat_error_final_A": d_err,
        "saturated_s": float(m.saturated_s.max()),
        "tracking_max_rad": float(m.tracking.max_abs.max()),
    }
    finite = all(np.isfinite(v) for k, v in out.items() if k != "d_hat_error_final_A")
    out["diverged"] = bool(not finite or not out["tracking_max_rad"] <= spec.metrics.diverged_rad)
    return out


def _or_nan(x: float | None) -> float:
    return float("nan") if x is None else x


def value_columns(spec: Spec, member: int) -> dict[str, float]:
    """Each varied value of the member; an axis drawn per element gives NAME[i] columns."""
    out: dict[str, float] = {}
    for name, value in member_values(spec, member).items():
        if isinstance(value, list):
            out.update({f"{name}[{i}]": v for i, v in enumerate(value)})
        else:
            out[name] = float(value)
    return out


def row(
    spec: Spec, member: int, scenario: Scenario, cols: Columns, q_truth_final: np.ndarray
) -> dict[str, Any]:
    return {
        "member": member,
        **value_columns(spec, member),
        **figures(spec, scenario, cols, q_truth_final),
    }


def trace_columns(trace: simulate.Trace) -> Columns:
    return Columns(trace.t, *(trace.cycle[name] for name in CYCLE_COLUMNS))


def run_member(spec: Spec, member: int) -> dict[str, Any]:
    """One member through `simulate.run` itself: the reference every engine must equal."""
    scenario = member_scenario(spec, member)
    trace = simulate.run(scenario, keep_trace=True)
    return row(spec, member, scenario, trace_columns(trace), trace.truth["q"][-1])
