"""``swarm dashboard``: a live web view of a running or replayed swarm, and ``swarm replay`` over Zenoh.

- :mod:`.scene`: what the page needs that telemetry does not carry (obstacles, group names, sensor covariance),
  read from a run directory or a scenario;
- :mod:`.state`: the pure dashboard state fed with telemetry samples (late join, restart detection, bad input
  counted and dropped, run status);
- :mod:`.web`: a small standard-library HTTP server with Server-Sent Events serving the page in ``static/``;
- :mod:`.service`: the shell that opens the Zenoh session and wires the three together;
- :mod:`.foxglove_bridge`: the same telemetry as Foxglove ``SceneUpdate`` and a metrics topic (optional);
- :mod:`.replay_cli`: ``swarm replay`` (republish a recording's telemetry over Zenoh);
- :mod:`.commands`: the two subcommands' arguments and exit codes (``swarm_agents.cli`` delegates to it).

Kept out: anything that could change a run (the dashboard only subscribes).
"""
