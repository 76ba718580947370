"""The virtual rig: the real firmware in a board process, the lab's twin as the plant.

See :mod:`pneumarc.sim.rig` for the loop and the time relations, ``sim/PROTOCOL.md`` for the
board processes, and ``host sim --help`` for the command line.
"""
