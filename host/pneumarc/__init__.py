"""PneumaRC host library: every `host` subcommand is a thin wrapper over a function here."""

__version__ = "0.1.0"
