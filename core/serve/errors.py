"""The one error type of the planner service's API: an HTTP status and one line."""

from __future__ import annotations

from novelmap.plugin_checks import one_line


class ApiError(Exception):
    """A request the service refuses: ``status`` (4xx, or 500 for a plugin's fault) and one line.

    The app answers it as ``{"error": message}`` with that status, never a traceback.
    """

    def __init__(self, status: int, message: str) -> None:
        self.status = status
        self.message = one_line(message, 500)
        super().__init__(self.message)
