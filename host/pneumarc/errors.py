"""The one error type for user and device errors: the CLI prints it as one line."""


class PneumaError(Exception):
    """A problem the user can fix (bad argument, missing device, stale file): one line, no traceback."""
