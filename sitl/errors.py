"""Errors of the vehicle side (simulated vehicles, faults, SITL bridge): one line each.

They are the vehicle side's own, independent of the ground station's error tree, so the two
sides share no code. ``sitl.fleet.main`` turns them into an exit code and one line.
"""

from __future__ import annotations


class SimError(Exception):
    """Base of the vehicle side's errors; the message is one line naming what is wrong."""

    exit_code = 4


class SimConfigError(SimError, ValueError):
    """A simulated vehicle, fleet or fault set was configured with a bad value."""

    exit_code = 2


class SimLinkError(SimError, OSError):
    """A simulated vehicle could not open its socket (e.g. the port is taken)."""


class SitlError(SimError, RuntimeError):
    """A SITL binary is missing or an instance failed to start."""
