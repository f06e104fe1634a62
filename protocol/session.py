"""Zenoh session configuration: peer mode on loopback by default, client/router for multi-host."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    """How a process opens its zenoh session (the zenoh examples' flags)."""

    mode: Literal["peer", "client", "router"] = "peer"
    connect: tuple[str, ...] = ()  # endpoints, e.g. "tcp/127.0.0.1:7447"
    listen: tuple[str, ...] = ()  # endpoints; peer default: an ephemeral loopback port
    config: str | None = None  # path of a zenoh JSON5 config file (or ZENOH_CONFIG)
    multicast_scouting: bool = False
