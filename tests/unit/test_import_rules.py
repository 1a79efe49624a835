"""DESIGN.md's import rules (Layout), read from the source with `ast`, so the house stays built.

Rules are written by room (the first name under ``dedc_hil``, or ``sim_device``), never by
file, so a module that moves between files of a room or a new module in a room is covered
without touching this test. Every import counts, also one inside a function, and relative
imports are resolved. A room may always import itself.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("dedc_hil", "sim_device")

# Rooms that compose the others: any room of dedc_hil, never the emulator (but see DEMO).
COMPOSERS = frozenset({"runtime", "analysis", "cli", "compose", "simulate"})
ANY_DEDC_HIL = "any room of dedc_hil"

LEAVES = frozenset({"dedc_hil.resources", "dedc_hil.threads"})

# room -> the other rooms it may import. "dedc_hil" alone is the package's __init__.
ALLOWED: dict[str, frozenset[str]] = {
    "dedc_hil.control": frozenset(),
    "dedc_hil.config": frozenset(),
    # Leaf utilities any room may use: where the shipped files are (package data) and how a
    # helper thread leaves the control thread's SCHED_FIFO and CPU (fieldbus and recorder
    # start helper threads and may not import runtime).
    "dedc_hil.resources": frozenset({"dedc_hil.config"}),
    "dedc_hil.threads": frozenset(),
    "dedc_hil.plant": frozenset({"dedc_hil.control", "dedc_hil.config"}),
    "dedc_hil.fieldbus": frozenset({"dedc_hil.control", "dedc_hil.config"} | LEAVES),
    "dedc_hil.recorder": frozenset({"dedc_hil.control", "dedc_hil.config"} | LEAVES),
    "dedc_hil": frozenset(),
    "sim_device": frozenset(
        {
            "dedc_hil",
            "dedc_hil.control",
            "dedc_hil.plant",
            "dedc_hil.fieldbus",
            "dedc_hil.recorder",
            "dedc_hil.config",
        }
        | LEAVES
    ),
}
# The one composition root that may wire the emulator in.
DEMO = "dedc_hil.runtime.demo"


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def room_of(module: str) -> str | None:
    """``dedc_hil.X`` for anything in dedc_hil/X(.py), ``sim_device``, or None (not ours)."""
    parts = module.split(".")
    if parts[0] == "sim_device":
        return "sim_device"
    if parts[0] != "dedc_hil":
        return None
    return "dedc_hil" if len(parts) == 1 else f"dedc_hil.{parts[1]}"


def imported_modules(
    tree: ast.AST, module: str, is_package: bool, root: Path
) -> list[tuple[int, str]]:
    """(line, module) of every import in the tree. ``from P import n`` imports P.n where n is
    a module of ``root`` (``from dedc_hil import plant``), P where n is a name of P's."""
    package = module if is_package else module.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            folder = root.joinpath(*target.split("."))
            names_p = False  # a name defined in P itself (not a submodule) imports P
            for alias in node.names:
                sub = folder / alias.name
                if sub.is_dir() or sub.with_suffix(".py").is_file():
                    found.append((node.lineno, f"{target}.{alias.name}"))
                else:
                    names_p = True
            if names_p:
                found.append((node.lineno, target))
    return found


def check(root: Path) -> list[str]:
    """Every import of ``root``'s packages that DESIGN.md's rules forbid, one line each."""
    violations = []
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            module = module_name(path, root)
            room = room_of(module)
            tree = ast.parse(path.read_text(), str(path))
            seen = set()
            for line, target in imported_modules(tree, module, path.name == "__init__.py", root):
                target_room = room_of(target)
                if target_room is None or target_room == room or (line, target_room) in seen:
                    continue
                seen.add((line, target_room))
                verdict = _verdict(module, room, target_room)
                if verdict:
                    rel = path.relative_to(root)
                    violations.append(f"{rel}:{line}: {room} imports {target}: {verdict}")
    return violations


def _verdict(module: str, room: str, target_room: str) -> str | None:
    if target_room == "sim_device":
        if module == DEMO:
            return None
        return "nothing in dedc_hil imports sim_device except the demo"
    if room.startswith("dedc_hil.") and room.split(".")[1] in COMPOSERS:
        return None
    allowed = ALLOWED.get(room)
    if allowed is None:
        return f"{room} is not a room of DESIGN.md's layout (add its rule here)"
    if target_room in allowed:
        return None
    if room == "sim_device" and target_room.split(".")[-1] in COMPOSERS:
        return "sim_device never imports runtime or analysis"
    permitted = ", ".join(sorted(allowed)) or "nothing of the project"
    return f"{room} may import {permitted}"


def test_the_tree_keeps_designs_import_rules():
    assert check(ROOT) == []


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return tmp_path


CLEAN = {
    "dedc_hil/__init__.py": '__version__ = "0"\n',
    "dedc_hil/config.py": "",
    "dedc_hil/control/__init__.py": "",
    "dedc_hil/control/link.py": "import numpy\n",
    "dedc_hil/plant/__init__.py": "",
    "dedc_hil/plant/physics.py": "from dedc_hil.control.link import x\nfrom ..config import y\n",
    "dedc_hil/fieldbus/__init__.py": "",
    "dedc_hil/fieldbus/cia402.py": "from dedc_hil.control import units\n",
    "dedc_hil/recorder/__init__.py": "from . import writer\n",
    "dedc_hil/recorder/writer.py": "",
    "dedc_hil/runtime/__init__.py": "",
    "dedc_hil/runtime/demo.py": "def f():\n    from sim_device.emulator import Emulator\n",
    "dedc_hil/runtime/daemon.py": "from dedc_hil import plant, recorder\n",
    "dedc_hil/analysis/__init__.py": "",
    "dedc_hil/simulate.py": "from dedc_hil.plant.links import LinkBank\n",
    "sim_device/__init__.py": "",
    "sim_device/emulator.py": "from dedc_hil import __version__\n"
    "from dedc_hil.plant import links\n",
}


def test_a_clean_synthetic_tree_passes(tmp_path):
    assert check(_tree(tmp_path, CLEAN)) == []


def test_each_forbidden_import_is_reported_exactly(tmp_path):
    bad = {
        # inside a function, and relative: both count
        "dedc_hil/control/link.py": "import numpy\ndef f():\n    from ..fieldbus import cia402\n",
        "dedc_hil/plant/physics.py": "from dedc_hil.control.link import x\n"
        "from dedc_hil.recorder import writer\n",
        "dedc_hil/simulate.py": "import sim_device.emulator\n",
        "sim_device/emulator.py": "from dedc_hil.runtime import daemon\n",
        "dedc_hil/config.py": "from dedc_hil import control\n",
        "dedc_hil/newroom.py": "from dedc_hil import config\n",
    }
    found = check(_tree(tmp_path, {**CLEAN, **bad}))
    assert found == [
        "dedc_hil/config.py:1: dedc_hil.config imports dedc_hil.control: "
        "dedc_hil.config may import nothing of the project",
        "dedc_hil/control/link.py:3: dedc_hil.control imports dedc_hil.fieldbus.cia402: "
        "dedc_hil.control may import nothing of the project",
        "dedc_hil/newroom.py:1: dedc_hil.newroom imports dedc_hil.config: "
        "dedc_hil.newroom is not a room of DESIGN.md's layout (add its rule here)",
        "dedc_hil/plant/physics.py:2: dedc_hil.plant imports dedc_hil.recorder.writer: "
        "dedc_hil.plant may import dedc_hil.config, dedc_hil.control",
        "dedc_hil/simulate.py:1: dedc_hil.simulate imports sim_device.emulator: "
        "nothing in dedc_hil imports sim_device except the demo",
        "sim_device/emulator.py:1: sim_device imports dedc_hil.runtime.daemon: "
        "sim_device never imports runtime or analysis",
    ]
