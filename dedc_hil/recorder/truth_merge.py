"""/sim/truth of several logs merged by link: one emulator per bus, one truth log each.

With several buses (issue 15) each bus's `dedc-sim` records the truth of the links it holds;
`merge_truth` streams those logs side by side and yields `Truth` batches with every scenario
link in its own column, as one emulator for all links would have written them.

Which links a log holds: its `dedc_hil` metadata key `links` (JSON list of scenario link
numbers, counting from 1, in the order of the log's columns), else the logs take the links
in the order given (the scenario's links map in order onto the buses). Together the logs must
hold every link once: an overlap, a gap or a column count that differs from the list is a
`TruthMergeError`, one line.

Rows are matched by `seq` (the emulator's cycle k, the same on every bus in lockstep), or by
row number for a log without it (`simulate`); a sample whose key is not in every log (one
emulator ran longer) is left out and counted in `unmatched`. Bounded memory: at most about a
batch per log is held.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from dedc_hil.recorder.columns import Truth
from dedc_hil.recorder.paths import PathSpec
from dedc_hil.recorder.scan import DEFAULT_BATCH, LogScan
from dedc_hil.recorder.schemas import TRUTH

LINKS_KEY = "links"  # metadata key of a truth log: the scenario links it holds


class TruthMergeError(ValueError):
    """Truth logs that cannot be merged (links overlap, missing, or miscounted); one line."""


def links_from_metadata(metadata: dict[str, str], where: str) -> tuple[int, ...] | None:
    """The scenario links (0-based) a log's `links` metadata names, or None without the key."""
    text = metadata.get(LINKS_KEY)
    if text is None:
        return None
    try:
        links = json.loads(text)
    except json.JSONDecodeError:
        links = None
    if not isinstance(links, list) or not all(isinstance(j, int) and j >= 1 for j in links):
        raise TruthMergeError(
            f"{where}: metadata `{LINKS_KEY}` must be a JSON list of link numbers from 1, "
            f"got {text!r}"
        )
    return tuple(j - 1 for j in links)


def assign_links(
    claimed: Sequence[tuple[int, ...] | None],
    widths: Sequence[int],
    n_links: int | None,
    names: Sequence[str],
) -> list[tuple[int, ...]]:
    """Each log's links (0-based): its own claim, else the lowest links no log claims, in the
    order given. Checked: every link of 0..n_links-1 exactly once (n_links None: as many as
    the logs hold)."""
    seen: dict[int, str] = {}
    for name, claim, width in zip(names, claimed, widths, strict=True):
        if claim is None:
            continue
        if len(claim) != width:
            raise TruthMergeError(
                f"{name}: metadata `{LINKS_KEY}` names {len(claim)} links, its /sim/truth has "
                f"{width}"
            )
        for j in claim:
            if j in seen:
                raise TruthMergeError(
                    f"truth logs overlap: link {j + 1} is in {seen[j]} and {name}"
                )
            seen[j] = name
    free = (j for j in range(sum(widths) + len(seen)) if j not in seen)
    out = []
    for name, claim, width in zip(names, claimed, widths, strict=True):
        if claim is None:
            claim = tuple(next(free) for _ in range(width))
            seen.update((j, name) for j in claim)
        out.append(claim)
    total = n_links if n_links is not None else len(seen)
    beyond = sorted(j + 1 for j in seen if j >= total)
    if beyond:
        where = ", ".join(sorted({seen[j - 1] for j in beyond}))
        raise TruthMergeError(
            f"truth logs hold link(s) {_list(beyond)} beyond the scenario's {total} ({where})"
        )
    missing = [j + 1 for j in range(total) if j not in seen]
    if missing:
        raise TruthMergeError(f"no truth log holds link(s) {_list(missing)} of {total}")
    return out


def _list(links: list[int]) -> str:
    return ", ".join(map(str, links))


@dataclass
class TruthSource:
    """One truth log of a merge: where it is, the links it holds, how it was read."""

    name: str
    links: tuple[int, ...] = ()
    links_from: str = "order"  # "metadata" (its `links` key) or "order" (as given)
    count: int = 0  # samples read
    files: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return {
            "path": self.name,
            "links": [j + 1 for j in self.links],
            "links_from": self.links_from,
            "samples": self.count,
            "complete": all(f.complete for f in self.files),
        }


class _Stream:
    """One log's truth batches, with the rows not yet merged and their keys."""

    def __init__(self, scan: LogScan, fields_: Iterable[str] | None) -> None:
        self.parts = scan.parts({TRUTH.topic}, truth_fields=fields_)
        self.pending: Truth | None = None
        self.keys = np.empty(0, dtype=np.int64)
        self.rows = 0  # rows read so far (the key of a log without seq)
        self.done = False

    def pull(self) -> Truth | None:
        for _, part in self.parts:
            if len(part):
                return part
        self.done = True
        return None

    def drain(self) -> int:
        """Read the rest of the log without keeping it; the rows read."""
        n = 0
        while (part := self.pull()) is not None:
            n += len(part)
        self.rows += n
        return n

    def add(self, part: Truth) -> None:
        if part.seq is not None and (part.seq >= 0).all():
            keys = part.seq.astype(np.int64)
        else:
            keys = self.rows + np.arange(len(part), dtype=np.int64)
        self.rows += len(part)
        self.pending = part if self.pending is None else Truth.concatenate([self.pending, part])
        self.keys = np.concatenate((self.keys, keys))

    def take(self, upto: int) -> tuple[Truth, np.ndarray]:
        """The pending rows with key <= upto (removed from pending)."""
        n = int(np.searchsorted(self.keys, upto, side="right"))
        head, keys = _rows(self.pending, slice(0, n)), self.keys[:n]
        self.pending = _rows(self.pending, slice(n, None))
        self.keys = self.keys[n:]
        return head, keys


def _rows(tr: Truth, index: slice | np.ndarray) -> Truth:
    return Truth(
        **{
            f.name: None if getattr(tr, f.name) is None else getattr(tr, f.name)[index]
            for f in fields(Truth)
        }
    )


class TruthMerge:
    """The merged truth of several logs (see the module); iterate to get `Truth` batches."""

    def __init__(
        self,
        paths: Sequence[PathSpec],
        *,
        n_links: int | None = None,
        batch: int = DEFAULT_BATCH,
        fields_: Iterable[str] | None = None,
    ) -> None:
        if not paths:
            raise ValueError("no truth log to merge")
        self.scans = [LogScan(p, batch=batch) for p in paths]
        self.sources = [TruthSource(name=str(s.paths[0])) for s in self.scans]
        self.n_links = n_links
        self.fields = None if fields_ is None else tuple(fields_)
        self.unmatched = 0  # samples left out: their key is not in every log

    def __iter__(self) -> Iterator[Truth]:
        streams = [_Stream(scan, self.fields) for scan in self.scans]
        firsts = [s.pull() for s in streams]
        if any(part is None for part in firsts):
            empty = [src.name for src, p in zip(self.sources, firsts, strict=True) if p is None]
            raise TruthMergeError(f"no /sim/truth in {', '.join(empty)}")
        self._assign(firsts)
        for stream, part in zip(streams, firsts, strict=True):
            stream.add(part)
        while True:
            for stream in streams:
                if not stream.keys.size and not stream.done:
                    part = stream.pull()
                    if part is not None:
                        stream.add(part)
            if any(not s.keys.size for s in streams):
                break  # a log ended: what the others hold beyond it can never match
            # Rows up to the smallest last key are complete in every log.
            upto = min(int(s.keys[-1]) for s in streams)
            merged = self._merge([s.take(upto) for s in streams])
            if merged is not None:
                yield merged
        for stream in streams:
            self.unmatched += stream.keys.size + stream.drain()
        for src, stream, scan in zip(self.sources, streams, self.scans, strict=True):
            src.count = stream.rows
            src.files = scan.files

    def _assign(self, firsts: list[Truth]) -> None:
        claimed = []
        for scan, src in zip(self.scans, self.sources, strict=True):
            claim = links_from_metadata(scan.metadata, src.name)
            src.links_from = "order" if claim is None else "metadata"
            claimed.append(claim)
        widths = [p.n_links for p in firsts]
        names = [s.name for s in self.sources]
        for src, links in zip(
            self.sources, assign_links(claimed, widths, self.n_links, names), strict=True
        ):
            src.links = links
        self.n_links = sum(widths)

    def _merge(self, heads: list[tuple[Truth, np.ndarray]]) -> Truth | None:
        common = heads[0][1]
        for _, keys in heads[1:]:
            common = np.intersect1d(common, keys, assume_unique=True)
        self.unmatched += sum(keys.size - common.size for _, keys in heads)
        if not common.size:
            return None
        picked = [
            (_rows(tr, np.searchsorted(keys, common)), src.links)
            for (tr, keys), src in zip(heads, self.sources, strict=True)
        ]
        first = picked[0][0]
        cols: dict[str, np.ndarray | None] = {}
        for f in fields(Truth):
            like = getattr(first, f.name)
            if like is None or like.ndim == 1:
                cols[f.name] = like  # t, seq, log time: the first log's
                continue
            out = np.empty((common.size, self.n_links), dtype=like.dtype)
            for tr, links in picked:
                out[:, list(links)] = getattr(tr, f.name)
            cols[f.name] = out
        return Truth(**cols)
