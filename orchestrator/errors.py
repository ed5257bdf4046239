"""Errors the command line reports to the user without a traceback."""


class CommandError(Exception):
    """A user-facing error: printed as `railcosim COMMAND: error: ...`, exit status 2."""
