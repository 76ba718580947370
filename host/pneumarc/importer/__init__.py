"""``host import``: the lab's existing logs into trial files (``shared/trial_format.md``).

- :func:`import_log` converts one log and writes the trial; :func:`parse_log` does the
  conversion in memory only; with no mapping both infer it (:func:`infer_mapping`).
- :class:`LogMapping` says which columns are what; :func:`load_mapping` reads one from TOML,
  :func:`preset` returns a shipped one (``oct16-raw``, ``oct25-cleaned``; :func:`preset_names`).
- :func:`list_experiments` and :func:`read_experiment` read the logger's HDF5 archives.
"""

from pneumarc.importer.h5_archive import list_experiments, read_experiment
from pneumarc.importer.infer import infer_mapping
from pneumarc.importer.log_import import DEFAULT_MAX_GAP_S, ImportedLog, import_log, parse_log
from pneumarc.importer.mapping import LogMapping, TrialDefaults, load_mapping, preset, preset_names, preset_text

__all__ = ["DEFAULT_MAX_GAP_S", "ImportedLog", "LogMapping", "TrialDefaults", "import_log", "infer_mapping",
           "list_experiments", "load_mapping", "parse_log", "preset", "preset_names", "preset_text",
           "read_experiment"]
