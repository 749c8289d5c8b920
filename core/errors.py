"""Errors the CLI turns into one line and an exit code instead of a traceback."""

from __future__ import annotations


class UserError(Exception):
    """Bad input from the user: config, files, names. Exit code 2, one line per problem.

    ``lines`` holds one message per problem, each saying what and where.
    """

    exit_code = 2

    def __init__(self, *lines: str) -> None:
        if not lines:
            raise ValueError("UserError needs at least one message line")
        self.lines = tuple(lines)
        super().__init__("\n".join(lines))


class PlannerError(RuntimeError):
    """A planner broke a rule of the interface (left the grid, jumped, overspent)."""
