"""``host bench``: bring a rig up before the day's first trial (issue "bench day"; README "Bench day").

Each check (``scan``, ``zero``, ``gain``, ``calibration``) is a module with ``register(subparsers)``;
:mod:`pneumarc.bench.report` holds the report every check writes, :mod:`pneumarc.bench.session` the
connection that zeroes the outputs on any exit.
"""
