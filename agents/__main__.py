"""``python -m agents SCENARIO --robot ID --run-id RUN``: one robot (as ``formation agent``)."""

import sys

from world.cli import main

if __name__ == "__main__":
    sys.exit(main(["agent", *sys.argv[1:]]))
