"""What the system wraps around a law's step: the check of its command, and the failure a
law's raise or bad command is (the one-line reason a run ends with, docs/laws.md).

Pure: imports :mod:`formation.agents.api` and the wire's bounds.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping

from formation.agents.api import INFO_KEY_MAX, INFO_MAX, MODE_MAX, Command, GroupBounds
from formation.protocol import messages

EXIT_LAW = 5  # the exit code of an agent whose law failed (LawFailure)
COORDS = ("d", "l", "e_d", "e_l")  # info keys that are the status's own fields (eq 2)
_WORD = re.compile(r"[A-Za-z0-9_\-]+")


class LawFailure(Exception):
    """A law that raised, or returned a bad command, at tick ``k`` (None: when it was built).

    ``line`` is the one-line reason the run ends with."""

    def __init__(self, robot: str, law: str, k: int | None, t: float | None, exc: BaseException):
        when = "at setup" if k is None else f"tick {k} (t={t:g} s)"
        msg = " ".join(str(exc).split())
        self.line = f"law failed: robot {robot}, law {law}, {when}: {type(exc).__name__}: {msg}"
        super().__init__(self.line)


def _real(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def command_fault(cmd) -> str | None:
    """Why a law's return value is not a command the system may run; None when it is."""
    if not isinstance(cmd, Command):
        return f"step() returned {type(cmd).__name__}, not a Command"
    for name in ("v", "omega"):
        x = getattr(cmd, name)
        if not _real(x) or not math.isfinite(x):
            return f"command {name}={x!r} is not a finite number"
    if cmd.curvature is not None and not (_real(cmd.curvature) and math.isfinite(cmd.curvature)):
        return f"command curvature={cmd.curvature!r} is not a finite number"
    if not isinstance(cmd.mode, str) or (
        cmd.mode and (len(cmd.mode) > MODE_MAX or not _WORD.fullmatch(cmd.mode))
    ):
        return f"command mode={cmd.mode!r} is not a word of 1 to {MODE_MAX} [A-Za-z0-9_-]"
    if not isinstance(cmd.info, Mapping):
        return f"command info is a {type(cmd.info).__name__}, not a mapping"
    logged = [k for k in cmd.info if k not in COORDS]
    if len(logged) > INFO_MAX:
        return f"command info holds {len(logged)} keys, more than {INFO_MAX}"
    for key, x in cmd.info.items():
        if not isinstance(key, str) or len(key) > INFO_KEY_MAX or not _WORD.fullmatch(key):
            return f"command info key {key!r} is not a word of 1 to {INFO_KEY_MAX} [A-Za-z0-9_-]"
        if not _real(x) or (key not in COORDS and not math.isfinite(x)):
            return f"command info[{key!r}]={x!r} is not a finite number"
    g = cmd.group
    if g is not None:
        if not isinstance(g, GroupBounds) or g.reason not in messages.GROUP_REASONS:
            return f"command group={g!r} is not a GroupBounds with a reason of GROUP_REASONS"
        if not all(_real(x) and math.isfinite(x) for x in (g.v_cap, g.v_slow, g.factor)):
            return f"command group={g!r} holds a number that is not finite"
    return None
