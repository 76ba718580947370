"""``host flash``: a readout header onto a board, real (PlatformIO) or a virtual rig's, checked there.

:mod:`~pneumarc.flash.target` holds :func:`flash`; :mod:`~pneumarc.flash.header` reads the header,
:mod:`~pneumarc.flash.board` and :mod:`~pneumarc.flash.virtual_rig` flash the two kinds of board,
:mod:`~pneumarc.flash.build` runs the builds, :mod:`~pneumarc.flash.check` checks the board afterwards.
"""
