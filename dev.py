#!/usr/bin/env python3
"""Set up and run the project on a fresh machine with only Python 3.11+.

    python3 dev.py run [ARGS...]    set up .venv (the runtime only), then `formation run ARGS`
                                    (default paper-triangle, into a new folder
                                    runs/paper-triangle-<n>)
    python3 dev.py test [ARGS...]   set up .venv with the test extras, then `pytest ARGS`; as
                                    root with apt-get also the container engine of the compose
                                    test (podman, debootstrap, docker-compose)
    python3 dev.py figures [ARGS]   set up .venv with the test extras, then regenerate every
                                    measured block of the README and docs from real runs
                                    (tools/figures.py)

Set-up is idempotent: a second call reuses .venv unless pyproject.toml changed or it lacks an
extra the command needs (a .venv set up by `test` serves `run` as it is).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / "bin"


def sh(*cmd: str, **kw) -> None:
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, **kw)


# What each command installs into .venv: `run` the runtime only (pyproject's dependencies),
# `test` and `figures` the test extras too (pytest, hypothesis, Dask, Ray, the ROS 2 oracles).
EXTRAS = {"run": (), "test": ("test",), "figures": ("test",)}


def install_args(extras: tuple[str, ...]) -> list[str]:
    """The pip arguments that install this package (editable) with ``extras``."""
    spec = f"{ROOT}[{','.join(extras)}]" if extras else str(ROOT)
    return ["install", "-q", "-e", spec]


def setup(extras: tuple[str, ...] = ()) -> None:
    if sys.version_info < (3, 11):  # noqa: UP036 - dev.py runs before anything is checked
        sys.exit(f"dev.py: Python 3.11 or newer is needed, this is {sys.version.split()[0]}")
    stamp = VENV / ".installed"
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    try:
        text = stamp.read_text()
        # before the extras were recorded, the stamp was the hash alone (with the test extras)
        had = {"pyproject": want, "extras": ["test"]} if text == want else json.loads(text)
    except (OSError, ValueError):
        had = {}
    have = (
        set(had.get("extras", ()))
        if isinstance(had, dict) and had.get("pyproject") == want
        else None
    )
    if have is not None and set(extras) <= have and (BIN / "formation").exists():
        return
    if not (BIN / "python").exists():
        sh(sys.executable, "-m", "venv", str(VENV))
    sh(str(BIN / "python"), "-m", "pip", "install", "-q", "--upgrade", "pip")
    sh(str(BIN / "python"), "-m", "pip", *install_args(extras))
    stamp.write_text(
        json.dumps({"pyproject": want, "extras": sorted(set(extras) | (have or set()))})
    )


# Debian's packages of the compose test (tests/test_compose.py): docker-compose validates
# docker/compose.yaml and drives podman's Docker API; debootstrap makes the image's base.
ENGINE_PACKAGES = {
    "docker-compose": "docker-compose",
    "podman": "podman",
    "debootstrap": "debootstrap",
}


def container_engine() -> None:
    """Install what the compose test needs, as root with apt-get (best effort: where it cannot,
    the test says why and skips)."""
    missing = [pkg for cmd, pkg in ENGINE_PACKAGES.items() if shutil.which(cmd) is None]
    if not missing or os.geteuid() != 0 or not shutil.which("apt-get"):
        return
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    try:
        sh("apt-get", "update", "-qq", stdout=subprocess.DEVNULL, env=env)
        sh("apt-get", "install", "-y", "-qq", *missing, stdout=subprocess.DEVNULL, env=env)
    except subprocess.CalledProcessError:
        print(f"dev.py: {' '.join(missing)} could not be installed; the compose test will say so")


def node_clients() -> None:
    """Foxglove's own TypeScript clients (tests/js, from npm) that the tests check the project
    against; skipped with a note where Node.js is missing (their tests then say so)."""
    js = ROOT / "tests" / "js"
    npm = shutil.which("npm")
    if npm is None or not (js / "package-lock.json").exists():
        print(
            "dev.py: npm not found; the tests against Foxglove's own clients will skip", flush=True
        )
        return
    stamp = js / "node_modules" / ".installed"
    want = hashlib.sha256((js / "package-lock.json").read_bytes()).hexdigest()
    if stamp.exists() and stamp.read_text() == want:
        return
    try:
        sh(npm, "ci", "--no-audit", "--no-fund", "--loglevel=error", cwd=js)
        stamp.write_text(want)
    except subprocess.CalledProcessError:
        print(
            "dev.py: npm ci failed; the tests against Foxglove's own clients will fail", flush=True
        )


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("run", "test", "figures"):
        print(__doc__)
        return 2
    setup(EXTRAS[argv[0]])
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    if argv[0] == "run":
        args = argv[1:] or ["paper-triangle"]  # into a new runs/paper-triangle-<n>, printed
        return subprocess.call([str(BIN / "formation"), "run", *args], cwd=ROOT, env=env)
    if argv[0] == "figures":
        return subprocess.call(
            [str(BIN / "python"), "-m", "tools.figures", *argv[1:]], cwd=ROOT, env=env
        )
    container_engine()
    node_clients()
    return subprocess.call([str(BIN / "python"), "-m", "pytest", *argv[1:]], cwd=ROOT, env=env)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
