"""``host import``: the lab's existing logs into trial files (``shared/trial_format.md``).

- :func:`import_log` converts one log and writes the trial; :func:`parse_log` does the
  conversion in memory only.
- :class:`LogMapping` says which columns are what; :func:`load_mapping` reads one from TOML,
  :func:`preset` returns a shipped one (``oct16-raw``, ``oct25-cleaned``; :func:`preset_names`).
"""

from pneumarc.importer.log_import import DEFAULT_MAX_GAP_S, ImportedLog, import_log, parse_log
from pneumarc.importer.mapping import LogMapping, TrialDefaults, load_mapping, preset, preset_names, preset_text

__all__ = ["DEFAULT_MAX_GAP_S", "ImportedLog", "LogMapping", "TrialDefaults", "import_log", "load_mapping",
           "parse_log", "preset", "preset_names", "preset_text"]
