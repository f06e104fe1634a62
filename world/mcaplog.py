"""MCAP log of a run: the writer the recorder uses and the reader the review uses.

Every message is JSON with a JSON schema (``docs/CONTRACTS.md``, "MCAP channels"); the log
time and the publish time of a message are the simulated time in nanoseconds. ``/scene`` is a
``foxglove.SceneUpdate`` and ``/log`` a ``foxglove.Log`` with Foxglove's official schemas
(``world/foxglove/schemas/``), so a run opens in Foxglove as it is; a robot's range scan is a
``foxglove.LaserScan`` on ``/agents/<id>/scan`` in the robot's frame ``<id>``, which
``/tf`` (``foxglove.FrameTransforms``) places in ``world`` (the scene's frame) every tick.

Where a reader looks (this module re-exports their public names, so that
``from formation.world.mcaplog import ...`` keeps working):

- world/mcaplog_schemas.py: the channel names, the shape each channel's readers rely on
  (``contract_ok``) and every channel's JSON schema (``channel_schema``);
- world/mcaplog_scene.py: the Foxglove messages built from a run's state (scene, scan, frames);
- world/mcaplog_writer.py: ``LogWriter`` and its durability (small chunks, a syncer thread,
  ``LogWriteError`` on a full disk);
- world/mcaplog_reader.py: ``read_log`` (also of a truncated file) and ``RunLog``.
"""

from __future__ import annotations

from formation.world.mcaplog_reader import RunLog, check_contract, read_log
from formation.world.mcaplog_scene import frame_transforms, laser_scan, scene_update
from formation.world.mcaplog_schemas import (
    LOG_CHANNEL,
    MCAP_MAGIC,
    METADATA_NAME,
    NS_PER_S,
    PROFILE,
    SCENE_CHANNEL,
    SYNC_PERIOD,
    TF_CHANNEL,
    WORLD_FRAME,
    channel_schema,
    contract_ok,
)
from formation.world.mcaplog_writer import LogTee, LogWriteError, LogWriter

__all__ = [
    "LOG_CHANNEL",
    "MCAP_MAGIC",
    "METADATA_NAME",
    "NS_PER_S",
    "PROFILE",
    "SCENE_CHANNEL",
    "SYNC_PERIOD",
    "TF_CHANNEL",
    "WORLD_FRAME",
    "LogTee",
    "LogWriteError",
    "LogWriter",
    "RunLog",
    "channel_schema",
    "check_contract",
    "contract_ok",
    "frame_transforms",
    "laser_scan",
    "read_log",
    "scene_update",
]
