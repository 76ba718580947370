"""The virtual rig: the real firmware on a simulated board, the lab's twin as the plant.

See ``sim/README.md`` for the loop and the time relations, ``sim/PROTOCOL.md`` for the
boards (the native one in this process, or a process of their own), and ``host sim --help``
for the command line.
"""
