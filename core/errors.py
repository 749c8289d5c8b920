"""Errors the CLI turns into one line and an exit code instead of a traceback.

Exit codes (``docs/config.md``): 0 success; 2 ``UserError`` (bad input: config,
files, names, a damaged run directory); 3 ``PluginError`` (a plugin broke the
interface's contract) or a matrix some of whose runs failed; 1 an internal
error, a bug in novelmap (the only case that prints a traceback unasked);
130 interrupted.
"""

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


class DamagedRunError(UserError):
    """A run directory novelmap cannot read back: names the file and the remedy."""


class PluginError(Exception):
    """A plugin broke a rule of its interface: exit code 3, one line.

    ``plugin`` names it as ``"<kind> plugin '<name>' (distribution '<dist>')"``
    once the pipeline knows which registered plugin it was; ``log_path`` is
    where the traceback was written, if anywhere.
    """

    exit_code = 3

    def __init__(self, message: str, plugin: str | None = None) -> None:
        self.message = message
        self.plugin = plugin
        self.log_path: str | None = None
        super().__init__(message)

    def __str__(self) -> str:
        return f"{self.plugin}: {self.message}" if self.plugin else self.message


class PlannerError(PluginError):
    """A planner broke a rule of the interface (left the grid, jumped, overspent)."""
