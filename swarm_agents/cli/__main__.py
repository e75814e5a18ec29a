"""``python -m swarm_agents.cli``: the ``swarm`` command (how the launcher starts a run's processes)."""

import sys

from swarm_agents.cli import main

sys.exit(main())
