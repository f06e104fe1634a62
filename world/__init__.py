"""The simulated world and its log: pymunk physics, the scenario model and the built-ins, the
world server (clock authority), the MCAP recorder and the log's writer and reader.

Imports ``agents`` and ``protocol``, never ``formation``. Nothing here imports pymunk, zenoh or
mcap at package import time, so that an agent process can load a scenario cheaply.
"""
