"""``host train``: the paper's readout fitted on trials, quantised for the firmware, as a header.

:func:`train`, :func:`save`/:func:`load` (``pipeline``), :func:`quantise`, :func:`emulate` and :func:`model_hash`
(``fixed``), :func:`generate_header`/:func:`parse_header`/:func:`check_header` (``header``), :func:`search`.
The format they implement: ``shared/readout_format.md``.
"""

from pneumarc.train.fixed import Emulation, FixedModel, emulate, emulate_windows, model_hash
from pneumarc.train.header import ParsedHeader, check_header, generate_header, parse_header
from pneumarc.train.pipeline import TrainedReadout, load, parse_sensors, save, train
from pneumarc.train.quantise import OverflowProof, Quantised, quantise
from pneumarc.train.ridge import FloatModel, nmse

__all__ = [
    "Emulation",
    "FixedModel",
    "FloatModel",
    "OverflowProof",
    "ParsedHeader",
    "Quantised",
    "TrainedReadout",
    "check_header",
    "emulate",
    "emulate_windows",
    "generate_header",
    "load",
    "model_hash",
    "nmse",
    "parse_header",
    "parse_sensors",
    "quantise",
    "save",
    "train",
]
