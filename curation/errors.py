"""One error hierarchy for the whole package; the CLI maps each class to an exit code."""

from __future__ import annotations

EXIT_OK = 0
EXIT_FAILURE = 1  # the run failed; the lake is left as it was before the run
EXIT_USAGE = 2  # bad arguments or configuration: fix the command line or config file
EXIT_NOTHING_NEW = 3  # reserved for scheduled runs that found no new input (see README)


class CurationError(Exception):
    """Base class: a failure the user can act on. Its message is one line."""

    exit_code = EXIT_FAILURE


class ConfigError(CurationError, ValueError):
    """A configuration value is invalid; the message names the field and the value."""

    exit_code = EXIT_USAGE


class LakeError(CurationError):
    """The lake folder or one of its tables is missing or unreadable."""

    def __init__(self, message: str, *, lake: str | None = None, table: str | None = None) -> None:
        super().__init__(message)
        self.lake = lake
        self.table = table


class InputError(CurationError):
    """Drive-log input cannot be processed at all (bad rows and files are quarantined instead)."""
