"""A process of a run that dies with its launcher: ``python -m formation.lifeline ARGS`` is
``formation ARGS`` (world, recorder or agent) tied to the ``formation run`` that started it.

Three ties, because each alone has a hole (Linux's prctl(2), PR_SET_PDEATHSIG):

- the parent-death signal: the kernel sends ``FORMATION_PDEATHSIG`` when the launcher dies,
  however it dies (SIGKILL included). The launcher asks SIGKILL for robots (a frozen, SIGSTOPped
  robot acts on nothing else) and SIGTERM for the world and the recorder, which then end the run
  and close the log with its summary section;
- a launcher that died before the prctl: the parent is then no longer ``FORMATION_LAUNCHER_PID``
  and the process leaves at once;
- the lifeline pipe (``FORMATION_LIFELINE_FD``, the read end; only the launcher holds the write
  end): end-of-file means the launcher is gone. A watcher thread then sends SIGTERM to its own
  process and, if that has not ended it after ``GRACE``, SIGKILL: a bound on the clean stop.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
import threading

log = logging.getLogger("formation.lifeline")

ENV_FD = "FORMATION_LIFELINE_FD"
ENV_PARENT = "FORMATION_LAUNCHER_PID"
ENV_SIGNAL = "FORMATION_PDEATHSIG"
ENV_GRACE = "FORMATION_LIFELINE_GRACE"
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
GRACE = 10.0  # [s wall] from the launcher's death to SIGKILL, for a clean stop


def _watch(fd: int, grace: float) -> None:
    while True:
        try:
            if not os.read(fd, 64):
                break  # end of file: the launcher's write end is closed
        except OSError:
            return  # not a pipe we can watch: the parent-death signal still holds
    os.kill(os.getpid(), signal.SIGTERM)
    threading.Event().wait(grace)
    os.kill(os.getpid(), signal.SIGKILL)


def tie(env=os.environ) -> None:
    """Tie this process to the launcher named in ``env`` (nothing named: no tie)."""
    sig = env.get(ENV_SIGNAL, "")
    if sig.isdigit() and sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
            log.warning("prctl(PR_SET_PDEATHSIG): %s", os.strerror(ctypes.get_errno()))
    parent = env.get(ENV_PARENT, "")
    if parent.isdigit() and os.getppid() != int(parent):
        os._exit(1)  # the launcher died before the prctl: nothing would ever stop this process
    fd = env.get(ENV_FD, "")
    try:
        grace = float(env.get(ENV_GRACE, GRACE))
    except ValueError:
        grace = GRACE
    if fd.isdigit():
        threading.Thread(target=_watch, args=(int(fd), grace), name="lifeline", daemon=True).start()


def main(argv: list[str] | None = None) -> int:
    tie()
    from formation.cli import main as cli_main

    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main())
