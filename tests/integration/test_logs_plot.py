"""`dedc-hil plot`: several logs side by side (like the paper's Fig. 9), truth overlaid, any
number of links, long logs thinned in bounded memory."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from dedc_hil.analysis.plot import Thinner, load_for_plot
from dedc_hil.cli import main
from dedc_hil.recorder import schemas
from dedc_hil.recorder.writer import McapLog
from tests.unit.helpers import SCENARIOS


@pytest.fixture(scope="module")
def fig9(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    folder = tmp_path_factory.mktemp("fig9")
    logs = []
    for name in ("fig9a_pd", "fig9b_consensus", "fig9c_consensus_de"):
        out = folder / f"{name}.mcap"
        assert main(["simulate", str(SCENARIOS / f"{name}.yaml"), "--out", str(out)]) == 0
        logs.append(out)
    return logs


def test_three_logs_side_by_side_with_truth(fig9, tmp_path: Path, capsys) -> None:
    out = tmp_path / "fig9.png"
    titles = ["PD", "PD + consensus", "PD + consensus + DE"]
    argv = ["plot", *map(str, fig9), "-o", str(out)]
    for title in titles:
        argv += ["--title", title]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert text.count("5000 cycles") == 3 and str(out) in text
    image = matplotlib.image.imread(out)
    height, width = image.shape[:2]
    assert width > 2.5 * height / 2 and image.std() > 0.05  # three columns, not blank
    loaded = load_for_plot(fig9[0])
    assert loaded.n_cycles == 5000 and loaded.n_truth == 5000
    assert set(loaded.truth) == {"t", "q", "i"}  # the truth overlay is there to draw


def test_titles_must_match_the_logs(fig9, tmp_path: Path, capsys) -> None:
    argv = ["plot", str(fig9[0]), str(fig9[1]), "-o", str(tmp_path / "x.png"), "--title", "a"]
    assert main(argv) == 2
    assert "one per log" in capsys.readouterr().err


def write_many_links(path: Path, n_links: int, n: int) -> None:
    rng = np.random.default_rng(0)
    meta = {"version": "t", "config": "", "scenario": f"{n_links} links", "mode": "lockstep"}
    with McapLog(path, meta) as log:
        for k in range(n):
            rec = {"seq": k, "t": k * 1e-3, "saturated": [False] * n_links}
            for name in schemas.CYCLE_LINK_FLOAT_FIELDS:
                rec[name] = rng.standard_normal(n_links)
            log.write_cycle(rec, k * 1_000_000)


@pytest.mark.parametrize("n_links", [1, 2, 9])
def test_any_number_of_links(tmp_path: Path, n_links: int) -> None:
    log = tmp_path / "links.mcap"
    write_many_links(log, n_links, 400)
    out = tmp_path / "links.png"
    assert main(["plot", str(log), "-o", str(out)]) == 0
    assert out.stat().st_size > 10_000


def test_thinner_keeps_every_kth_row_within_its_bound() -> None:
    rng = np.random.default_rng(3)
    thin = Thinner(("t",), max_points=1000)
    total = 0
    while total < 123_457:
        n = int(rng.integers(1, 5000))
        thin.add(_Part(total, n))
        total += n
        assert len(thin.columns()["t"]) <= 2 * 1000 + 5000
    kept = thin.columns()["t"]
    assert kept[0] == 0 and np.all(kept % thin.stride == 0)
    assert np.array_equal(kept, np.arange(0, total, thin.stride))
    assert 1000 <= kept.size <= 2000


class _Part:
    def __init__(self, start: int, n: int) -> None:
        self.t = np.arange(start, start + n)

    def __len__(self) -> int:
        return self.t.size


def test_an_emulator_truth_recording_plots_too(tmp_path: Path, capsys) -> None:
    rng = np.random.default_rng(2)
    log = tmp_path / "truth.mcap"
    meta = {"version": "t", "config": "", "scenario": "emulator", "mode": "lockstep"}
    with McapLog(log, meta) as mcap_log:
        for k in range(300):
            rec = {"seq": k, "t": k * 1e-3}
            rec.update({name: rng.standard_normal(3) for name in schemas.TRUTH_LINK_FLOAT_FIELDS})
            mcap_log.write_truth(rec, k * 1_000_000)
    assert main(["plot", str(log), "-o", str(tmp_path / "t.png")]) == 0
    assert "0 cycles, 300 truth samples" in capsys.readouterr().out


@pytest.fixture(scope="module")
def many(tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """simulate logs of 6 links (fig9c's repeated) and 12 (the shipped sim_12links)."""
    from tests.unit.many_links import scenario_file

    folder = tmp_path_factory.mktemp("many")
    logs = {}
    for n in (6, 12):
        out = folder / f"links{n}.mcap"
        assert main(["simulate", str(scenario_file(folder, n)), "--out", str(out)]) == 0
        logs[n] = out
    return logs


def legend_texts(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


@pytest.mark.parametrize("n_links", [6, 12])
def test_six_links_each_in_its_colour_twelve_in_bands_per_group(many, n_links, tmp_path: Path):
    from dedc_hil.analysis.figures import plt
    from dedc_hil.analysis.plot import figure

    fig = figure([load_for_plot(many[n_links])])
    ax_q, ax_u, _, ax_dis = fig.axes
    labels = legend_texts(ax_q)
    if n_links == 6:
        assert labels == ["reference"] + [f"link {j}" for j in range(1, 7)] + ["truth (dashed)"]
        colours = [line.get_color() for line in ax_q.get_lines()[1:7]]
        assert len(set(colours)) == 6  # no two links share a colour
        assert legend_texts(ax_dis) == ["max over all pairs", "mean over all pairs"]
    else:
        groups = ["links 1-3", "links 4-6", "links 7-9", "links 10-12"]
        assert labels == ["reference", *(f"{g} (mean, band min..max)" for g in groups)] + [
            "truth (dashed)"
        ]
        assert len(ax_q.collections) == 4 and len(ax_u.collections) == 4  # one band per group
        assert legend_texts(ax_dis)[2:] == [f"max within {g}" for g in groups]
        # The band of links 1-3 spans exactly their min..max of q.
        c = load_for_plot(many[n_links]).cycles
        (path,) = ax_q.collections[0].get_paths()
        ys = path.vertices[:, 1]
        assert np.isclose(ys.min(), c["q"][:, :3].min()) and np.isclose(
            ys.max(), c["q"][:, :3].max()
        )
    plt.close(fig)
    out = tmp_path / "many.png"
    assert main(["plot", str(many[n_links]), "-o", str(out)]) == 0
    image = matplotlib.image.imread(out)
    assert image.std() > 0.05


def test_plot_merges_truth_logs_split_per_bus(many, tmp_path: Path, capsys) -> None:
    from tests.unit.many_links import split_truth

    a, b = tmp_path / "bus0.mcap", tmp_path / "bus1.mcap"
    split_truth(many[12], [(a, list(range(1, 7)), True), (b, list(range(7, 13)), True)])
    merged = load_for_plot(many[12], truth_paths=[b, a])
    own = load_for_plot(many[12])
    for name in ("t", "q", "i"):
        assert np.array_equal(merged.truth[name], own.truth[name]), name
    out = tmp_path / "t.png"
    assert main(["plot", str(many[12]), "--truth", str(a), "--truth", str(b), "-o", str(out)]) == 0
    assert "5000 cycles, 5000 truth samples" in capsys.readouterr().out
    argv = ["plot", str(many[6]), str(many[12]), "--truth", str(a), "-o", str(out)]
    assert main(argv) == 2
    assert "--truth: goes with one log" in capsys.readouterr().err
    assert main(["plot", str(many[12]), "--truth", str(a), "-o", str(out)]) == 2
    assert "no truth log holds link(s) 7, 8, 9, 10, 11, 12 of 12" in capsys.readouterr().err
