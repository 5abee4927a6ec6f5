"""The world around the drones: the ground under them and the airspace they fly in.

One immutable value, made once from the inputs (a DEM, an airspace file) and passed to the
stages that need it (matching, the detections objective, deployment, transit). Flat ground
through home and an empty sky are its defaults, not special cases: every stage asks the world,
and the default world answers as a flat, open field would.

Frames: positions are local ENU metres about the plan's origin (``LocalTargets.origin``);
heights are metres above the origin's altitude (``GeoOrigin.alt_m``, home on flat ground).

- ``ground.height_m(xy_enu_m)``: the ground's height above the origin under each point.
- ``airspace.admissible(xy_enu_m, alt_m)``: where a vehicle may stand (inside every inclusion
  zone, outside every exclusion zone by the margin, at or below the ceiling).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Ground(Protocol):
    """The ground's surface. ``height_m`` takes (n, 2) ENU metres and gives (n,) metres above
    the origin's altitude; ``describe()`` names it for plan.json and the summary."""

    def height_m(self, xy_enu_m: np.ndarray) -> np.ndarray: ...

    def describe(self) -> str: ...


@runtime_checkable
class Airspace(Protocol):
    """Where vehicles may be. ``admissible`` takes (n, 2) ENU metres and an altitude above home
    (scalar or (n,)) and gives an (n,) bool mask."""

    def admissible(self, xy_enu_m: np.ndarray, alt_m: float | np.ndarray) -> np.ndarray: ...

    def describe(self) -> str: ...


@dataclass(frozen=True)
class FlatGround:
    """A plane through the origin: height 0 m everywhere."""

    def height_m(self, xy_enu_m: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy_enu_m, dtype=float).reshape(-1, 2)
        return np.zeros(len(xy))

    def describe(self) -> str:
        return "flat ground through home"


@dataclass(frozen=True)
class OpenSky:
    """No zones, no ceiling: every position is admissible."""

    def admissible(self, xy_enu_m: np.ndarray, alt_m: float | np.ndarray) -> np.ndarray:
        xy = np.asarray(xy_enu_m, dtype=float).reshape(-1, 2)
        return np.ones(len(xy), dtype=bool)

    def describe(self) -> str:
        return "open sky"


@dataclass(frozen=True)
class World:
    """The ground and the airspace of one plan (both optional: flat and open by default)."""

    ground: Ground = field(default_factory=FlatGround)
    airspace: Airspace = field(default_factory=OpenSky)

    @property
    def is_flat_and_open(self) -> bool:
        return isinstance(self.ground, FlatGround) and isinstance(self.airspace, OpenSky)


DEFAULT_WORLD = World()
