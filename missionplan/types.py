"""The artefacts passed between stages. Stages import these types, never each other.

Conventions (documented once here and in README "Conventions"):

* WGS84 geodetic coordinates in degrees: ``lat_deg``, ``lon_deg``; altitudes in metres.
* Local planning frame ``_enu``: East-North-Up metres, tangent plane at ``GeoOrigin``;
  x east, y north. Only ``missionplan.geo`` converts between the two.
* Sensor body frame ``_body``: the sensor's ground reference point (for a drone, the point
  straight below it) at the origin, +x the horizontal direction it looks along, +y to its left.
* ``heading_enu_rad``: angle of body +x in the ENU frame, counter-clockwise from east
  (mathematical convention). A pose maps body to ENU as ``p_enu = R(heading) p_body + d``.
* ``yaw_deg``: compass heading as MAVLink uses it, clockwise from true north, [0, 360).
  ``yaw_deg = (90 - degrees(heading_enu_rad)) mod 360``.
* ``gimbal_pitch_deg``: 0 looks at the horizon, negative looks down, -90 straight down
  (the sign MAVLink's DO_GIMBAL_MANAGER_PITCHYAW uses).
* ``alt_m`` in a pose or mission item: metres above home (MAV_FRAME_GLOBAL_RELATIVE_ALT).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

AUTOPILOTS = ("ardupilot", "px4")      # the mission profiles (see vehicles/mission.py)
# An unset mission parameter. One object for every mission built or read back, so that equal
# missions compare equal (tuples compare their items by identity first, and NaN != NaN).
NAN = float("nan")

# --------------------------------------------------------------------------- targets


@dataclass(frozen=True)
class Targets:
    """Targets as read from a CSV (WGS84 degrees)."""

    lat_deg: np.ndarray          # (m,)
    lon_deg: np.ndarray          # (m,)
    weight: np.ndarray           # (m,) > 0, 1.0 when the file has no weight column
    ids: tuple[str, ...]         # (m,) from the id column, else "1".."m"
    source: str                  # file name it was read from
    sha256: str = ""             # checksum of the file bytes

    def __len__(self) -> int:
        return int(self.lat_deg.shape[0])


@dataclass(frozen=True)
class GeoOrigin:
    """Tangent point of the local ENU frame."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


@dataclass(frozen=True)
class LocalTargets:
    xy_enu_m: np.ndarray         # (m, 2)
    weight: np.ndarray           # (m,)
    ids: tuple[str, ...]
    origin: GeoOrigin

    def __len__(self) -> int:
        return int(self.xy_enu_m.shape[0])


@dataclass(frozen=True)
class Clusters:
    labels: np.ndarray           # (m,) int in [0, k)
    centers_enu_m: np.ndarray    # (k, 2)
    k: int
    silhouette: float | None     # score of the chosen k (None when k was fixed and k == 1)
    silhouette_by_k: dict[int, float] = field(default_factory=dict)

    def members(self, j: int) -> np.ndarray:
        return np.flatnonzero(self.labels == j)


# --------------------------------------------------------------------------- fleet


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle of fleet.toml. ``sensor`` is a ``sensors.SensorModel``."""

    name: str
    sysid: int
    altitude_m: float
    sensor: Any
    sensor_config: dict[str, Any]          # the sensor table as written, for the record
    autopilot: str | None = None           # 'ardupilot' | 'px4' | None (ask the HEARTBEAT)
    link: str | None = None                # named link it flies on; sysids are unique per link
    altitude_reference: str = "ground"     # over a DEM, altitude_m is above 'ground' or 'home'
    pad_lat_deg: float | None = None       # its launch pad (fleet.toml ``pad``); None: on the grid
    pad_lon_deg: float | None = None


@dataclass(frozen=True)
class LaunchSpec:
    """fleet.toml's ``[launch]``: the pad grid around home (vehicles without a ``pad`` of their
    own stand on it, in fleet order), the separation minimum (two vehicles are separated when
    they are ``separation_h_m`` apart horizontally OR ``separation_v_m`` vertically) and the
    speeds the plan predicts with (None: the autopilot's defaults, ``planning.separation``)."""

    spacing_m: float = 10.0
    heading_deg: float = 0.0               # the grid's rows run along this compass heading
    separation_h_m: float = 5.0
    separation_v_m: float = 3.0
    climb_mps: float | None = None
    descent_mps: float | None = None
    cruise_mps: float | None = None
    land_mps: float | None = None


@dataclass(frozen=True)
class FleetSpec:
    vehicles: tuple[VehicleSpec, ...]
    home_lat_deg: float | None = None
    home_lon_deg: float | None = None
    autopilot: str | None = None
    source: str = "<default fleet>"
    fence: bool = False                    # switch the uploaded fence on before arming
    launch: LaunchSpec = field(default_factory=LaunchSpec)


# --------------------------------------------------------------------------- matching


@dataclass(frozen=True)
class Match:
    """Best rigid placement of one sensor's QoS samples on one cluster (problem (2)).

    ``cost`` is the earth-mover objective of the paper: the sum over the one-to-one
    assignment of squared distances (m^2) between moved samples and targets, with as many
    samples as targets. Weighted targets and approximate solvers report the same quantity
    (``m_j * W2^2`` of the weighted measures).
    """

    cost: float
    heading_enu_rad: float       # rotation of body +x, ccw from east; R has det +1
    translation_enu_m: np.ndarray  # (2,) where the body origin lands in ENU
    method: str                  # 'global' | 'fast' | 'paper' | 'exhaustive'
    n_samples: int
    n_targets: int
    iterations: int
    converged: bool
    starts: int = 1


@dataclass(frozen=True)
class MatchMatrix:
    costs: np.ndarray            # (N vehicles, K clusters)
    matches: tuple[tuple[Match, ...], ...]   # [i][j]


@dataclass(frozen=True)
class Assignment:
    cluster_of: dict[int, int]   # vehicle index -> cluster index
    idle: tuple[int, ...]        # vehicle indices left without a cluster (N > K)
    uncovered: tuple[int, ...]   # cluster indices no vehicle was sent to (K > N)
    total_cost: float


# --------------------------------------------------------------------------- deployment


@dataclass(frozen=True)
class VehiclePose:
    name: str
    sysid: int
    sensor_kind: str             # 'camera' | 'acoustic'
    cluster: int
    x_enu_m: float
    y_enu_m: float
    heading_enu_rad: float
    lat_deg: float
    lon_deg: float
    alt_m: float                 # above home
    yaw_deg: float               # compass, clockwise from north, [0, 360)
    gimbal_pitch_deg: float | None
    cost: float
    autopilot: str | None = None
    link: str | None = None      # the vehicle's named link (fleet.toml), None: the default link
    # over a DEM (None on flat ground): metres above the ground under the pose, the ground's
    # height above the geoid (EGM96, MAVLink AMSL), what the fleet's altitude_m was measured
    # from ('ground' | 'home'), and the altitude above home to climb to before the transit leg
    # when the straight leg from launch would pass too close to the ground
    agl_m: float | None = None
    ground_amsl_m: float | None = None
    altitude_reference: str | None = None
    transit_alt_m: float | None = None


# --------------------------------------------------------------------------- airspace and transit


@dataclass(frozen=True)
class Zone:
    """One zone of an airspace file, in WGS84 as written: a polygon (``vertices_lat_lon_deg``,
    not closed) or a circle (``center_lat_lon_deg`` and ``radius_m``)."""

    name: str
    kind: str                    # 'inclusion' | 'exclusion'
    vertices_lat_lon_deg: tuple[tuple[float, float], ...] = ()
    center_lat_lon_deg: tuple[float, float] | None = None
    radius_m: float | None = None

    @property
    def is_circle(self) -> bool:
        return self.center_lat_lon_deg is not None


@dataclass(frozen=True)
class RallyPoint:
    """Where a failsafe return goes (MAV_CMD_NAV_RALLY_POINT); ``alt_m`` above home."""

    name: str
    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True)
class AirspaceSpec:
    """An airspace as read from its file (``planning.airspace``): zones, rally points, the
    ceiling (metres above home, as ArduPilot's FENCE_ALT_MAX; None: none) and the margin every
    pose and transit leg keeps from the zones' edges."""

    zones: tuple[Zone, ...] = ()
    rally: tuple[RallyPoint, ...] = ()
    max_alt_m: float | None = None
    margin_m: float = 2.0
    source: str = "<airspace>"


@dataclass(frozen=True)
class Waypoint:
    """A via point of a transit leg. ``reason``: why it is there ('around': the corner of a
    zone's margin on the shortest path around it; 'margin': leaving a zone's margin the pad
    stands in; other stages add their own, e.g. a climb over terrain)."""

    x_enu_m: float
    y_enu_m: float
    alt_m: float                 # above home
    lat_deg: float
    lon_deg: float
    reason: str = "around"
    hold_s: float = 0.0          # wait there (whole seconds: a departure or return in order)


@dataclass(frozen=True)
class VehicleTransit:
    """One vehicle's way from its pad to its pose and back. ``outbound``/``inbound`` are the via
    points between the two ends (empty: the straight leg is clear)."""

    name: str
    pad_enu_m: tuple[float, float]
    pad_lat_deg: float
    pad_lon_deg: float
    alt_m: float                          # transit altitude above home
    outbound: tuple[Waypoint, ...] = ()
    inbound: tuple[Waypoint, ...] = ()
    length_m: float = 0.0                 # the outbound path, pad to pose
    straight_m: float = 0.0               # the straight leg it replaces
    clearance_m: float | None = None      # least distance of the path to a zone (None: no zones)
    land: bool = False                    # with a hold: back to the pad by mission legs and land


@dataclass(frozen=True)
class Transit:
    """The transit stage's plan: per deployed vehicle its legs; ``predicted_min_separation_m``
    between vehicles over the whole flight (None until a stage predicts it); ``separation``:
    the separation stage's record (minimum, speeds, resolution, flight times) for plan.json."""

    vehicles: tuple[VehicleTransit, ...] = ()
    predicted_min_separation_m: float | None = None
    separation: Any = field(default=None, compare=False)

    def for_vehicle(self, name: str) -> VehicleTransit | None:
        return next((v for v in self.vehicles if v.name == name), None)


# --------------------------------------------------------------------------- deployment


@dataclass(frozen=True)
class Deployment:
    origin: GeoOrigin
    home_lat_deg: float
    home_lon_deg: float
    poses: tuple[VehiclePose, ...]
    idle: tuple[str, ...]                    # vehicle names not deployed
    coverage_fraction: float                 # targets inside >= 1 footprint / m
    expected_detections: float               # sum_t 1 - prod_i (1 - p_i(t))
    total_cost: float
    #: ``deployment.vehicle_coverage``'s figures when the deployment was planned here (from the
    #: footprint index that gave the two fields above); None when read from a plan file.
    vehicle_stats: Any = field(default=None, compare=False, repr=False)
    #: the transit stage's legs (``Transit``) and the airspace planned in (``AirspaceSpec``),
    #: from which the missions get their via points, fence and rally points; None: open sky
    transit: Any = field(default=None, compare=False, repr=False)
    airspace: Any = field(default=None, compare=False, repr=False)


# --------------------------------------------------------------------------- missions


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT as sent on the wire. ``x``/``y`` are lat/lon in degE7."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0


@dataclass(frozen=True)
class Mission:
    vehicle: str
    sysid: int
    autopilot: str               # 'ardupilot' | 'px4'
    items: tuple[MissionItem, ...]
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float = 0.0      # AMSL of home, used only for the WPL home row
    #: mission_type 1 / 2 items, uploaded and verified in the same job as the mission; ()
    #: empties the vehicle's fence / rally points, None leaves them as they are
    fence: tuple[MissionItem, ...] | None = None
    rally: tuple[MissionItem, ...] | None = None


# --------------------------------------------------------------------------- upload


@dataclass(frozen=True)
class UploadResult:
    vehicle: str
    sysid: int
    ok: bool
    items: int
    retries: int
    elapsed_s: float
    verified: bool
    error: str | None = None     # one line when not ok
    fence_items: int | None = None   # fence / rally items uploaded in the same job (None: not sent)
    rally_items: int | None = None


class EventSink(Protocol):
    """Where the link and the uploader report what happens (the MCAP recorder is one).

    ``direction`` is 'tx' (we sent) or 'rx' (we received); ``sysid`` is the vehicle the
    frame belongs to; ``raw`` the whole MAVLink frame bytes; ``fields`` the decoded view.
    """

    def frame(self, direction: str, sysid: int, raw: bytes, msg_name: str,
              fields: dict[str, Any], time_ns: int) -> None: ...

    def event(self, topic: str, payload: dict[str, Any], time_ns: int | None = None) -> None: ...


class NullSink:
    """A sink that records nothing: an ``EventSink``, and a ``run.RunSink`` (the record of a run)
    for runs without a log. A sink that wants only the frames and events subclasses it."""

    def frame(self, direction, sysid, raw, msg_name, fields, time_ns) -> None:  # noqa: D401
        return None

    def event(self, topic, payload, time_ns=None) -> None:
        return None

    def for_link(self, label) -> "NullSink":
        return self

    def record_missions(self, missions) -> None:
        return None

    def record_telemetry(self, vehicle, lat_deg, lon_deg, alt_m, time_ns=None) -> None:
        return None

    def record_inputs(self, inputs) -> None:
        return None

    def record_plan(self, plan) -> None:
        return None

    def record_geo(self, geojson, topic="/plan/geo") -> None:
        return None

    def record_pose(self, vehicle, lat_deg, lon_deg, alt_m, time_ns=None) -> None:
        return None

    def flush(self) -> None:
        return None
