"""``python -m formation ...``: the ``formation`` command (as the console script)."""

import sys

from formation.cli import main

if __name__ == "__main__":
    sys.exit(main())
