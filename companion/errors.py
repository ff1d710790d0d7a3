"""Exception types shared by the whole package.

Every error a user can cause (bad parameters, unknown scenario, infeasible request, protocol
failure) is a :class:`CompanionError`; the CLI prints its message on one line and exits non-zero.
"""

from __future__ import annotations

__all__ = ["CompanionError", "ConfigError", "PlanningError", "LinkError"]


class CompanionError(Exception):
    """Base class for errors that are reported to the user as one line, without a traceback."""


class ConfigError(CompanionError):
    """A parameter file or value is malformed; the message names the file and the key."""


class PlanningError(CompanionError):
    """A planning request cannot be satisfied (infeasible start, no feasible path, ...)."""


class LinkError(CompanionError):
    """A MAVLink link or protocol operation failed (timeout, rejected, lost heartbeat)."""
