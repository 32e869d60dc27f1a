"""The layering of the stack: the simulator and the autopilot are each built on ``quadcore`` alone.

Walks every module's imports with ``ast`` (also those inside functions and under TYPE_CHECKING)
and fails on a crossing, so a shortcut from the flight code into the simulator cannot creep back.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "quadcore": {"sitl", "autopilot", "quadsim"},
    "sitl": {"autopilot", "quadsim"},
    "autopilot": {"sitl", "quadsim"},
}


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return found


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_crossing_imports(package: str) -> None:
    crossings = [
        f"{path.relative_to(ROOT)}:{line} imports {name}"
        for path in _modules(package)
        for line, name in _imports(path)
        if name.split(".")[0] in FORBIDDEN[package]
    ]
    assert not crossings, "\n".join(crossings)


def test_walker_sees_a_crossing(tmp_path: Path) -> None:
    """The check itself can fail: a function-level import is found."""
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from sitl.server import SimServer\n    return SimServer\n")
    assert (2, "sitl.server") in _imports(bad)


def test_control_does_not_import_trajectory() -> None:
    """autopilot.trajectory builds on autopilot.control, never the other way round (no cycle)."""
    crossings = [
        f"{path.relative_to(ROOT)}:{line} imports {name}"
        for path in sorted((ROOT / "autopilot" / "control").rglob("*.py"))
        for line, name in _imports(path)
        if name.startswith("autopilot.trajectory")
    ]
    assert not crossings, "\n".join(crossings)


OUTSIDE = ".." + "/shared"  # spelled in two pieces so that this file does not match itself


def test_no_reference_outside_the_repository() -> None:
    """A clone is complete: no file of the project points at the steering folder beside it."""
    offenders = [
        str(p.relative_to(ROOT))
        for pattern in ("*.py", "*.md", "*.toml", "Makefile")
        for p in ROOT.rglob(pattern)
        if ".venv" not in p.parts and "out" not in p.parts and OUTSIDE in p.read_text(errors="replace")
    ]
    assert not offenders, offenders
