"""Motion capture on the host: the ground truth of the bending angle.

- :mod:`~pneumarc.mocap.frames`: :class:`MocapFrame`, :class:`RigidBody` and the array form
  :class:`MocapSeries`, with rigid bodies selected by id or by name;
- :mod:`~pneumarc.mocap.natnet_client`: a live NatNet stream (Motive, or ``host sim``), unicast
  or multicast, URL grammar in :mod:`~pneumarc.mocap.natnet_url`;
- :mod:`~pneumarc.mocap.motive_csv`: Motive's CSV export (format 1.2x);
- :mod:`~pneumarc.mocap.angle`: the paper's bending angle (Eq. 3), vectorised;
- :mod:`~pneumarc.mocap.resample`: mocap onto the telemetry's tick grid, never across a gap.
"""
