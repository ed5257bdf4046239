"""The vehicle FMU's error types, in a module of their own: the command line catches them for
every command without importing the build (and what it imports) at start-up."""


class FMUBuildError(RuntimeError):
    """The FMU could not be built or written; the message is one line naming the problem (the
    first compiler or CMake error and where the full build log is, or the path and why)."""
