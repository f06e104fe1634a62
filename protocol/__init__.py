"""What crosses the wire: key expressions, messages (their field types) and their codec, an
agent's bundle, zenoh sessions and their configuration. Nothing here runs a robot or applies a
fault.

Imports nothing of ``formation.agents``, ``formation.world`` or the rest of ``formation``.
"""
