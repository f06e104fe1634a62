"""The folder a run writes into (``formation run --out DIR [--force]``): a new
``runs/<scenario>-<n>`` by default, an existing run's folder refused unless ``--force``, which
clears the run's own files and nothing else."""

from __future__ import annotations

import os
import re
from pathlib import Path

from formation.overrides import (
    CliError,
)

RUNS_DIR = "runs"  # without --out, a run goes to RUNS_DIR/<scenario>-<n>, n = 1, 2, ...
# What marks a folder as a run's (what `formation run` writes into it) ...
RUN_MARKS = ("run.mcap", "summary.json", "logs/world.log")
# ... and what --force clears of it: the run's own files and the review's figures, nothing else.
RUN_ENTRIES = ("run.mcap", "summary.json", "logs", "figures")


def is_run_dir(path: Path) -> bool:
    """Whether ``path`` holds a run of `formation run` (its log, summary or world log)."""
    return any((path / m).exists() for m in RUN_MARKS)


def _os_text(e: OSError) -> str:
    """An OSError in one line: what failed and on which path, without errno noise."""
    why = e.strerror or str(e)
    return f"{e.filename}: {why}" if e.filename else why


def prepare_out(out: str | None, name: str, force: bool, runs: str = RUNS_DIR) -> Path:
    """The folder a run writes into, created and checked writable before anything starts.

    ``out`` None: a new folder ``runs/<name>-<n>`` (the next free n). An existing run's folder
    is refused unless ``force``, which clears the run's own files from it first
    (``RUN_ENTRIES``); a folder that holds no run is never cleared. Raises CliError naming
    ``--out``."""
    if out is None:
        return _new_run_dir(Path(runs), name)
    path = Path(out)
    flag = f"--out {out}"
    if path.exists() and not path.is_dir():
        raise CliError(f"{flag}: is a file, not a folder (give a folder for the run)")
    if path.is_dir() and is_run_dir(path):
        if not force:
            raise CliError(
                f"{flag}: holds a run already; give a new folder, or add --force to replace it"
            )
        _clear_run(path, flag)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".formation-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise CliError(f"{flag}: cannot write there: {e.strerror or e}") from None
    return path


def _clear_run(path: Path, flag: str) -> None:
    import shutil

    try:
        for entry in RUN_ENTRIES:
            p = path / entry
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            elif p.exists() or p.is_symlink():
                p.unlink()
    except OSError as e:
        raise CliError(f"{flag}: cannot clear the old run: {_os_text(e)}") from None


def _new_run_dir(runs: Path, name: str) -> Path:
    """``runs/<name>-<n>`` with n one more than any there; created atomically (two runs started
    at once get two folders)."""
    stem = re.sub(r"[^A-Za-z0-9_.-]", "-", name) or "run"
    pat = re.compile(rf"{re.escape(stem)}-(\d+)")
    try:
        runs.mkdir(parents=True, exist_ok=True)
        taken = [int(m.group(1)) for p in runs.iterdir() if (m := pat.fullmatch(p.name))]
        n = max(taken, default=0) + 1
        while True:
            path = runs / f"{stem}-{n}"
            try:
                path.mkdir()
                return path
            except FileExistsError:
                n += 1
    except OSError as e:
        raise CliError(
            f"cannot create a run folder in {runs}: {_os_text(e)} (or give --out)"
        ) from None
