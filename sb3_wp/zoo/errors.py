"""The error a bad command line or configuration raises, and its report in one line."""

from __future__ import annotations

import yaml

#: Errors that mean the configuration (YAML, ``-params``, flags) is wrong, not the code.
CONFIG_ERRORS = (
    ValueError,
    TypeError,
    KeyError,
    AssertionError,
    SyntaxError,
    NameError,
    AttributeError,
    ImportError,
    OSError,
    yaml.YAMLError,
)


class ConfigError(Exception):
    """A bad command line or configuration, reported as one line without a traceback."""


def describe(error: BaseException) -> str:
    """
    :param error: an error raised while reading a command line or a configuration
    :return: its message on one line, after its type's name unless it is a ``ValueError`` or :class:`ConfigError`
    """
    message = " ".join(str(error).split())
    if isinstance(error, ValueError | ConfigError) and message:
        return message
    return f"{type(error).__name__}: {message}" if message else type(error).__name__
