"""The robots' minds: the pure control laws (geometry, trajectory, laws, baselines), the law
interface (api), the safety layer, the fault model applied on receive, and the agent process.

Imports ``formation.protocol`` only; the laws themselves import nothing of zenoh, pymunk or files.
"""
