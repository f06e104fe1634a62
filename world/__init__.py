"""The physical side: pymunk world, scenarios, world server, recorder, review and the CLI.

Nothing here imports pymunk, zenoh or mcap at package import time, so that an agent process
can load a scenario (world.scenario) cheaply.
"""
