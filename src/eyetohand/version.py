"""The package version (one place: the package, the CLI, the service and the files read it)."""

__version__ = "0.1.0"
