"""The one exception root of the project: every error a user can cause derives from ``L2MError``.

The command line catches ``L2MError`` once and prints its message as one line
(``error: ...``, exit code 2), so every message names the file or the option
and the problem, in one line, without a traceback.
"""

from __future__ import annotations


class L2MError(Exception):
    """Root of every stage, dataset, model, sim and configuration error. The message is one line."""


class ConfigError(L2MError, ValueError):
    """A configuration that does not validate; the message lists every problem."""


def invalid(name: str, problems: list[str]) -> None:
    """Raise one ``ConfigError`` listing every problem of config ``name`` (nothing if there are none)."""
    if problems:
        raise ConfigError(f"invalid {name}: " + "; ".join(problems))
