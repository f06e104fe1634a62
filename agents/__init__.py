"""The robots' minds: the pure control laws (geometry, trajectory, laws, baselines) and the agent
process around them.

Imports ``protocol`` only; the laws themselves import nothing of zenoh, pymunk or the files.
"""
