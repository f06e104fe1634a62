"""Maintainer's tools, not installed: the generator of the measured blocks of the README and docs
(figures), and the kinematic closed loop of a whole formation (kinematic) it and the tests use.

Imports the installed package (``formation``); nothing installed imports this folder.
"""
