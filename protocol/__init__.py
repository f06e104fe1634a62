"""What crosses the wire: key expressions, messages and codec, an agent's bundle, zenoh sessions,
fault models.

Imports nothing of ``agents``, ``world`` or ``formation``.
"""
