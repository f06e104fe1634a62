"""dev.py: what each command installs (issue 32 item 4): `run` the runtime only, `test` the test
tools too, and a .venv set up for one serves the other when it already has what it needs."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# only the test extras bring these (pyproject's `test`); the runtime must not
TEST_ONLY = {"pytest", "hypothesis", "ruff", "ray", "dask", "distributed", "rosbags",
             "mcap-ros2-support", "zenoh-ros2-sdk", "pytest-timeout"}  # fmt: skip


def _dev():
    spec = importlib.util.spec_from_file_location("dev", REPO / "dev.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _would_install(args: list[str], tmp_path: Path) -> set[str]:
    """What pip would install for dev.py's arguments into an empty environment (its resolver,
    `--dry-run --report`, nothing installed)."""
    report = tmp_path / "report.json"
    assert args[0] == "install"
    cmd = [sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed",
           "--report", str(report), *args[1:]]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr[-2000:]
    return {i["metadata"]["name"].lower() for i in json.loads(report.read_text())["install"]}


@pytest.mark.slow
def test_dev_run_installs_the_runtime_only_and_dev_test_the_test_tools(tmp_path: Path) -> None:
    dev = _dev()
    run = _would_install(dev.install_args(dev.EXTRAS["run"]), tmp_path)
    assert {"formation-zenoh", "eclipse-zenoh", "numpy", "mcap", "pymunk", "matplotlib",
            "foxglove-sdk"} <= run  # fmt: skip
    assert run & TEST_ONLY == set()
    # `test` (and `figures`) the same package with its test extras (their resolution costs as
    # much again, and pyproject's `test` list is the one that names them)
    for cmd in ("test", "figures"):
        assert dev.install_args(dev.EXTRAS[cmd]) == ["install", "-q", "-e", f"{REPO}[test]"]


@pytest.fixture
def fake_venv(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """dev.py with its .venv in tmp_path (already made, `formation` in it) and its shell calls
    recorded instead of run."""
    dev = _dev()
    venv = tmp_path / ".venv"
    (venv / "bin").mkdir(parents=True)
    for name in ("python", "formation"):
        (venv / "bin" / name).write_text("")
    monkeypatch.setattr(dev, "VENV", venv)
    monkeypatch.setattr(dev, "BIN", venv / "bin")
    calls: list[tuple[str, ...]] = []
    monkeypatch.setattr(dev, "sh", lambda *cmd, **kw: calls.append(cmd))
    want = hashlib.sha256((REPO / "pyproject.toml").read_bytes()).hexdigest()
    return dev, venv / ".installed", want, calls


def _installed(calls: list[tuple[str, ...]]) -> list[str]:
    return [c[-1] for c in calls if "-e" in c]


def test_a_venv_with_the_test_extras_serves_run_and_not_the_reverse(fake_venv) -> None:
    dev, stamp, want, calls = fake_venv
    stamp.write_text(json.dumps({"pyproject": want, "extras": ["test"]}))
    dev.setup(dev.EXTRAS["run"])
    assert calls == []  # nothing to install
    stamp.write_text(json.dumps({"pyproject": want, "extras": []}))
    dev.setup(dev.EXTRAS["test"])
    assert _installed(calls) == [f"{REPO}[test]"]
    assert json.loads(stamp.read_text()) == {"pyproject": want, "extras": ["test"]}


def test_a_changed_pyproject_or_an_old_stamp(fake_venv) -> None:
    dev, stamp, want, calls = fake_venv
    stamp.write_text(json.dumps({"pyproject": "0" * 64, "extras": ["test"]}))
    dev.setup(dev.EXTRAS["run"])
    assert _installed(calls) == [str(REPO)]  # pyproject changed: the runtime again, alone
    assert json.loads(stamp.read_text()) == {"pyproject": want, "extras": []}
    calls.clear()
    stamp.write_text(want)  # the stamp before extras were recorded: set up by `test`
    dev.setup(dev.EXTRAS["test"])
    assert calls == []
