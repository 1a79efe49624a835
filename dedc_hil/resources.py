"""The shipped configuration files (config/ in the source tree), wherever the package runs.

config/ is installed as the package ``dedc_hil_config`` (setup.py maps it), so
importlib.resources finds the same files from a checkout's editable install and from a wheel
in any site-packages; no path is computed from ``__file__``. The files must lie on a file
system (a wheel unpacked by pip, not a zip import): the EDS and scenario loaders want paths.
"""

from __future__ import annotations

import shutil
from importlib.resources import files
from pathlib import Path

from dedc_hil.config import ConfigError, Plant, load_plant_part
from dedc_hil.config.outputs import check_output_folder, output_errors

PACKAGE = "dedc_hil_config"
# Not configuration: the package's own module files.
_NOT_SHIPPED = {"__init__.py", "__pycache__"}


def config_dir() -> Path:
    """The folder holding the shipped dedc-hil.yaml, sim.yaml, drive.eds, scenarios/, ..."""
    root = files(PACKAGE)
    if not isinstance(root, Path):
        raise RuntimeError(f"{PACKAGE} is not on a file system ({root!r}); install it unzipped")
    return root


def shipped(relative: str) -> Path:
    """A shipped file by its path inside config/, e.g. ``shipped("scenarios/hil_fig9c.yaml")``."""
    return config_dir() / relative


# The paper's Table II links live in one shipped scenario; code and tests take them from there
# instead of copying the numbers.
TABLE_II_SCENARIO = "scenarios/fig9a_pd.yaml"


def table_ii_plant() -> Plant:
    """The paper's Table II links (B from Table I), as config/scenarios/fig9a_pd.yaml has them."""
    return load_plant_part(shipped(TABLE_II_SCENARIO)).plant


def shipped_files() -> list[Path]:
    """Every shipped configuration file, relative to config_dir(), sorted."""
    root = config_dir()
    return sorted(
        p.relative_to(root)
        for p in root.rglob("*")
        if p.is_file() and not _NOT_SHIPPED.intersection(p.relative_to(root).parts)
    )


def export_config(dest: str | Path, *, force: bool = False) -> list[Path]:
    """Copy the shipped configuration into ``dest`` (created), keeping its layout so the
    relative paths inside dedc-hil.yaml (drive.eds, scenarios/...) still resolve.

    Refuses (ConfigError, nothing written) when a file would be overwritten, unless ``force``:
    an export is meant for a user to edit, and a second export must not undo the edits. So
    does a ``dest`` that is a file or takes no new file; an OSError while copying (a full
    disk) is one line naming the file, as those are (ConfigError, exit 2).
    """
    dest = Path(dest)
    relative = shipped_files()
    if dest.exists() and not dest.is_dir():
        raise ConfigError(f"export: {dest} exists and is not a folder")
    if not force:
        existing = [str(dest / r) for r in relative if (dest / r).exists()]
        if existing:
            more = f" and {len(existing) - 1} more" if len(existing) > 1 else ""
            raise ConfigError(f"{existing[0]}{more}: exists; use --force to overwrite")
    root = config_dir()
    written = []
    with output_errors(dest, "export"):
        dest.mkdir(parents=True, exist_ok=True)
        check_output_folder(dest, "export")  # before the first file: all or nothing
        for r in relative:
            target = dest / r
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(root / r, target)
            written.append(target)
    return written
