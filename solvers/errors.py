"""Errors raised by the numerical machinery, with enough context to act on."""


class SolverError(RuntimeError):
    """A numerical method failed; the message names the method, its status and what to try."""


class InfeasibleError(SolverError):
    """A problem has no solution under its constraints. ``constraint`` names the binding one,
    ``where`` locates it (path parameter or time) and ``closest`` describes the nearest feasible
    variant (for example the fastest feasible duration)."""

    def __init__(self, message: str, constraint: str = "", where: str = "", closest: dict | None = None):
        super().__init__(message)
        self.constraint = constraint
        self.where = where
        self.closest = closest or {}
