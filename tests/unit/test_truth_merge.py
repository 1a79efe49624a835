"""/sim/truth of several logs (one emulator per bus) merged by link, as `inspect --truth` reads
them: split from one simulate log, the merge gives back that log's truth bit for bit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dedc_hil.analysis.inspect import inspect_log
from dedc_hil.cli import main
from dedc_hil.recorder.reader import TruthMerge, TruthMergeError, read_log, read_truth
from dedc_hil.recorder.truth_merge import assign_links
from tests.unit.many_links import scenario_file, split_truth

FIELDS = ("t", "q", "dq", "i", "d_in", "d_out")


@pytest.fixture(scope="module")
def log12(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("twelve")
    out = folder / "s12.mcap"
    assert main(["simulate", str(scenario_file(folder, 12)), "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("seq", [True, False], ids=["by seq", "by row (no seq)"])
def test_two_truth_logs_split_from_one_merge_back_bit_for_bit(
    log12: Path, tmp_path: Path, seq: bool
) -> None:
    a, b = tmp_path / "bus0.mcap", tmp_path / "bus1.mcap"
    # Bus 1 names its links in the metadata, bus 0 does not: it takes the links left, 1..6.
    split = [(a, [1, 2, 3, 4, 5, 6], False), (b, [7, 8, 9, 10, 11, 12], True)]
    split_truth(log12, split, seq=seq)
    whole = read_log(log12).truth
    # Given in either order, with a small batch so the merge crosses batch boundaries.
    for paths in ([a, b], [b, a]):
        merge = TruthMerge(paths, n_links=12, batch=777)
        merged = type(whole).concatenate(list(merge))
        for name in FIELDS:
            assert np.array_equal(getattr(merged, name), getattr(whole, name)), name
        assert merge.unmatched == 0
        by_path = {s.name: s for s in merge.sources}
        assert by_path[str(a)].links == tuple(range(6)) and by_path[str(a)].links_from == "order"
        assert by_path[str(b)].links == tuple(range(6, 12))
        assert by_path[str(b)].links_from == "metadata"
    assert np.array_equal(read_truth(a, b).q, whole.q)


def test_inspect_with_truth_logs_reports_the_merged_truth(log12: Path, tmp_path: Path, capsys):
    a, b = tmp_path / "bus0.mcap", tmp_path / "bus1.mcap"
    split_truth(log12, [(a, [7, 8, 9, 10, 11, 12], True), (b, [1, 2, 3, 4, 5, 6], True)])
    own = inspect_log(log12)["truth"]
    argv = ["inspect", str(log12), "--json", "--truth", str(a), "--truth", str(b)]
    assert main(argv) == 0
    merged = json.loads(capsys.readouterr().out)["truth"]
    for key in ("count", "n_links", "q_final_rad", "i_max_A", "d_in_max_Nm", "d_out_max_rad"):
        assert merged[key] == own[key], key
    assert own["sources"] is None and merged["unmatched"] == 0
    assert [s["links"] for s in merged["sources"]] == [[7, 8, 9, 10, 11, 12], [1, 2, 3, 4, 5, 6]]
    assert main(["inspect", str(log12), "--truth", str(a), "--truth", str(b)]) == 0
    table = capsys.readouterr().out
    assert f"{a}: links 7, 8, 9, 10, 11, 12 (metadata), 5000 samples" in table


def test_samples_missing_from_one_log_are_left_out_and_counted(log12: Path, tmp_path: Path):
    a, b = tmp_path / "bus0.mcap", tmp_path / "bus1.mcap"
    split_truth(log12, [(a, list(range(1, 7)), True), (b, list(range(7, 13)), True)])
    short = tmp_path / "short.mcap"
    full = read_log(b).truth
    # Bus 1's emulator stopped 1000 samples early: only the cycles both hold are merged.
    split_truth(log12, [(short, list(range(7, 13)), True)], rows=len(full) - 1000)
    merge = TruthMerge([a, short], n_links=12, batch=1000)
    merged = type(full).concatenate(list(merge))
    assert len(merged) == len(full) - 1000 and merge.unmatched == 1000
    assert [s.count for s in merge.sources] == [len(full), len(full) - 1000]
    assert np.array_equal(merged.q[:, 6:], full.q[: len(full) - 1000])


def test_overlapping_or_missing_links_are_one_clear_error(log12: Path, tmp_path: Path, capsys):
    a, b = tmp_path / "bus0.mcap", tmp_path / "bus1.mcap"
    split_truth(log12, [(a, [1, 2, 3, 4, 5, 6], True), (b, [4, 5, 6, 7, 8, 9], True)])
    assert main(["inspect", str(log12), "--truth", str(a), "--truth", str(b)]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"dedc-hil inspect: truth logs overlap: link 4 is in {a} and {b}"
    assert main(["inspect", str(log12), "--truth", str(a)]) == 2
    assert "no truth log holds link(s) 7, 8, 9, 10, 11, 12 of 12" in capsys.readouterr().err
    assert main(["inspect", str(log12), "--truth", str(a), "--truth", str(a), "--truth", str(a)])
    assert "overlap: link 1" in capsys.readouterr().err


def test_link_assignment_rules() -> None:
    names = ["a", "b", "c"]
    # Claimed links first; the logs that claim none take the lowest free links, in order.
    assert assign_links([None, (0, 1, 2), None], [3, 3, 3], 9, names) == [
        (3, 4, 5),
        (0, 1, 2),
        (6, 7, 8),
    ]
    with pytest.raises(TruthMergeError, match="names 2 links, its /sim/truth has 3"):
        assign_links([(0, 1), None, None], [3, 3, 3], 9, names)
    with pytest.raises(TruthMergeError, match=r"link\(s\) 10, 11, 12 beyond the scenario's 9"):
        assign_links([None, None, None], [3, 3, 6], 9, names)
    assert assign_links([None, None], [2, 4], None, names[:2]) == [(0, 1), (2, 3, 4, 5)]


def test_export_csv_writes_the_merged_truth(log12: Path, tmp_path: Path, capsys) -> None:
    a, b = tmp_path / "bus0.mcap", tmp_path / "bus1.mcap"
    split_truth(log12, [(a, list(range(7, 13)), True), (b, list(range(1, 7)), True)])
    own, merged = tmp_path / "own", tmp_path / "merged"
    assert main(["export", str(log12), "--csv", str(own)]) == 0
    argv = ["export", str(log12), "--csv", str(merged), "--truth", str(a), "--truth", str(b)]
    assert main(argv) == 0
    assert "/sim/truth: 5000 rows" in capsys.readouterr().out
    # Same header (q_1..q_12, ...) and values; seq filled in (the split logs carry it).
    own_lines = (own / "sim_truth.csv").read_text().splitlines()
    merged_lines = (merged / "sim_truth.csv").read_text().splitlines()
    assert own_lines[0] == merged_lines[0] and len(own_lines) == len(merged_lines) == 5001
    for k in (1, 2500, 5000):
        mine, theirs = own_lines[k].split(","), merged_lines[k].split(",")
        assert mine[0] == theirs[0] and mine[2:] == theirs[2:] and theirs[1] == str(k - 1)
    assert main(["export", str(log12), "--candump", str(tmp_path / "x.log"), "--truth", str(a)])
    assert "--truth: goes with --csv" in capsys.readouterr().err
