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
            out |= {(layer_of(a.name), node.lineno) for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add((layer_of(node.module), node.lineno))
    return {(m, n) for m, n in out if m in LAYERS}


def layer_of(module: str) -> str:
    """The layer a dotted module name belongs to: ``formation.agents.laws`` -> ``agents`` (the
    three lower folders install under the distribution's namespace), ``formation.run`` ->
    ``formation``; a bare ``agents``/``world``/``protocol`` is a stale pre-namespace import."""
    parts = module.split(".")
    if parts[0] == "formation" and len(parts) > 1 and parts[1] in LAYERS[:3]:
        return parts[1]
    return parts[0] if parts[0] != "formation" else "formation"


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
        "scenario",  # re-exports scenario_model, _load, _checks, _reference (issue 34 item 4)
        "scenario_model",
        "scenario_load",
        "scenario_checks",
        "scenario_reference",
        "server",
        "recorder",  # the process; re-exports recorder_intake and recorder_derive
        "recorder_intake",
        "recorder_derive",
        "mcaplog",  # re-exports mcaplog_schemas, _scene, _writer, _reader
        "mcaplog_schemas",
        "mcaplog_scene",
        "mcaplog_writer",
        "mcaplog_reader",
        "ros2server",
        "faultlog",  # the recorder's replay of the run's own fault model (issue 17)
    }


def test_no_module_imports_a_bare_generic_top_level_name() -> None:
    """Issue 34 item 5: ``agents``, ``world`` and ``protocol`` are generic names that other
    distributions install too (openai-agents installs ``agents``); every import goes through
    ``formation.``."""
    bare = [
        f"{p.relative_to(ROOT)}:{node.lineno}"
        for top in ("agents", "world", "protocol", "formation", "tests", "bench")
        for p in sorted((ROOT / top).rglob("*.py"))
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8")))
        if (
            isinstance(node, ast.ImportFrom)
            and node.level == 0
            and node.module
            and node.module.split(".")[0] in LAYERS[:3]
        )
        or (
            isinstance(node, ast.Import)
            and any(a.name.split(".")[0] in LAYERS[:3] for a in node.names)
        )
    ]
    assert not bare, bare


@pytest.mark.slow
def test_the_wheel_installs_one_top_level_package(tmp_path: Path) -> None:
    """The built wheel (what `pip install .` and the image install) holds one top-level package,
    ``formation``, with the three folders under it: nothing can collide with another
    distribution's ``agents``, ``world`` or ``protocol``."""
    import subprocess
    import sys
    import zipfile

    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path), str(ROOT)],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"formation"}, tops
    for sub in (
        "agents/laws.py",
        "world/server.py",
        "protocol/codec.py",
        "world/scenarios/paper-triangle.toml",
    ):
        assert f"formation/{sub}" in names, sub
