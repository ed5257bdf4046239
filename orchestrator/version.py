"""The installed railcosim version, for recordings and metadata."""

from importlib.metadata import PackageNotFoundError, version


def package_version() -> str:
    try:
        return version("railcosim")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "unknown"
