"""Scenarios: the TOML files that drive a run.

The files themselves (`spec`), their timed events (`events`: each with its wire messages and its
typed record) and where their agents start and which sites a formation gives them (`placement`).
The shipped scenario files are `swarm/scenario/files/` in a wheel, `scenarios/` in a checkout
(`shipped_scenario`).

The names of `spec` are importable from here (`from swarm.scenario import Scenario, load_scenario`).
"""

from swarm.scenario.spec import (
    AgentSpec,
    AgentsSpec,
    EstopEvent,
    Event,
    FenceEvent,
    Formation,
    FormationEvent,
    LandEvent,
    NetworkSpec,
    ObstacleEvent,
    PartitionEvent,
    PushEvent,
    Scenario,
    TargetEvent,
    lattice_sites,
    load_scenario,
    placement_box,
    random_sites,
    ring_sites,
    shipped_scenario,
)

__all__ = [
    "AgentSpec",
    "AgentsSpec",
    "Event",
    "Formation",
    "FormationEvent",
    "EstopEvent",
    "FenceEvent",
    "LandEvent",
    "NetworkSpec",
    "ObstacleEvent",
    "PartitionEvent",
    "PushEvent",
    "Scenario",
    "TargetEvent",
    "lattice_sites",
    "load_scenario",
    "placement_box",
    "random_sites",
    "ring_sites",
    "shipped_scenario",
]
