"""The layout's layers read top down: formation -> world -> agents -> protocol, nothing upward."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("protocol", "agents", "world", "formation")  # each may import only those before it


def imported_packages(path: Path) -> set[tuple[str, int]]:
    """Top-level project packages that ``path`` imports (anywhere in the file), with the line."""
    out: set[tuple[str, int]] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {(a.name.split(".")[0], node.lineno) for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add((node.module.split(".")[0], node.lineno))
    return {(m, n) for m, n in out if m in LAYERS}


@pytest.mark.parametrize("package", LAYERS)
def test_no_package_imports_a_layer_above_it(package: str) -> None:
    allowed = set(LAYERS[: LAYERS.index(package) + 1])
    upward = [
        f"{p.relative_to(ROOT)}:{line} imports {mod}"
        for p in sorted((ROOT / package).rglob("*.py"))
        for mod, line in sorted(imported_packages(p))
        if mod not in allowed
    ]
    assert not upward, upward


def test_the_world_holds_only_the_world_and_its_log() -> None:
    modules = {p.stem for p in (ROOT / "world").glob("*.py")}
    # ros2server: the world server's ROS 2 part (issue 19: the world serves ROS 2 robots)
    assert modules == {
        "__init__",
        "physics",
        "scenario",
        "server",
        "recorder",
        "mcaplog",
        "ros2server",
        "faultlog",  # the recorder's replay of the run's own fault model (issue 17)
    }
