"""The errors of the GFIE format package: each message says what is wrong and how to fix it."""

from __future__ import annotations


class DatasetError(ValueError):
    """A dataset folder or file that does not follow the GFIE layout (the message says how to fix it)."""


class ConfigError(ValueError):
    """A setting of the generator is invalid; the message says which and how to fix it."""


class OutputError(ConfigError):
    """The output folder cannot be used as asked (a file, unwritable, another dataset, ...)."""
