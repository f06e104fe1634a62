"""What a user runs from the ``formation`` command (cli, run, review, metrics, paper, sweep,
deploy, router) and the names users import (``formation.laws``). The repository's top folders
``agents/``, ``world/`` and ``protocol/`` install as ``formation.agents``/``.world``/``.protocol``.

The command's modules import world, agents and protocol; nothing below imports them.
"""
