"""Output paths (MCAP logs, an exported config): proved writable before the work that fills
them starts, and an OSError on one told as a bad config is (ConfigError: one line, exit 2).

Why before, and why exit 2: `dedc-hil run` opens its log only once the drives are reset and
configured; a log that cannot be written then was a traceback and exit 1, and under systemd
exit 1 restarts the service, which resets the drives again, and again. A bad output is the
user's to fix, as a bad config is (the unit's RestartPreventExitStatus=2).
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from dedc_hil.config.loader import ConfigError

PROBE_PREFIX = ".dedc-hil-probe-"


def os_error(exc: OSError) -> str:
    """An OSError as the messages name it, e.g. ``Operation not permitted (EPERM)``."""
    name = errno.errorcode.get(exc.errno) if exc.errno is not None else None
    text = exc.strerror or str(exc)
    return f"{text} ({name})" if name else text


def folder_problem(folder: str | Path) -> str | None:
    """Why no file can be created in ``folder``, or None.

    Proved by creating one (and removing it), the step the log itself takes, so whatever
    refuses it says so here: modes, an immutable folder (chattr +i), a read-only mount, a
    full inode table, a quota. os.access asks only about permissions, and with the real
    user id, not the effective one the file would be made with.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return f"{folder} is not a folder" if folder.exists() else f"{folder} does not exist"
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=PROBE_PREFIX)
    except OSError as exc:
        return f"cannot create a file in {folder}: {os_error(exc)}"
    os.close(fd)
    with contextlib.suppress(OSError):  # made by us a moment ago: nothing to report if it stays
        os.unlink(probe)
    return None


def file_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot be written (created, or written over), or None: its folder's
    problem, or its own (a folder, an immutable file)."""
    path = Path(path)
    folder = path.parent
    if not folder.exists():
        return f"folder {folder} does not exist"
    return folder_problem(folder) or _own_problem(path)


def _own_problem(path: Path) -> str | None:
    """Why ``path``, in a folder that takes new files, cannot be written, or None."""
    if path.is_dir():
        return f"{path} is a folder"
    if path.exists():
        try:
            with open(path, "ab"):  # append, no byte written: the file stays as it is
                pass
        except OSError as exc:
            return f"cannot write {path}: {os_error(exc)}"
    return None


def check_output_file(path: str | Path, where: str) -> None:
    """ConfigError ``where: problem`` unless ``path`` can be written (`file_problem`)."""
    _refuse(file_problem(path), where)


def check_output_folder(folder: str | Path, where: str) -> None:
    """ConfigError ``where: problem`` unless ``folder`` takes a new file (`folder_problem`)."""
    _refuse(folder_problem(folder), where)


def check_output_dir(out: str | Path, names: tuple[str, ...], where: str) -> None:
    """A folder a command fills: where it is not there yet (the command makes it), its parent
    must take it; where it is, it must take new files and each of ``names`` in it (the files
    written over) be writable. The folder is proved once, not once per name."""
    out = Path(out)
    if not out.exists():
        check_output_folder(out.parent, where)
        return
    check_output_folder(out, where)
    for name in names:
        _refuse(_own_problem(out / name), where)


def _refuse(problem: str | None, where: str) -> None:
    if problem is not None:
        raise ConfigError(f"{where}: {problem}")


@contextlib.contextmanager
def output_errors(path: str | Path, where: str) -> Iterator[None]:
    """An OSError while writing ``path`` (a folder changed since it was proved, a full disk)
    as one line naming the path and the error (ConfigError, exit 2), not a traceback."""
    try:
        yield
    except OSError as exc:
        failed = exc.filename if exc.filename is not None else path
        raise ConfigError(f"{where}: {failed}: {os_error(exc)}") from None
