"""Typed exceptions, all derived from one root so callers can catch ``OctscanError``."""

from __future__ import annotations


class OctscanError(Exception):
    """Root of every exception raised on purpose by octscan."""


class ConfigError(OctscanError, ValueError):
    """A configuration value is invalid (negative length, inverted limits, unknown key...)."""


class ActionError(OctscanError, ValueError):
    """An action has the wrong shape or is not finite."""


class ObservationError(OctscanError, ValueError):
    """An observation given to a policy is not one of the env's (missing key, wrong shape)."""


class UnreachableError(ConfigError):
    """The requested path start (or a path point) cannot be reached or seen by the robot."""
