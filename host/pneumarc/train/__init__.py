"""``host train``: the paper's readout fitted on trials, quantised for the firmware, as a header.

- :func:`emulate` / :func:`emulate_windows` (``pneumarc.train.fixed``): the firmware's integer
  readout in numpy, bit for bit; :func:`model_hash`: its ``kReadoutWeightsHash``.
"""

from pneumarc.train.fixed import Emulation, FixedModel, emulate, emulate_windows, model_hash

__all__ = ["Emulation", "FixedModel", "emulate", "emulate_windows", "model_hash"]
