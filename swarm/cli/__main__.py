"""`python -m swarm.cli`: the `swarm` command."""

import sys

from swarm.cli.main import main

sys.exit(main())
