"""The law interface for users: ``from formation.laws import FollowerLaw, Command, Observation``.

Re-exports :mod:`formation.agents.api` (the types) so that a user's law depends on one stable
name; docs/laws.md is the guide.
"""

from formation.agents.api import (
    Command,
    FollowerLaw,
    GroupBounds,
    LawFactory,
    LeaderLaw,
    Observation,
    PeerState,
    Report,
    Setup,
)

__all__ = [
    "Command",
    "FollowerLaw",
    "GroupBounds",
    "LawFactory",
    "LeaderLaw",
    "Observation",
    "PeerState",
    "Report",
    "Setup",
]
