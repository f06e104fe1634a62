"""What a user runs from the ``formation`` command: the command, the launcher of a run,
review and metrics, the paper's experiments, sweeps, deployment and the run's router.

Imports ``world``, ``agents`` and ``protocol``; nothing below imports this package.
"""
