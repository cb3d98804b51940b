"""`python -m agents --id uav0 ...`: one agent process, the same as `swarm agent` (`agents.live.entry`)."""

import signal
import sys

# A process started from a non-interactive shell inherits SIGINT ignored, and the agent installs its
# own handlers only after its imports (~0.5 s, seconds on a loaded host): until then Ctrl-C or the
# launcher's SIGINT would be lost. Restore the default at once so that an early SIGINT ends it.
signal.signal(signal.SIGINT, signal.default_int_handler)

from agents.live.entry import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
