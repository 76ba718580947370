"""``host ports``, ``host info``, ``host monitor``, ``host record``: a rig, real or virtual, watched and recorded.

:mod:`~pneumarc.record.session` records one trial, :mod:`~pneumarc.record.sync` fits the clocks,
:mod:`~pneumarc.record.monitor` shows the rig live, :mod:`~pneumarc.record.readout_provenance`
says which readout a board runs; :mod:`~pneumarc.record.cli` holds the commands' parsers.
"""
