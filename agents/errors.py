"""Errors of the agents package, rooted at :class:`octscan_env.errors.OctscanError`."""

from __future__ import annotations

from octscan_env.errors import OctscanError


class AgentError(OctscanError, ValueError):
    """Root of the agent-file errors."""


class AgentFileError(AgentError):
    """An agent archive is malformed: not a zip, missing/unexpected members, bad JSON or tensors."""


class AgentMismatchError(AgentError):
    """An agent does not fit the env it is run on (observation layout, action space, env id)."""


class PickleRefusedError(AgentError):
    """A pickled SB3 zip was given without ``trust_pickle=True`` (``--trust-pickle``)."""


class UnknownModelError(OctscanError, LookupError):
    """Neither an existing file nor the name of a shipped agent."""


__all__ = [
    "AgentError",
    "AgentFileError",
    "AgentMismatchError",
    "PickleRefusedError",
    "UnknownModelError",
]
