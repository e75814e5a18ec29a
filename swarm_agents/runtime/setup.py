"""From a scenario to the robot-side configuration (the edge where config is loaded, once)."""

from __future__ import annotations

from typing import Any

from sim_server.scenario import Scenario
from swarm_agents.core.config import ControlConfig


def control_config(scenario: Scenario, overrides: dict[str, Any] | None = None) -> ControlConfig:
    """The robot-side config: the scenario's [control] table plus world facts robots are configured with
    (time step, radio range, obstacle map, the obstacles' radius as the line-of-sight radius when the scenario's
    radio has line of sight, actuation noise model); CLI overrides last."""
    world = {
        "dt_s": scenario.world.dt_s,
        "r_comm_m": scenario.radio.range_m,
        "obstacles": [list(o) for o in scenario.world.obstacles],
        "los_radius_m": scenario.world.obstacle_radius_m if scenario.radio.los else 0.0,
        "actuation_cov": [list(r) for r in scenario.noise.actuation_matrix.tolist()],
    }
    table = {**world, **dict(scenario.control)}
    return ControlConfig.from_mapping(table, **(overrides or {}))
