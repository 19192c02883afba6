"""Errors the planner reports to users. Each carries a machine-readable ``code`` (in the spirit of
MoveIt's error codes) so the CLI and the zenoh service can answer with the same words."""

from __future__ import annotations


class PlanningError(Exception):
    """A request could not be planned. ``code`` is one of ``invalid_request``, ``infeasible``,
    ``timed_out``, ``internal``; ``details`` carries the binding constraint, where it binds and the
    closest feasible variant when known."""

    def __init__(self, message: str, code: str = "infeasible", details: dict | None = None):
        super().__init__(message)
        self.code = code
        self.details = details or {}


class RequestError(PlanningError):
    """The request itself is malformed (field, value, what is allowed)."""

    def __init__(self, message: str, details: dict | None = None):
        super().__init__(message, code="invalid_request", details=details)
