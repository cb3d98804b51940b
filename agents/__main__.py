"""`python -m agents --id uav0 ...`: the same as `swarm agent` (used by `swarm launch` and the tests)."""

import sys

from swarm.cli import main

if __name__ == "__main__":
    sys.exit(main(["agent", *sys.argv[1:]]))
