"""``host import``: the lab's existing logs into trial files (``shared/trial_format.md``).

:func:`import_log` (written) and :func:`parse_log` (in memory), inferring the mapping without one
(:func:`infer_mapping`); :class:`LogMapping` from :func:`load_mapping` or :func:`preset`; the HDF5
archives through :func:`list_experiments` and :func:`read_experiment`. The README's "Importing the lab's logs".
"""

from pneumarc.importer.h5_archive import list_experiments, read_experiment
from pneumarc.importer.infer import infer_mapping
from pneumarc.importer.log_import import DEFAULT_MAX_GAP_S, ImportedLog, import_log, parse_log
from pneumarc.importer.mapping import LogMapping, TrialDefaults, load_mapping, preset, preset_names, preset_text

__all__ = [
    "DEFAULT_MAX_GAP_S",
    "ImportedLog",
    "LogMapping",
    "TrialDefaults",
    "import_log",
    "infer_mapping",
    "list_experiments",
    "load_mapping",
    "parse_log",
    "preset",
    "preset_names",
    "preset_text",
    "read_experiment",
]
