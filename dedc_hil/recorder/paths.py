"""Log paths: a file, a glob, a list, or the name a rotating log set was written under."""

from __future__ import annotations

import glob
import os
import re
from collections.abc import Iterable
from pathlib import Path

PathSpec = str | os.PathLike[str] | Iterable[str | os.PathLike[str]]
_ROTATED = re.compile(r"^(?P<stem>.*)_(?P<index>\d{4,})\.mcap$")


def _rotation_key(path: Path) -> tuple[str, int]:
    match = _ROTATED.match(path.name)
    if match is None:
        return (path.name, -1)
    return (match["stem"], int(match["index"]))


def resolve_paths(spec: PathSpec) -> list[Path]:
    """A file, a glob, a list of files, or the `<stem>.mcap` a rotating log was named after."""
    if isinstance(spec, str | os.PathLike):
        text = os.fspath(spec)
        if any(ch in text for ch in "*?["):
            paths = [Path(p) for p in glob.glob(text)]
        elif os.path.exists(text):
            paths = [Path(text)]
        else:
            base = Path(text)
            pattern = glob.escape(str(base.with_name(base.stem))) + "_[0-9][0-9][0-9][0-9]*.mcap"
            paths = [Path(p) for p in glob.glob(pattern) if _ROTATED.match(Path(p).name)]
        if not paths:
            raise FileNotFoundError(f"no MCAP log at {text}")
        return sorted(paths, key=_rotation_key)
    return [Path(p) for p in spec]
