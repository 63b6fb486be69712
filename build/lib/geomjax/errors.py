"""The error types every layer shares; the CLI is their only printer.

A library module raises a :class:`UserError` (or a subclass) when the mistake is the
user's: a bad file, field, override or setting. ``narrowpass`` prints such an error as
one line naming the problem and exits with status 2; anything else is a bug and keeps
its traceback. Living here, and not in the CLI, lets the library be used without it.
"""

from __future__ import annotations


class UserError(Exception):
    """Base of every error that is the user's mistake: printed as one line, exit 2."""


class UsageError(UserError):
    """A mistake in how a command was called (a setting, an override, a path)."""
