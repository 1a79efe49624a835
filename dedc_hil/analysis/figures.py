"""The paper's simulation figures (Figs. 7, 8 and 9) drawn from dedc-hil logs.

Each function takes logs already read (``recorder.reader.read_log``) and returns a matplotlib
Figure; callers save it. The reference curves that are not in a log (G* U, the plant's own
response G U) are computed from the logged scenario's models with scipy.signal, so a figure
shows what the DE achieved against what the models predict.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy import signal  # noqa: E402

from dedc_hil.analysis.links import group_label, link_groups  # noqa: E402
from dedc_hil.config import Scenario, from_mapping, parse_yaml  # noqa: E402

# Six, for six links each in a colour of its own (analysis/links.py); red is the reference.
LINK_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink")


def link_colour(j: int) -> str:
    return LINK_COLOURS[j % len(LINK_COLOURS)]


def draw_links(ax, t: np.ndarray, y: np.ndarray, *, lw: float = 1.0, legend: bool = True) -> None:
    """Per-link columns `y` (n, links) against `t`: a line per link up to six links, beyond
    that a band (min to max over the group) and the group's mean per group of links."""
    groups = link_groups(y.shape[1])
    if groups is None:
        for j in range(y.shape[1]):
            label = f"link {j + 1}" if legend else None
            ax.plot(t, y[:, j], color=link_colour(j), lw=lw, label=label)
        return
    for g, links in enumerate(groups):
        part = y[:, links.start : links.stop]
        colour = link_colour(g)
        ax.fill_between(t, part.min(axis=1), part.max(axis=1), color=colour, alpha=0.25, lw=0)
        label = f"{group_label(links)} (mean, band min..max)" if legend else None
        ax.plot(t, part.mean(axis=1), color=colour, lw=lw, label=label)


def draw_truth(ax, t: np.ndarray, y: np.ndarray) -> None:
    """The emulator's truth dashed over `draw_links`' lines: per link, or per group's mean."""
    groups = link_groups(y.shape[1]) or [range(j, j + 1) for j in range(y.shape[1])]
    for g, links in enumerate(groups):
        label = "truth (dashed)" if g == 0 else None
        mean = y[:, links.start : links.stop].mean(axis=1)
        ax.plot(t, mean, "--", color="k", lw=0.6, label=label)


def scenario_of(log) -> Scenario:
    return from_mapping(Scenario, parse_yaml(log.metadata["config"]))


def _model_response(K: float, J: float, B: float, t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Position of K / (J s^2 + B s) for the current u(t) held between samples."""
    _, y, _ = signal.lsim((np.array([K]), np.array([J, B, 0.0])), u, t, interp=False)
    return y


def fig7(log_a, log_b, log_c) -> plt.Figure:
    """Estimation (7a), compensation (7b), shaping (7c), as in the paper's Fig. 7."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    sa = scenario_of(log_a)
    c = log_a.cycles
    d_in = sa.disturbances[0].value
    k = sa.plant.links[0].K
    ax = axes[0]
    ax.plot(c.t, c.d_hat[:, 0], label="D_hat (DE estimate)")
    ax.plot(
        c.t,
        np.where(c.t >= sa.disturbances[0].t_s, d_in / k, 0.0),
        "k--",
        label=f"D_in / K = {d_in / k:.3f} A",
    )
    ax.set(title="Fig. 7 (left): disturbance estimation", xlabel="t (s)", ylabel="current (A)")
    ax.legend(loc="lower right")

    for ax, log, title in (
        (axes[1], log_b, "Fig. 7 (centre): input + output disturbance compensation"),
        (axes[2], log_c, "Fig. 7 (right): dynamics shaping"),
    ):
        s = scenario_of(log)
        c = log.cycles
        m = s.controller.desired_model
        plant = s.plant.links[0]
        desired = _model_response(m.K, m.J, m.B, c.t, c.u_outer[:, 0])
        own = _model_response(plant.K, plant.J, plant.B, c.t, c.u_outer[:, 0])
        ax.plot(c.t, desired, "k--", label="desired output G* U")
        ax.plot(c.t, own, ":", color="grey", label="plant alone G U (no DE, no disturbance)")
        ax.plot(c.t, c.q[:, 0], label="output y (measured)")
        ax.set(title=title, xlabel="t (s)", ylabel="position (rad)")
        for d in s.disturbances:
            ax.axvline(d.t_s, color="tab:red", lw=0.6, alpha=0.6)
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig


def fig8(log_c) -> plt.Figure:
    """Shaping error G* U - y (left) and the total disturbance estimate D_hat (right)."""
    s = scenario_of(log_c)
    c = log_c.cycles
    m = s.controller.desired_model
    desired = _model_response(m.K, m.J, m.B, c.t, c.u_outer[:, 0])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    axes[0].plot(c.t, desired - c.q[:, 0])
    axes[0].set(
        title="Fig. 8 (left): dynamics shaping error G* U - y", xlabel="t (s)", ylabel="error (rad)"
    )
    axes[1].plot(c.t, c.d_hat[:, 0])
    axes[1].set(
        title="Fig. 8 (right): total disturbance estimate D_hat",
        xlabel="t (s)",
        ylabel="current (A)",
    )
    for ax in axes:
        for d in s.disturbances:
            ax.axvline(d.t_s, color="tab:red", lw=0.6, alpha=0.6)
    fig.tight_layout()
    return fig


def link_positions(logs, titles) -> plt.Figure:
    """Positions of every link against the reference, one panel per log (Figs. 9 and 10)."""
    fig, axes = plt.subplots(1, len(logs), figsize=(5 * len(logs), 4.2), sharey=True, squeeze=False)
    for ax, log, title in zip(axes[0], logs, titles, strict=True):
        c = log.cycles
        ax.plot(c.t, c.q_ref[:, 0], color="tab:red", lw=2.0, label="desired trajectory")
        draw_links(ax, c.t, c.q)
        ax.set(title=title, xlabel="t (s)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("position (rad)")
    axes[0][0].legend(loc="lower right")
    fig.tight_layout()
    return fig


def fig9(log_a, log_b, log_c) -> plt.Figure:
    return link_positions(
        (log_a, log_b, log_c),
        (
            "Fig. 9 (left): PD only",
            "Fig. 9 (centre): PD + consensus",
            "Fig. 9 (right): PD + consensus + DE",
        ),
    )
