"""``host train``: the paper's readout fitted on trials, quantised for the firmware, as a header.

- :func:`train` (``pneumarc.train.pipeline``): trials -> :class:`TrainedReadout` (float model,
  fixed-point model, scores); :func:`save` / :func:`load` its ``model.json``;
- :func:`quantise` (``pneumarc.train.quantise``): float model -> integers, with the overflow proof;
- :func:`emulate` / :func:`emulate_windows` (``pneumarc.train.fixed``): the firmware's integer
  readout in numpy, bit for bit; :func:`model_hash`: its ``kReadoutWeightsHash``;
- :func:`generate_header` / :func:`parse_header` / :func:`check_header` (``pneumarc.train.header``);
- :func:`search` (``pneumarc.train.search``): sensor subsets x lag counts, NMSE beside on-chip cost.
"""

from pneumarc.train.fixed import Emulation, FixedModel, emulate, emulate_windows, model_hash
from pneumarc.train.header import ParsedHeader, check_header, generate_header, parse_header
from pneumarc.train.pipeline import TrainedReadout, load, parse_sensors, save, train
from pneumarc.train.quantise import OverflowProof, Quantised, quantise
from pneumarc.train.ridge import FloatModel, nmse

__all__ = ["Emulation", "FixedModel", "FloatModel", "OverflowProof", "ParsedHeader", "Quantised", "TrainedReadout",
           "check_header", "emulate", "emulate_windows", "generate_header", "load", "model_hash", "nmse",
           "parse_header", "parse_sensors", "quantise", "save", "train"]
