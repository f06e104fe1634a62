#!/usr/bin/env python3
"""Set up and run the project on a fresh machine with only Python 3.11+.

    python3 dev.py run [ARGS...]    set up .venv, then `formation run ARGS` (default paper-triangle,
                                    into a new folder runs/paper-triangle-<n>)
    python3 dev.py test [ARGS...]   set up .venv (with the test extras), then `pytest ARGS`
    python3 dev.py figures [ARGS]   set up .venv, then regenerate every measured block of the
                                    README and docs from real runs (tools/figures.py)

Set-up is idempotent: a second call reuses .venv unless pyproject.toml changed.
"""

from __future__ import annotations

import hashlib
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


def setup() -> None:
    if sys.version_info < (3, 11):  # noqa: UP036 - dev.py runs before anything is checked
        sys.exit(f"dev.py: Python 3.11 or newer is needed, this is {sys.version.split()[0]}")
    stamp = VENV / ".installed"
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if stamp.exists() and stamp.read_text() == want and (BIN / "formation").exists():
        return
    if not (BIN / "python").exists():
        sh(sys.executable, "-m", "venv", str(VENV))
    sh(str(BIN / "python"), "-m", "pip", "install", "-q", "--upgrade", "pip")
    sh(str(BIN / "python"), "-m", "pip", "install", "-q", "-e", f"{ROOT}[test]")
    stamp.write_text(want)


def compose_validator() -> None:
    """Debian's docker-compose validates docker/compose.yaml in the tests (best effort)."""
    if shutil.which("docker-compose") or os.geteuid() != 0 or not shutil.which("apt-get"):
        return
    try:
        sh("apt-get", "update", "-qq", stdout=subprocess.DEVNULL)
        sh("apt-get", "install", "-y", "-qq", "docker-compose", stdout=subprocess.DEVNULL)
    except subprocess.CalledProcessError:
        print("dev.py: docker-compose could not be installed; its test will say so", flush=True)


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
    setup()
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    if argv[0] == "run":
        args = argv[1:] or ["paper-triangle"]  # into a new runs/paper-triangle-<n>, printed
        return subprocess.call([str(BIN / "formation"), "run", *args], cwd=ROOT, env=env)
    if argv[0] == "figures":
        return subprocess.call(
            [str(BIN / "python"), "-m", "tools.figures", *argv[1:]], cwd=ROOT, env=env
        )
    compose_validator()
    node_clients()
    return subprocess.call([str(BIN / "python"), "-m", "pytest", *argv[1:]], cwd=ROOT, env=env)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
