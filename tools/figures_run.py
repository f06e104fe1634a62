"""How a measured block (:mod:`tools.figures`) runs the project's commands: ``formation ARGS``
in the work folder, retried once on a loaded machine, its output fenced for Markdown."""

from __future__ import annotations

import logging
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

log = logging.getLogger("tools.figures")

ROOT = Path(__file__).resolve().parents[1]
RUN_TIMEOUT = 3600.0  # [s wall] per command


class FiguresError(Exception):
    """A block could not be regenerated (a run failed, a marker is broken)."""


def _cli(args: Sequence[str], cwd: Path, timeout: float = RUN_TIMEOUT, tries: int = 2) -> str:
    """Run ``formation ARGS`` in ``cwd``; its stdout, or FiguresError with its stderr tail.
    A failed command is run again (at most ``tries`` times in all) and says so on stderr: on
    a loaded machine a run can fail for reasons that are not its own (the launcher's)."""
    cmd = [sys.executable, "-m", "formation.cli", *args]
    for attempt in range(1, tries + 1):
        log.info("figures: %s", " ".join(["formation", *args]))
        p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)
        if p.returncode == 0:
            return p.stdout
        tail = " | ".join((p.stderr or p.stdout).strip().splitlines()[-2:])
        log.warning(
            "figures: attempt %d of %d failed: exit %d: %s", attempt, tries, p.returncode, tail
        )
    raise FiguresError(f"formation {' '.join(args)}: exit {p.returncode}: {tail}")


def _fence(lines: Sequence[str]) -> str:
    return "```\n" + "\n".join(lines).rstrip() + "\n```\n"


REUSE = {"on": False}  # --reuse: keep the paper's and the sweep's finished runs in --work
