"""Scenario files (TOML) -> frozen, validated dataclasses; the built-in scenarios.

Where a reader looks (this module re-exports their public names, so that
``from formation.world.scenario import ...`` keeps working):

- world/scenario_model.py: the dataclasses (every field, its unit, default and range) and the
  loader's error ``ScenarioError``;
- world/scenario_load.py: the TOML loader (``parse_scenario``, ``load_scenario``, the built-ins
  in world/scenarios/, ``with_overrides``, ``to_toml``);
- world/scenario_checks.py: the rules that join several fields and the wire's bounds;
- world/scenario_reference.py: the generated field reference (docs/scenario-reference.md).

``python -m formation.world.scenario [--reference | --list | <name-or-path>]``.
All of them are pure (stdlib, ``agents.core``, ``agents.faults``, ``protocol``): the robot
processes import them. They never import pymunk, zenoh, numpy or mcap.
"""

from __future__ import annotations

import sys

from formation.protocol.messages import SCAN_BEAMS_MAX
from formation.world.scenario_checks import PERIOD_MIN, obstacle_clearance
from formation.world.scenario_load import (
    builtin_scenarios,
    builtin_toml,
    load_scenario,
    parse_scenario,
    to_toml,
    with_overrides,
)
from formation.world.scenario_model import (
    ArcSpec,
    Arena,
    FormationChange,
    FormationSpec,
    Law,
    Obstacle,
    ObstacleKind,
    PathSpec,
    RobotSpec,
    Role,
    Scanner,
    Scenario,
    ScenarioError,
    SensedShape,
    Sensing,
)
from formation.world.scenario_reference import reference_markdown

__all__ = [
    "Arena",
    "ArcSpec",
    "FormationChange",
    "FormationSpec",
    "Law",
    "Obstacle",
    "ObstacleKind",
    "PERIOD_MIN",
    "PathSpec",
    "RobotSpec",
    "Role",
    "Scenario",
    "SCAN_BEAMS_MAX",
    "ScenarioError",
    "SensedShape",
    "Scanner",
    "Sensing",
    "builtin_scenarios",
    "builtin_toml",
    "load_scenario",
    "obstacle_clearance",
    "parse_scenario",
    "reference_markdown",
    "to_toml",
    "with_overrides",
]


def main(argv: list[str] | None = None) -> int:
    """``python -m formation.world.scenario [--reference | --list | <name-or-path>]``."""
    args = sys.argv[1:] if argv is None else argv
    if args == ["--reference"]:
        sys.stdout.write(reference_markdown())
        return 0
    if not args or args == ["--list"]:
        for name, desc in builtin_scenarios().items():
            sys.stdout.write(f"{name:20s} {desc}\n")
        return 0
    try:
        s = load_scenario(args[0])
    except ScenarioError as exc:
        sys.stderr.write(f"{exc}\n")
        return 2
    sys.stdout.write(to_toml(s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
