"""Exceptions shared by every layer. A :class:`UserError` is the user's to fix (exit code 2)."""

from __future__ import annotations


class UserError(Exception):
    """Bad input: a spec, a flag or a file. ``problems`` holds one readable line each."""

    def __init__(self, problems: list[str] | str) -> None:
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__("\n".join(self.problems))


class SpecError(UserError):
    """The experiment spec is invalid."""


class ReferenceDataError(UserError):
    """A reference's data file (e.g. waypoints CSV) is missing or malformed."""
