"""MCAP recording of a run, and reading it back (the only module that imports ``mcap``).

Why it is over 600 lines, kept whole: it is the one module that knows the log format, writer
and reader together (about 140 lines of channel schemas and topic names, 120 of JSON and
map-layer helpers and log-path checks, 500 of Recorder, 500 of reading and recovery); split, the
schemas, topic names (labelled links included) and the crash-safety rules the reader relies on
would live in two places.

A :class:`Recorder` is an :class:`~missionplan.types.EventSink`: the link hands it every
MAVLink frame, the uploader every MISSION_ACK and result, the pipeline the inputs, the plan,
the GeoJSON layers and the planned poses. Everything goes to one MCAP file with JSON-encoded
channels and ``jsonschema`` schemas, so Foxglove opens it as is (its Map panel shows the
``foxglove.GeoJSON`` and ``foxglove.LocationFix`` channels).

Channels (README "Recording" has the same table)::

    /run/inputs                     missionplan.Inputs       targets file + sha256, fleet, seed, argv
    /plan                           missionplan.Plan         the plan.json dict          (flushed)
    /plan/geo                       foxglove.GeoJSON         targets, clusters, footprints
    /plan/poses                     foxglove.LocationFix     planned pose per vehicle (frame_id vehicle/<sysid>)
    /vehicle/<sysid>/mission        missionplan.Mission      the items as uploaded       (flushed)
    /vehicle/<sysid>/mavlink/tx     missionplan.MavlinkFrame frames we sent: raw bytes (base64) + decoded fields
    /vehicle/<sysid>/mavlink/rx     missionplan.MavlinkFrame frames we received
    /vehicle/<sysid>/mission_ack    missionplan.MissionAck   every MISSION_ACK           (flushed)
    /vehicle/<sysid>/upload_result  missionplan.UploadResult status, retries, time, verified (flushed)
    /vehicle/<sysid>/position       foxglove.LocationFix     telemetry when flown
    /vehicle/<sysid>/<event>, /run/<event>  missionplan.Event  any other event

**Vehicles on labelled links.** A MAVLink sysid is unique only within a link. When a run's
sysids repeat (the same sysid on several links), every link gets a label (``operations.
link_labels``) and every per-vehicle topic of a labelled link is
``/link/<label>/vehicle/<sysid>/...`` instead (frame_id ``link/<label>/vehicle/<sysid>`` on
``/plan/poses`` and ``.../position``); the payloads of those topics carry ``"link": "<label>"``
as well. A vehicle's identity in a log is then (label, sysid), written ``<label>:<sysid>``
(:class:`VehicleKey`). Runs whose sysids are unique keep the plain ``/vehicle/<sysid>/``
topics. The link's sink is ``Recorder.for_link(label)``: the link thread's cost per frame
stays one extra call.

A ``missionplan`` metadata record holds the command line, the versions and
``log_schema_version``; a reader refuses logs whose version is newer than its own.

Crash safety: messages are queued, then written into an MCAP chunk by the recorder's writer
thread; a flush closes the chunk, writes it and fsyncs, so whatever was flushed survives a
SIGKILL. ``record_plan``/``record_inputs``/``record_mission`` flush before they return; after a
``mission_ack`` or ``upload_result`` event the writer thread flushes as soon as the link has been
quiet for 20 ms (at most 0.2 s later), off the link's thread; everything is flushed at least every
``flush_interval_s`` (1 s).

Reading: :func:`read_log` reads with ``mcap``'s stream reader (records, chunks, decompression,
chunk and data-section CRCs) and adds what it leaves to the caller: the summary CRC, a file
read past its end (a truncated log is read up to its last complete record, and says how many
bytes that was), a record whose fields overrun its length, and one-line ``LogFormatError``s.
Missions are stored with the codec of :mod:`missionplan.vehicles.mission` (``mission_to_dict``).
"""

from __future__ import annotations

import atexit
import base64
import functools
import itertools
import json
import math
import os
import platform
import re
import struct
import threading
import time
import weakref
import zlib
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, NamedTuple, Sequence

from mcap.exceptions import (
    EndOfFile,
    McapError,
    UnsupportedCompressionError,
)
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from .. import __version__
from ..errors import InputError, LogFormatError, PlanFileError, RecordingError
from ..types import Mission

# Bump when a channel, a schema or a payload changes in a way an older reader would misread.
# 2: per-vehicle topics of labelled links (/link/<label>/vehicle/<sysid>/...) and a "link" field
#    in their payloads (version 1 readers would merge two vehicles of one sysid).
LOG_SCHEMA_VERSION = 2
METADATA_NAME = "missionplan"
MCAP_MAGIC = b"\x89MCAP0\r\n"

# --------------------------------------------------------------------------- schemas

# Foxglove's own JSON schemas (foxglove/schemas, schemas/jsonschema/*.json), verbatim in content.
FOXGLOVE_GEOJSON_SCHEMA: dict[str, Any] = {
    "title": "foxglove.GeoJSON",
    "description": "GeoJSON data for annotating maps",
    "$comment": "Generated by https://github.com/foxglove/schemas",
    "type": "object",
    "properties": {
        "geojson": {"type": "string", "description": "GeoJSON data encoded as a UTF-8 string"},
    },
}

FOXGLOVE_LOCATION_FIX_SCHEMA: dict[str, Any] = {
    "title": "foxglove.LocationFix",
    "description": "A navigation satellite fix for any Global Navigation Satellite System",
    "$comment": "Generated by https://github.com/foxglove/schemas",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
            "description": "Timestamp of the message",
        },
        "frame_id": {
            "type": "string",
            "description": "Frame for the sensor. Latitude and longitude readings are at the origin of the frame.",
        },
        "latitude": {"type": "number", "description": "Latitude in degrees"},
        "longitude": {"type": "number", "description": "Longitude in degrees"},
        "altitude": {"type": "number", "description": "Altitude in meters"},
        "position_covariance": {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 9,
            "maxItems": 9,
            "description": "Position covariance (m^2) defined relative to a tangential plane through the "
                           "reported position. The components are East, North, and Up (ENU), in row-major order.",
        },
        "position_covariance_type": {
            "title": "foxglove.PositionCovarianceType",
            "description": "If `position_covariance` is available, `position_covariance_type` must be set to "
                           "indicate the type of covariance.",
            "oneOf": [
                {"title": "UNKNOWN", "const": 0},
                {"title": "APPROXIMATED", "const": 1},
                {"title": "DIAGONAL_KNOWN", "const": 2},
                {"title": "KNOWN", "const": 3},
            ],
        },
    },
}


def _object_schema(title: str, description: str, properties: dict[str, Any],
                   required: Iterable[str] = ()) -> dict[str, Any]:
    schema: dict[str, Any] = {"title": title, "description": description, "type": "object",
                              "properties": properties}
    if required:
        schema["required"] = list(required)
    return schema


_INT = {"type": "integer"}
_NUM = {"type": "number"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}

MISSION_ITEM_SCHEMA = _object_schema(
    "missionplan.MissionItem", "One MISSION_ITEM_INT as sent; x/y are lat/lon in degE7",
    {"seq": _INT, "frame": _INT, "command": _INT, "current": _INT, "autocontinue": _INT,
     "param1": _NUM, "param2": _NUM, "param3": _NUM, "param4": _NUM,
     "x": _INT, "y": _INT, "z": _NUM, "mission_type": _INT},
    required=("seq", "frame", "command", "current", "autocontinue", "param1", "param2", "param3",
              "param4", "x", "y", "z"))

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.GeoJSON": FOXGLOVE_GEOJSON_SCHEMA,
    "foxglove.LocationFix": FOXGLOVE_LOCATION_FIX_SCHEMA,
    "missionplan.Inputs": _object_schema(
        "missionplan.Inputs", "What the run was given: targets file and checksum, fleet, seed, version",
        {"targets_file": _STR, "targets_sha256": _STR, "fleet": {}, "seed": {}, "version": _STR,
         "argv": {"type": "array", "items": _STR}}),
    "missionplan.Plan": _object_schema(
        "missionplan.Plan", "The plan.json document (format missionplan.plan)", {}),
    "missionplan.Mission": _object_schema(
        "missionplan.Mission", "A vehicle's mission items as uploaded",
        {"vehicle": _STR, "sysid": _INT, "link": _STR, "autopilot": _STR, "home_lat_deg": _NUM,
         "home_lon_deg": _NUM, "home_alt_m": _NUM,
         "items": {"type": "array", "items": MISSION_ITEM_SCHEMA}},
        required=("vehicle", "sysid", "autopilot", "items", "home_lat_deg", "home_lon_deg")),
    "missionplan.MavlinkFrame": _object_schema(
        "missionplan.MavlinkFrame",
        "One MAVLink frame: direction tx (we sent) or rx (we received), the whole frame's bytes "
        "in base64 (replay sends these), and pymavlink's decoded view",
        {"direction": {"type": "string", "enum": ["tx", "rx"]}, "sysid": _INT, "link": _STR,
         "msg_name": _STR,
         "msg_id": _INT, "time_ns": _INT, "raw_b64": {"type": "string", "contentEncoding": "base64"},
         "fields": {"type": "object"}},
        required=("direction", "sysid", "msg_name", "time_ns", "raw_b64")),
    "missionplan.MissionAck": _object_schema(
        "missionplan.MissionAck", "A MISSION_ACK as the uploader saw it",
        {"sysid": _INT, "link": _STR}),
    "missionplan.UploadResult": _object_schema(
        "missionplan.UploadResult", "Outcome of one vehicle's upload",
        {"vehicle": _STR, "sysid": _INT, "link": _STR, "ok": _BOOL, "items": _INT, "retries": _INT,
         "elapsed_s": _NUM, "verified": _BOOL, "error": {"type": ["string", "null"]}}),
    "missionplan.Event": _object_schema("missionplan.Event", "Any other event of a run", {}),
}

_EPOCH_FLOOR_NS = 100_000_000_000_000_000   # 1973: smaller frame times are a monotonic clock
_EVENT_SCHEMA = {"mission_ack": "missionplan.MissionAck", "upload_result": "missionplan.UploadResult"}
# No attachment index: we write no attachments, and the writer would point a summary offset at
# the empty group (MCAP doctors flag that). Every log has metadata and, through /run/end, a chunk.
_INDEXES = IndexType.CHUNK | IndexType.MESSAGE | IndexType.METADATA
_FLUSH_EVENTS = frozenset({"mission_ack", "upload_result"})
_TOPIC_RE = re.compile(r"^[A-Za-z0-9_./-]+$")
LINK_LABEL_RE = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9_.-]*$")    # a link label: one topic level
# A per-vehicle topic: (label or None, sysid, the rest)
_VEHICLE_TOPIC_RE = re.compile(r"^(?:/link/([A-Za-z0-9_.-]+))?/vehicle/(\d+)/(.+)$")


def vehicle_prefix(sysid: int, link: str | None = None) -> str:
    """``/vehicle/<sysid>``, or ``/link/<label>/vehicle/<sysid>`` for a vehicle of a labelled link."""
    return f"/vehicle/{int(sysid)}" if link is None else f"/link/{link}/vehicle/{int(sysid)}"


def vehicle_frame_id(sysid: int, link: str | None = None) -> str:
    """The LocationFix frame_id of a vehicle: ``vehicle/<sysid>`` or ``link/<label>/vehicle/<sysid>``."""
    return vehicle_prefix(sysid, link)[1:]


def check_link_label(label: str) -> str:
    """``label`` if it can name a link in topics (letters, digits, _ . -), else RecordingError."""
    if not isinstance(label, str) or not LINK_LABEL_RE.match(label):
        raise RecordingError(f"link label {label!r}: use letters, digits, '_', '.' and '-' only")
    return label


# --------------------------------------------------------------------------- JSON helpers


def _json_default(obj: Any) -> Any:
    if isinstance(obj, (bytes, bytearray, memoryview)):
        return base64.b64encode(bytes(obj)).decode("ascii")
    if is_dataclass(obj) and not isinstance(obj, type):
        return asdict(obj)
    if hasattr(obj, "tolist"):          # numpy arrays and scalars
        return obj.tolist()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot record a value of type {type(obj).__name__}")


def _finite(obj: Any) -> Any:
    """The same structure with NaN and infinities as None (JSON has neither)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if is_dataclass(obj) and not isinstance(obj, type):
        return _finite(asdict(obj))
    if hasattr(obj, "tolist") and not isinstance(obj, (bytes, bytearray)):
        return _finite(obj.tolist())
    return obj


def encode_json(obj: Any) -> bytes:
    """Compact strict JSON (NaN and infinities become null)."""
    try:
        text = json.dumps(obj, separators=(",", ":"), allow_nan=False, default=_json_default)
    except ValueError:
        text = json.dumps(_finite(obj), separators=(",", ":"), allow_nan=False, default=_json_default)
    return text.encode("utf-8")


def location_fix(lat_deg: float, lon_deg: float, alt_m: float, time_ns: int,
                 frame_id: str) -> dict[str, Any]:
    """A foxglove.LocationFix message (covariance unknown)."""
    return {
        "timestamp": {"sec": time_ns // 1_000_000_000, "nsec": time_ns % 1_000_000_000},
        "frame_id": frame_id,
        "latitude": float(lat_deg),
        "longitude": float(lon_deg),
        "altitude": float(alt_m),
        "position_covariance": [0.0] * 9,
        "position_covariance_type": 0,
    }


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def plan_document_geojson(plan: dict[str, Any]) -> dict[str, Any]:
    """The map layers a plan.json document holds, as a GeoJSON FeatureCollection: cluster
    centres, each vehicle's footprint and position, with the same properties as
    ``pipeline.plan_geojson``. plan.json does not hold the targets, so there are no target
    points; entries without the fields a feature needs are left out."""
    feats: list[dict[str, Any]] = []
    clusters = plan.get("clusters")
    items = clusters.get("items") if isinstance(clusters, dict) else None
    for entry in items if isinstance(items, list) else ():
        if not (isinstance(entry, dict) and _number(entry.get("lat_deg"))
                and _number(entry.get("lon_deg"))):
            continue
        feats.append({"type": "Feature",
                      "geometry": {"type": "Point", "coordinates": [entry["lon_deg"], entry["lat_deg"]]},
                      "properties": {"kind": "cluster_center", "cluster": entry.get("index"),
                                     "size": entry.get("size"),
                                     "name": f"cluster {entry.get('index')} centre "
                                             f"({entry.get('size')} targets)"}})
    vehicles = plan.get("vehicles")
    for v in vehicles if isinstance(vehicles, list) else ():
        if not isinstance(v, dict):
            continue
        ring = v.get("footprint_lonlat_deg")
        if isinstance(ring, list) and len(ring) >= 4:
            feats.append({"type": "Feature",
                          "geometry": {"type": "Polygon", "coordinates": [ring]},
                          "properties": {"kind": "footprint", "vehicle": v.get("name"),
                                         "sysid": v.get("sysid"), "cluster": v.get("cluster"),
                                         "name": f"{v.get('name')} footprint",
                                         "style": {"color": "#000000", "weight": 2, "fill": False}}})
        if _number(v.get("lat_deg")) and _number(v.get("lon_deg")):
            yaw = v.get("yaw_deg")
            feats.append({"type": "Feature",
                          "geometry": {"type": "Point", "coordinates": [v["lon_deg"], v["lat_deg"]]},
                          "properties": {"kind": "vehicle", "vehicle": v.get("name"), "sysid": v.get("sysid"),
                                         "name": f"{v.get('name')} (sysid {v.get('sysid')})"
                                                 + (f" yaw {yaw:.0f} deg" if _number(yaw) else ""),
                                         "yaw_deg": yaw, "alt_m": v.get("alt_m"),
                                         "gimbal_pitch_deg": v.get("gimbal_pitch_deg")}})
    if "airspace" in plan or "transit" in plan:          # zones, rally points, transit paths
        from ..planning.airspace import plan_features

        feats += plan_features(plan)
    return {"type": "FeatureCollection", "features": feats}


def _msg_id(raw: bytes) -> int | None:
    if len(raw) >= 10 and raw[0] == 0xFD:
        return raw[7] | (raw[8] << 8) | (raw[9] << 16)
    if len(raw) >= 6 and raw[0] == 0xFE:
        return raw[5]
    return None


def _versions() -> dict[str, str]:
    from importlib import metadata as md

    out = {"missionplan": __version__, "python": platform.python_version()}
    for dist in ("numpy", "pymavlink", "mcap"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = "not installed"
    return out


# --------------------------------------------------------------------------- log paths


def _samefile(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:                     # one of them does not exist (yet)
        return os.path.abspath(os.path.realpath(a)) == os.path.abspath(os.path.realpath(b))


def _is_missionplan_log(fh, size: int) -> bool:
    """True for an MCAP file with a 'missionplan' metadata record (ours are right after the
    header; a truncated log of ours still has it). Chunks are not decompressed."""
    src = _File(fh, size)
    try:
        for record in StreamReader(src, emit_chunks=True, record_size_limit=None).records:
            if isinstance(record, Metadata) and record.name == METADATA_NAME:
                return True
            if isinstance(record, DataEnd):
                return False            # metadata records are in the data section only
    except (McapError, ValueError, struct.error, MemoryError, OverflowError):
        pass
    return False


def _check_existing(p: Path, what: str) -> bool:
    """InputError unless ``p`` is missing, empty or a missionplan log; True if it exists."""
    if p.is_dir():
        raise InputError(f"{what} {p}: is a directory, expected a file name")
    if os.path.lexists(p):
        if not p.is_file():
            raise InputError(f"{what} {p}: exists and is not a regular file")
        try:
            with open(p, "rb") as fh:
                size = os.fstat(fh.fileno()).st_size
                if size == 0:
                    return True
                if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                    raise InputError(f"{what} {p}: exists and is not a missionplan log (not an "
                                     "MCAP file); a log never replaces other files (give another "
                                     "path, or remove the file)")
                fh.seek(0)
                if not _is_missionplan_log(fh, size):
                    raise InputError(f"{what} {p}: exists and is an MCAP file that missionplan "
                                     "did not write; a log never replaces other files (give "
                                     "another path, or remove the file)")
        except OSError as exc:
            raise InputError(f"{what} {p}: exists and cannot be read "
                             f"({exc.strerror or exc})") from exc
        return True
    return False


def check_log_path(path: str | os.PathLike, inputs: Sequence[str | os.PathLike | None] = (), *,
                   what: str = "--log") -> None:
    """Refuse (InputError, one line, exit 2) to write a log at ``path`` when that would replace
    an input of the same run (``inputs``: same file by resolved path or inode) or an existing
    file that is not a missionplan log (not MCAP, or MCAP without a 'missionplan' metadata
    record), or when no file can be created there. An empty file, a missing file and an
    existing missionplan log may be (re)written. Reads at most the first records of an
    existing file, so call it before any work."""
    p = Path(path)
    for inp in inputs:
        if inp is not None and str(inp) != "" and _samefile(p, Path(inp)):
            raise InputError(f"{what} {path}: is {inp}, an input of this run; a log never replaces "
                             "an input (give another log path)")
    if _check_existing(p, what):
        return
    from ..files import check_writable_dir

    check_writable_dir(Path(os.path.abspath(p)).parent, f"{what} {path}: folder")


# --------------------------------------------------------------------------- writer


class Recorder:
    """Writes one run to an MCAP file. An EventSink; a context manager; thread-safe.

    The calling thread only queues: ``frame`` (the link's hot path) appends its arguments to an
    in-memory queue, other calls their JSON. A background writer thread drains the queue into the
    MCAP writer and flushes after a ``mission_ack`` or ``upload_result`` event and at least every
    ``flush_interval_s``. It does so in the first gap of ``IDLE_S`` without new messages (while
    the link waits for the vehicle), at most ``MAX_DELAY_S`` after it was due, so encoding and
    fsync stay out of the link's request/response loop. ``flush()`` drains and flushes in the
    caller's thread: when it returns, everything recorded so far is durable (chunk closed,
    written, fsynced) and survives a SIGKILL. With ``flush_interval_s=None`` there is no background thread: the
    queue is drained when it fills up and on ``flush``; ACK events then flush synchronously.
    ``close`` writes the summary and footer. Frames and events that arrive after ``close`` (a
    link's receive thread may outlive the recording) are dropped and counted in
    ``dropped_after_close``; the other methods raise RecordingError then.

    The path may be new, an empty file or a missionplan log; anything else is refused with an
    InputError and left as it was (:func:`check_log_path` also refuses the run's inputs).
    """

    QUEUE_MAX = 4096        # queued messages that wake the writer at once
    IDLE_S = 0.02           # the writer waits for a gap this long between recorded messages ...
    MAX_DELAY_S = 0.2       # ... but never longer than this after it was woken

    def __init__(self, path: str | os.PathLike, *, command_line: list[str],
                 metadata: dict[str, Any] | None = None, flush_interval_s: float | None = 1.0,
                 fsync: bool = True, chunk_size: int = 1 << 20):
        self.path = Path(path)
        self._lock = threading.Lock()           # the MCAP writer and the file
        self._qlock = threading.Lock()          # the queue and the closed flag
        self._queue: list[tuple] = []
        self._last_put = 0.0
        self._wake = threading.Event()
        self._closed = False
        self._closing = False
        self._failed: RecordingError | None = None
        self._fsync = fsync
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._dirty = False
        self.messages_recorded = 0
        self.frames_recorded = 0
        self.flushes = 0
        self.dropped_after_close = 0
        # Frames may carry a monotonic clock (a link timing its protocol); log times are epoch.
        self._mono_to_epoch_ns = time.time_ns() - time.monotonic_ns()
        _check_existing(self.path, "log")       # never replace a file that is not a log of ours
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot create log: {exc.strerror or exc}") from exc
        try:
            compression = CompressionType.ZSTD
            try:
                self._writer = Writer(self._file, chunk_size=chunk_size, compression=compression,
                                      index_types=_INDEXES, enable_data_crcs=True)
            except McapError:   # zstandard missing: write uncompressed chunks
                self._writer = Writer(self._file, chunk_size=chunk_size, index_types=_INDEXES,
                                      compression=CompressionType.NONE, enable_data_crcs=True)
            self._writer.start(profile="", library=f"missionplan {__version__}")
            info = {"log_schema_version": str(LOG_SCHEMA_VERSION),
                    "command_line": json.dumps([str(a) for a in command_line]),
                    "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                    "platform": platform.platform()}
            info.update({f"version.{k}": v for k, v in _versions().items()})
            self._writer.add_metadata(METADATA_NAME, info)
            if metadata:
                self._writer.add_metadata(
                    "run", {str(k): v if isinstance(v, str) else encode_json(v).decode()
                            for k, v in metadata.items()})
            self._sync()
        except (OSError, McapError) as exc:
            self._file.close()
            raise RecordingError(f"{self.path}: cannot write log: {exc}") from exc

        # A recorder left open at interpreter exit is closed then, so the file gets its summary.
        self._atexit = functools.partial(_close_at_exit, weakref.ref(self))
        atexit.register(self._atexit)
        self._stop = False
        self._flusher: threading.Thread | None = None
        if flush_interval_s is not None and flush_interval_s > 0:
            self._flusher = threading.Thread(target=self._flush_loop, args=(float(flush_interval_s),),
                                             name=f"mcap-flush:{self.path.name}", daemon=True)
            self._flusher.start()

    # ------------------------------------------------------------------ paths

    @classmethod
    def default_path(cls, logs_dir: str | os.PathLike = "logs", kind: str = "plan") -> Path:
        """``<logs_dir>/<UTC yyyymmddTHHMMSSZ>-<kind>.mcap``; a ``-<n>`` suffix keeps it unique.

        The file is created empty (exclusively) so that two runs in the same second never share it.
        """
        if not re.fullmatch(r"[A-Za-z0-9_-]+", kind):
            raise RecordingError(f"log kind {kind!r}: use letters, digits, '-' and '_' only")
        folder = Path(logs_dir)
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecordingError(f"{folder}: cannot create log folder: {exc.strerror or exc}") from exc
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        for n in itertools.count():
            candidate = folder / (f"{stamp}-{kind}.mcap" if n == 0 else f"{stamp}-{kind}-{n}.mcap")
            try:
                os.close(os.open(candidate, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
            except FileExistsError:
                continue
            except OSError as exc:
                raise RecordingError(f"{candidate}: cannot create log: {exc.strerror or exc}") from exc
            return candidate
        raise AssertionError("unreachable")

    # ------------------------------------------------------------------ context manager

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    # ------------------------------------------------------------------ recording API

    def record_inputs(self, inputs: dict[str, Any]) -> None:
        """Targets file name and sha256, fleet, seed, version, argv (free-form dict)."""
        self._write("/run/inputs", "missionplan.Inputs", encode_json(inputs), None)
        self.flush()

    def record_plan(self, plan: dict[str, Any]) -> None:
        """The plan.json dict; flushed."""
        self._write("/plan", "missionplan.Plan", encode_json(plan), None)
        self.flush()

    def record_plan_document(self, plan: dict[str, Any], links: Mapping[str, str] | None = None) -> None:
        """A plan.json document with its map channels: ``/plan``, ``/plan/geo`` (cluster centres,
        footprints, vehicles: :func:`plan_document_geojson`; plan.json holds no targets) and a
        ``/plan/poses`` fix per planned vehicle; flushed. For logs of runs that start from a
        plan.json (upload, fly); a fresh plan records its targets too (``pipeline.plan_geojson``).
        ``links`` maps vehicle names to the labels of their links (``operations.link_labels``)."""
        self.record_plan(plan)
        self.record_geo(plan_document_geojson(plan))
        vehicles = plan.get("vehicles")
        for v in vehicles if isinstance(vehicles, list) else ():
            if isinstance(v, dict) and type(v.get("sysid")) is int and all(
                    _number(v.get(k)) for k in ("lat_deg", "lon_deg", "alt_m")):
                link = links.get(v.get("name")) if links else None
                self.record_pose(v["sysid"], v["lat_deg"], v["lon_deg"], v["alt_m"], link=link)
        self.flush()

    def record_geo(self, geojson: dict[str, Any] | str, topic: str = "/plan/geo") -> None:
        """A GeoJSON object (FeatureCollection) as foxglove.GeoJSON."""
        text = geojson if isinstance(geojson, str) else encode_json(geojson).decode("utf-8")
        self._write(topic, "foxglove.GeoJSON", encode_json({"geojson": text}), None)

    def record_pose(self, sysid: int, lat_deg: float, lon_deg: float, alt_m: float,
                    time_ns: int | None = None, topic: str = "/plan/poses", *,
                    link: str | None = None) -> None:
        """A planned vehicle position as foxglove.LocationFix (frame_id ``vehicle/<sysid>``, or
        ``link/<label>/vehicle/<sysid>`` for a vehicle of a labelled link)."""
        t = self._epoch_ns(time_ns)
        frame_id = vehicle_frame_id(sysid, None if link is None else check_link_label(link))
        self._write(topic, "foxglove.LocationFix",
                    encode_json(location_fix(lat_deg, lon_deg, alt_m, t, frame_id)), t)

    def record_telemetry(self, sysid: int, lat_deg: float, lon_deg: float, alt_m: float,
                         time_ns: int | None = None, *, link: str | None = None) -> None:
        """A flown position as foxglove.LocationFix on ``/vehicle/<sysid>/position`` (on
        ``/link/<label>/vehicle/<sysid>/position`` for a vehicle of a labelled link)."""
        self.record_pose(sysid, lat_deg, lon_deg, alt_m, time_ns,
                         topic=vehicle_prefix(sysid, link) + "/position", link=link)

    def record_mission(self, mission: Mission, *, link: str | None = None) -> None:
        """The mission items as uploaded, on ``/vehicle/<sysid>/mission`` (or the labelled
        link's topic); flushed."""
        self.record_missions([mission], links=None if link is None else {mission.vehicle: link})

    def record_missions(self, missions: Sequence[Mission], links: Mapping[str, str] | None = None) -> None:
        """Every mission of a fleet (as ``record_mission``), then one flush: a swarm's thousand
        missions cost one fsync, not a thousand. ``links`` maps vehicle names to the labels of
        their links (a vehicle not in it is on an unlabelled link)."""
        from ..vehicles.mission import mission_to_dict

        for mission in missions:
            link = links.get(mission.vehicle) if links else None
            doc = mission_to_dict(mission)
            if link is not None:
                doc = {**doc, "link": check_link_label(link)}
            self._write(vehicle_prefix(mission.sysid, link) + "/mission", "missionplan.Mission",
                        encode_json(doc), None)
        self.flush()

    def for_link(self, label: str | None) -> "Recorder | LinkRecorder":
        """The sink of one link: this recorder for an unlabelled link (``None``), else a
        :class:`LinkRecorder` that records the link's frames and events under its label."""
        if label is None:
            return self
        return LinkRecorder(self, check_link_label(label))

    def frame(self, direction: str, sysid: int, raw: bytes, msg_name: str,
              fields: dict[str, Any] | None, time_ns: int, link: str | None = None) -> None:
        """One MAVLink frame: raw bytes (base64) and the decoded view, on /vehicle/<sysid>/mavlink/<dir>
        (``/link/<link>/vehicle/...`` with a link label, which :meth:`for_link` has checked)."""
        if direction != "tx" and direction != "rx":
            raise RecordingError(f"{self.path}: frame direction {direction!r} is neither 'tx' nor 'rx'")
        # The link's hot path: only queue. The writer thread encodes (the link hands over fresh
        # objects for each frame).
        t = int(time_ns)
        item = (None, "missionplan.MavlinkFrame", None,
                t + self._mono_to_epoch_ns if t < _EPOCH_FLOOR_NS else t,
                (direction, int(sysid), bytes(raw), str(msg_name), fields, t, link), None)
        with self._qlock:
            if self._closing:
                self.dropped_after_close += 1
                return
            if self._failed is not None:
                raise self._failed
            self._queue.append(item)
            self._last_put = time.monotonic()
            self.messages_recorded += 1
            self.frames_recorded += 1
            full = len(self._queue) >= self.QUEUE_MAX
        if full:
            self._on_full()

    def event(self, topic: str, payload: dict[str, Any] | Any, time_ns: int | None = None, *,
              link: str | None = None) -> None:
        """An event. A bare name goes to ``/vehicle/<sysid>/<name>`` when the payload has a
        ``sysid``, else ``/run/<name>``; a name starting with '/' is used as the topic.
        ``mission_ack`` and ``upload_result`` are flushed at once. ``telemetry`` with
        lat_deg/lon_deg/alt_m becomes a LocationFix on ``/vehicle/<sysid>/position``. With a
        ``link`` label, a vehicle's event goes to ``/link/<link>/vehicle/<sysid>/<name>`` and
        every event's payload gets ``"link": <link>``."""
        if is_dataclass(payload) and not isinstance(payload, type):
            payload = asdict(payload)
        if not isinstance(payload, dict):
            payload = {"value": payload}
        name = topic.rstrip("/").rsplit("/", 1)[-1]
        sysid = payload.get("sysid")
        if name == "telemetry" and sysid is not None and all(
                k in payload for k in ("lat_deg", "lon_deg", "alt_m")):
            if self._closed:
                self.dropped_after_close += 1
                return
            self.record_telemetry(int(sysid), payload["lat_deg"], payload["lon_deg"], payload["alt_m"],
                                  time_ns, link=link)
            return
        if topic.startswith("/"):
            full = topic
        elif sysid is not None:
            full = f"{vehicle_prefix(sysid, link)}/{topic}"
        else:
            full = f"/run/{topic}"
        # Encoded by the writer thread; a shallow copy keeps it from later changes by the caller.
        payload = dict(payload)
        if link is not None:
            payload["link"] = link
        self._write(full, _EVENT_SCHEMA.get(name, "missionplan.Event"), None,
                    self._epoch_ns(time_ns), sink=True, payload=payload)
        if name in _FLUSH_EVENTS:
            if self._flusher is not None:
                self._wake.set()                # the writer thread flushes right away
            else:
                self.flush(sink=True)

    # ------------------------------------------------------------------ flush / close

    def flush(self, *, sink: bool = False) -> None:
        """Write everything queued, close the chunk and fsync: all of it survives a SIGKILL."""
        with self._lock:
            if self._closed:
                if sink:
                    return
                raise RecordingError(f"{self.path}: log is closed")
            self._check_failed()
            self._drain()
            if not self._dirty:
                return
            try:
                self._writer.flush()
                self._sync()
            except (OSError, McapError, ValueError) as exc:
                self._fail(exc)
            self._dirty = False
            self.flushes += 1

    def close(self) -> None:
        """Write the summary and footer and close the file (idempotent)."""
        if self._closed:
            return
        atexit.unregister(self._atexit)
        if self._failed is None:
            try:
                self._write("/run/end", "missionplan.Event", encode_json(
                    {"messages_recorded": self.messages_recorded + 1,
                     "frames_recorded": self.frames_recorded,
                     "dropped_after_close": self.dropped_after_close}), None)
            except RecordingError:
                pass
        with self._qlock:
            self._closing = True                # later frames/events are dropped
        self._stop = True
        self._wake.set()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join()
        with self._lock:
            if self._closed:
                return
            try:
                if self._failed is None:
                    self._drain()
                    self._writer.finish()
                    self._sync()
            except (OSError, McapError, ValueError, RecordingError) as exc:
                if not isinstance(exc, RecordingError):
                    self._failed = RecordingError(f"{self.path}: cannot finish log: {exc}")
                raise self._failed from exc
            finally:
                self._closed = True
                try:
                    self._file.close()
                except OSError:
                    pass

    @property
    def closed(self) -> bool:
        return self._closed

    # ------------------------------------------------------------------ internals

    def _epoch_ns(self, time_ns: int | None) -> int:
        if time_ns is None:
            return time.time_ns()
        t = int(time_ns)
        if t < _EPOCH_FLOOR_NS:            # before 1973: a monotonic clock, not epoch
            t += self._mono_to_epoch_ns
        return t

    def _sync(self) -> None:
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())

    def _check_failed(self) -> None:
        if self._failed is not None:
            raise self._failed

    def _fail(self, exc: BaseException) -> None:
        self._failed = RecordingError(f"{self.path}: cannot write log: {exc}")
        raise self._failed from exc

    def _channel(self, topic: str, schema_name: str) -> int:
        key = topic
        cid = self._channels.get(key)
        if cid is not None:
            return cid
        if not _TOPIC_RE.match(topic):
            raise RecordingError(f"{self.path}: topic {topic!r} has characters other than "
                                 "letters, digits and _ . / -")
        sid = self._schemas.get(schema_name)
        if sid is None:
            sid = self._writer.register_schema(
                name=schema_name, encoding="jsonschema",
                data=json.dumps(SCHEMAS[schema_name], indent=None).encode("utf-8"))
            self._schemas[schema_name] = sid
        cid = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid,
                                            metadata={"log_schema_version": str(LOG_SCHEMA_VERSION)})
        self._channels[key] = cid
        return cid

    def _write(self, topic: str | None, schema_name: str, data: bytes | None, log_time_ns: int | None,
               *, sink: bool = False, frame: tuple | None = None, payload: Any = None) -> None:
        """Queue one message: its JSON ``data``, or a ``payload`` the writer thread encodes, or
        (instead of topic and data) the ``frame`` arguments of a MAVLink frame."""
        if topic is not None and topic not in self._channels and not _TOPIC_RE.match(topic):
            raise RecordingError(f"{self.path}: topic {topic!r} has characters other than "
                                 "letters, digits and _ . / -")
        t = time.time_ns() if log_time_ns is None else log_time_ns
        with self._qlock:
            if self._closing:
                if sink:
                    self.dropped_after_close += 1
                    return
                raise RecordingError(f"{self.path}: log is closed")
            if self._failed is not None:
                raise self._failed
            self._queue.append((topic, schema_name, data, t, frame, payload))
            self._last_put = time.monotonic()
            self.messages_recorded += 1
            if frame is not None:
                self.frames_recorded += 1
            full = len(self._queue) >= self.QUEUE_MAX
        if full:
            self._on_full()

    def _on_full(self) -> None:
        if self._flusher is not None:
            self._wake.set()
        else:
            with self._lock:
                self._drain()

    def _drain(self) -> None:
        """Move the queue into the MCAP writer, in order (the caller holds self._lock)."""
        with self._qlock:
            batch, self._queue = self._queue, []
        if not batch:
            return
        try:
            for n, (topic, schema_name, data, t, frame, payload) in enumerate(batch):
                if frame is not None:
                    link = frame[6]
                    topic = (f"/vehicle/{frame[1]}/mavlink/{frame[0]}" if link is None
                             else f"/link/{link}/vehicle/{frame[1]}/mavlink/{frame[0]}")
                    data = _frame_json(*frame)
                elif data is None:
                    try:
                        data = encode_json(payload)
                    except TypeError as exc:    # keep the event, say why its payload is missing
                        data = encode_json({"unencodable": str(exc)})
                cid = self._channel(topic, schema_name)
                seq = self._sequence.get(cid, 0) + 1      # per channel, from 1
                self._sequence[cid] = seq
                self._writer.add_message(channel_id=cid, log_time=t, data=data, publish_time=t,
                                         sequence=seq)
                if n % 32 == 31:
                    time.sleep(0)       # let a waiting link thread have the interpreter
        except (OSError, McapError, ValueError, struct.error) as exc:
            self._fail(exc)
        self._dirty = True

    def _flush_loop(self, interval_s: float) -> None:
        period_s = max(0.01, interval_s - self.MAX_DELAY_S)
        while not self._stop:
            self._wake.wait(period_s)
            due = time.monotonic()
            # Wait for the link to go quiet (it is then waiting for a vehicle), within bounds.
            while not self._stop:
                now = time.monotonic()
                quiet_s = now - self._last_put
                if quiet_s >= self.IDLE_S or now - due >= self.MAX_DELAY_S \
                        or len(self._queue) >= self.QUEUE_MAX:
                    break
                time.sleep(min(self.IDLE_S - quiet_s, self.MAX_DELAY_S - (now - due)) + 1e-4)
            self._wake.clear()
            if self._stop:
                return
            try:
                self.flush(sink=True)
            except RecordingError:
                return      # the next recording call raises it


_JSON_FIELDS = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=_json_default)


def _frame_json(direction: str, sysid: int, raw: bytes, msg_name: str, fields: Any,
                time_ns: int, link: str | None = None) -> bytes:
    """The missionplan.MavlinkFrame JSON of one frame (built by hand: this is the hot path)."""
    try:
        fields_json = _JSON_FIELDS.encode(fields or {})
    except ValueError:                  # NaN or infinity in a field: null, as everywhere else
        fields_json = encode_json(fields).decode("utf-8")
    except TypeError as exc:            # a field we cannot encode: keep the frame, say why
        fields_json = encode_json({"unencodable": str(exc)}).decode("utf-8")
    msg_id = _msg_id(raw)
    # a link label is letters, digits and _ . - only (check_link_label): no JSON escaping needed
    where = "" if link is None else f'"link":"{link}",'
    return (f'{{"direction":"{direction}","sysid":{sysid},{where}"msg_name":{json.dumps(msg_name)},'
            f'"msg_id":{"null" if msg_id is None else msg_id},"time_ns":{time_ns},'
            f'"raw_b64":"{base64.b64encode(raw).decode("ascii")}","fields":{fields_json}}}'
            ).encode("utf-8")


class LinkRecorder:
    """The sink of one labelled link (``Recorder.for_link``): its frames and events, and the
    positions of its vehicles, go to the recorder under the link's label. An EventSink."""

    __slots__ = ("link", "recorder")

    def __init__(self, recorder: Recorder, link: str):
        self.recorder = recorder
        self.link = link

    def frame(self, direction: str, sysid: int, raw: bytes, msg_name: str,
              fields: dict[str, Any] | None, time_ns: int) -> None:
        self.recorder.frame(direction, sysid, raw, msg_name, fields, time_ns, self.link)

    def event(self, topic: str, payload: dict[str, Any] | Any, time_ns: int | None = None) -> None:
        self.recorder.event(topic, payload, time_ns, link=self.link)

    def record_telemetry(self, sysid: int, lat_deg: float, lon_deg: float, alt_m: float,
                         time_ns: int | None = None) -> None:
        self.recorder.record_telemetry(sysid, lat_deg, lon_deg, alt_m, time_ns, link=self.link)

    def for_link(self, label: str | None) -> "Recorder | LinkRecorder":
        return self.recorder.for_link(label)


def _close_at_exit(ref: "weakref.ref[Recorder]") -> None:
    rec = ref()
    if rec is not None:
        try:
            rec.close()
        except RecordingError:
            pass


# --------------------------------------------------------------------------- reader


@dataclass(frozen=True)
class LogMessage:
    topic: str
    schema: str
    log_time_ns: int
    sequence: int
    data: dict[str, Any]


class VehicleKey(NamedTuple):
    """A vehicle's identity in a log: its sysid and the label of its link (None on the
    unlabelled topics ``/vehicle/<sysid>/``). Written ``<label>:<sysid>``, or ``<sysid>``."""

    sysid: int
    link: str | None = None

    def __str__(self) -> str:
        return str(self.sysid) if self.link is None else f"{self.link}:{self.sysid}"

    @property
    def order(self) -> tuple[int, str, int]:
        """Sort key: unlabelled vehicles first, then by label, then by sysid."""
        return (0 if self.link is None else 1, self.link or "", self.sysid)

    def prefix(self) -> str:
        return vehicle_prefix(self.sysid, self.link)


def _vehicle_of_topic(topic: str) -> tuple[VehicleKey, str] | None:
    m = _VEHICLE_TOPIC_RE.match(topic)
    return None if m is None else (VehicleKey(int(m.group(2)), m.group(1)), m.group(3))


@dataclass(frozen=True)
class RecordedFrame:
    """A MAVLink frame as the log holds it (the link's live frame is ``missionplan.vehicles.link.Frame``)."""

    log_time_ns: int
    time_ns: int            # as the link stamped it
    direction: str          # 'tx' | 'rx'
    sysid: int
    msg_name: str
    msg_id: int | None
    raw: bytes
    fields: dict[str, Any]
    link: str | None = None     # the label of its link (None: an unlabelled link)

    @property
    def vehicle(self) -> VehicleKey:
        return VehicleKey(self.sysid, self.link)


@dataclass
class Log:
    """An MCAP log read back. ``messages`` maps topic -> messages in file order."""

    path: Path
    library: str
    schema_version: int
    metadata: dict[str, dict[str, str]]
    messages: dict[str, list[LogMessage]]
    complete: bool                  # footer and summary present and valid
    recovered: bool                 # the file was truncated and read up to its last complete record
    recovered_bytes: int            # bytes of the file that were read
    file_bytes: int
    message_count: int
    schemas_by_topic: dict[str, str] = field(default_factory=dict)

    # -- metadata
    @property
    def info(self) -> dict[str, str]:
        return self.metadata.get(METADATA_NAME, {})

    @property
    def command_line(self) -> list[str]:
        try:
            return list(json.loads(self.info.get("command_line", "[]")))
        except ValueError:
            return []

    @property
    def versions(self) -> dict[str, str]:
        return {k[len("version."):]: v for k, v in self.info.items() if k.startswith("version.")}

    # -- messages
    def topics(self) -> list[str]:
        return sorted(self.messages)

    def iter_messages(self, topics: Iterable[str] | None = None) -> Iterator[LogMessage]:
        """Messages of the given topics (all when None) in log-time order."""
        wanted = self.messages.keys() if topics is None else [t for t in topics if t in self.messages]
        merged = [m for t in wanted for m in self.messages[t]]
        merged.sort(key=lambda m: m.log_time_ns)
        return iter(merged)

    def last(self, topic: str) -> dict[str, Any] | None:
        msgs = self.messages.get(topic)
        return msgs[-1].data if msgs else None

    @property
    def inputs(self) -> dict[str, Any] | None:
        return self.last("/run/inputs")

    @property
    def plan(self) -> dict[str, Any] | None:
        return self.last("/plan")

    def sysids(self) -> list[int]:
        """Every sysid with a per-vehicle topic (on any link)."""
        return sorted({k.sysid for k in self.topic_vehicles()})

    def topic_vehicles(self) -> list[VehicleKey]:
        """Every vehicle with a per-vehicle topic, as (sysid, link label)."""
        out = {v[0] for v in map(_vehicle_of_topic, self.messages) if v is not None}
        return sorted(out, key=lambda k: k.order)

    def vehicles(self) -> list[VehicleKey]:
        """Every vehicle the log has anything of (traffic, mission, events), in order."""
        out = set(self.topic_vehicles()) | set(self.vehicle_missions())
        return sorted(out, key=lambda k: k.order)

    @property
    def labelled(self) -> bool:
        """True when some vehicle is on a labelled link (its sysid is not unique in the run)."""
        return any(k.link is not None for k in self.topic_vehicles())

    def vehicle_names(self) -> dict[VehicleKey, str]:
        """Vehicle name of each vehicle the log names (its mission, upload or flight result)."""
        out: dict[VehicleKey, str] = {}
        for key, mission in self.vehicle_missions().items():
            out[key] = mission.vehicle
        for topic, msgs in self.messages.items():
            got = _vehicle_of_topic(topic)
            if got is None or got[0] in out or got[1] not in ("upload_result", "flight_result"):
                continue
            name = msgs[-1].data.get("vehicle") if msgs else None
            if isinstance(name, str) and name:
                out[got[0]] = name
        return out

    def frames(self, sysid: int | None = None, direction: str | None = None, *,
               vehicle: VehicleKey | None = None) -> list[RecordedFrame]:
        """Recorded MAVLink frames in log-time order, optionally of one sysid (on every link) or
        one ``vehicle`` (sysid and link) and of one direction."""
        topics = []
        for t in self.messages:
            got = _vehicle_of_topic(t)
            if (got is None or got[1] not in ("mavlink/tx", "mavlink/rx")
                    or self.schemas_by_topic.get(t) != "missionplan.MavlinkFrame"):
                continue
            if vehicle is not None and got[0] != vehicle:
                continue
            topics.append(t)
        out = []
        for m in self.iter_messages(topics):
            d = m.data
            if sysid is not None and int(d["sysid"]) != sysid:
                continue
            if vehicle is not None and int(d["sysid"]) != vehicle.sysid:
                continue
            if direction is not None and d["direction"] != direction:
                continue
            try:
                raw = base64.b64decode(d["raw_b64"], validate=True)
            except (ValueError, TypeError) as exc:
                raise LogFormatError(f"{self.path}: frame on {m.topic} (sequence {m.sequence}) has "
                                     "invalid base64 in raw_b64") from exc
            link = m.topic[len("/link/"):].split("/", 1)[0] if m.topic.startswith("/link/") else None
            out.append(RecordedFrame(log_time_ns=m.log_time_ns, time_ns=int(d["time_ns"]),
                             direction=d["direction"], sysid=int(d["sysid"]), msg_name=d["msg_name"],
                             msg_id=d.get("msg_id"), raw=raw, fields=d.get("fields") or {}, link=link))
        return out

    def vehicle_missions(self) -> dict[VehicleKey, Mission]:
        """The last recorded mission of each vehicle, by (sysid, link label), in order."""
        from ..vehicles.mission import mission_from_dict

        out: dict[VehicleKey, Mission] = {}
        for topic, msgs in self.messages.items():
            if self.schemas_by_topic.get(topic) != "missionplan.Mission" or not msgs:
                continue
            try:
                mission = mission_from_dict(msgs[-1].data, where=topic)
            except PlanFileError as exc:
                raise LogFormatError(f"{self.path}: malformed mission: {exc}") from exc
            got = _vehicle_of_topic(topic)
            out[VehicleKey(mission.sysid, got[0].link if got else None)] = mission
        return {k: out[k] for k in sorted(out, key=lambda k: k.order)}

    def missions(self) -> list[Mission]:
        """The last recorded mission of each vehicle, by sysid (and link label)."""
        return list(self.vehicle_missions().values())

    def vehicle_events(self, name: str, sysid: int | None = None, *,
                       vehicle: VehicleKey | None = None) -> list[LogMessage]:
        """Messages of ``/vehicle/<sysid>/<name>`` and ``/link/<label>/vehicle/<sysid>/<name>``:
        of every vehicle, of one sysid (on every link), or of one ``vehicle``."""
        topics = []
        for t in self.messages:
            got = _vehicle_of_topic(t)
            if got is None or got[1] != name:
                continue
            if (sysid is not None and got[0].sysid != int(sysid)) or (vehicle is not None and got[0] != vehicle):
                continue
            topics.append(t)
        return list(self.iter_messages(topics))

    @property
    def start_ns(self) -> int | None:
        times = [m.log_time_ns for msgs in self.messages.values() for m in msgs[:1]]
        return min(times) if times else None

    @property
    def end_ns(self) -> int | None:
        times = [max(m.log_time_ns for m in msgs) for msgs in self.messages.values() if msgs]
        return max(times) if times else None


class _File:
    """The file as the stream reader's source: a read that the file cannot satisfy in full raises
    EndOfFile (the stock stream only notices an empty read), so an incomplete last record is
    never parsed; ``pos`` is the offset of the next byte."""

    def __init__(self, fh, size: int):
        self._fh = fh
        self.size = size
        self.pos = 0
        self.hit_end = False

    def read(self, length: int) -> bytes:
        if length < 0:
            raise ValueError(f"negative length {length}")
        if length > self.size - self.pos:
            self.hit_end = True
            raise EndOfFile()
        data = self._fh.read(length)
        self.pos += len(data)
        if len(data) != length:
            self.hit_end = True
            raise EndOfFile()
        return data


class _Overrun(McapError):
    pass


class _Reader(StreamReader):
    """mcap's StreamReader, refusing a record whose fields run past its declared length (the
    stock reader only skips padding when they fall short, and would read on into the next
    record)."""

    def __init__(self, src: _File):
        super().__init__(src, validate_crcs=True, record_size_limit=None)
        self._src = src

    def _read_record(self, opcode: int, length: int):
        start = self._src.pos
        record = super()._read_record(opcode, length)
        if self._src.pos - start > length:
            raise _Overrun(f"fields run past the record's length of {length} bytes")
        return record


_FOOTER_BYTES = 9 + 20
_KNOWN_COMPRESSIONS = ("", "zstd", "lz4")


def _decoder_errors() -> tuple[type[BaseException], ...]:
    """What the stream reader raises on a damaged file besides McapError and ValueError:
    struct.error on short fields inside a chunk, the decompressors' own errors, MemoryError for
    an absurd size, OverflowError/RuntimeError from lz4."""
    errors: list[type[BaseException]] = [struct.error, MemoryError, OverflowError, RuntimeError]
    try:
        import zstandard
        errors.append(zstandard.ZstdError)
    except ImportError:
        pass
    return tuple(errors)


def _record_end(fh, at: int, size: int) -> int | None:
    """Where the record starting at byte ``at`` says it ends (None if its length is cut off)."""
    if at + 9 > size:
        return None
    fh.seek(at + 1)
    return at + 9 + int.from_bytes(fh.read(8), "little")


def _check_truncation(p: Path, fh, exc: BaseException, *, src: _File, good: int, header_seen: bool,
                      footer_seen: bool, data_end_seen: bool, claims_complete: bool) -> None:
    """Raise LogFormatError for a read that failed after byte ``good``, unless the failure is
    the end of a truncated file: the record there runs past the end of a file that does not
    claim to be complete, or only the summary or the closing magic is missing."""
    if footer_seen:
        return          # every record is there; the closing magic is missing or damaged
    if data_end_seen and not claims_complete:
        return          # the data section is whole (its CRC checked); the summary is cut off
    if isinstance(exc, CRCValidationError):
        if not isinstance(exc.record, Chunk):
            raise LogFormatError(f"{p}: corrupt MCAP: data section CRC mismatch") from exc
        if exc.record.compression not in _KNOWN_COMPRESSIONS:
            raise LogFormatError(f"{p}: chunk at byte {good} uses unknown compression "
                                 f"{exc.record.compression!r}") from exc
        raise LogFormatError(f"{p}: corrupt chunk at byte {good}: CRC mismatch") from exc
    if isinstance(exc, UnsupportedCompressionError):
        raise LogFormatError(f"{p}: chunk at byte {good}: {exc} (install the zstandard and lz4 "
                             "packages)") from exc
    if isinstance(exc, EndOfFile):
        if not src.hit_end:
            raise LogFormatError(f"{p}: corrupt chunk at byte {good}: a record inside it is "
                                 "incomplete") from exc
        end = _record_end(fh, good, src.size)
        if end is None or end > src.size:          # the record really is cut off
            if claims_complete:
                raise LogFormatError(f"{p}: corrupt MCAP: the record at byte {good} runs past "
                                     "the end of the file") from exc
            if not header_seen:
                raise LogFormatError(f"{p}: truncated inside the MCAP header") from exc
            return
    what = "record" if header_seen else "header"
    if isinstance(exc, EndOfFile):
        why = "a length inside it points past the end of the file"
    elif isinstance(exc, _Overrun):
        why = str(exc)
    else:
        why = type(exc).__name__
    raise LogFormatError(f"{p}: corrupt MCAP: malformed {what} at byte {good} ({why})") from exc


def read_log(path: str | os.PathLike) -> Log:
    """Read a missionplan MCAP log, recovering a truncated one.

    ``mcap``'s stream reader decodes the records and chunks and checks the chunk and data-section
    CRCs; the summary CRC is checked here. A file that stops part-way (no footer) is read up to
    its last complete record. Raises LogFormatError (one line naming the file) when the file is
    not MCAP, is corrupt (bad CRC, malformed record, bad JSON), is not a missionplan log, comes
    from a newer missionplan, or has a channel with an unknown schema.
    """
    p = Path(path)
    try:
        fh = open(p, "rb")
    except FileNotFoundError as exc:
        raise LogFormatError(f"{p}: no such file") from exc
    except IsADirectoryError as exc:
        raise LogFormatError(f"{p}: is a directory, not an MCAP log") from exc
    except OSError as exc:
        raise LogFormatError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    with fh:
        try:
            return _read_open_log(p, fh)
        except OSError as exc:
            raise LogFormatError(f"{p}: cannot read: {exc.strerror or exc}") from exc


def _read_open_log(p: Path, fh) -> Log:
    n = os.fstat(fh.fileno()).st_size
    head = fh.read(9)
    if len(head) < 8 or head[:8] != MCAP_MAGIC:
        what = "empty file" if n == 0 else "bad magic bytes"
        raise LogFormatError(f"{p}: not an MCAP file ({what})")
    if len(head) == 8:
        raise LogFormatError(f"{p}: truncated before the MCAP header")
    if head[8] != Opcode.HEADER:
        raise LogFormatError(f"{p}: corrupt MCAP: the first record is not a header "
                             f"(opcode 0x{head[8]:02x})")
    # A file that ends with a plausible footer and magic claims to be complete: then a record
    # that runs past the end is corruption, not truncation.
    claims_complete = False
    if n >= 8 + _FOOTER_BYTES + 8:
        fh.seek(n - 8 - _FOOTER_BYTES)
        tail = fh.read(_FOOTER_BYTES + 8)
        claims_complete = (tail[-8:] == MCAP_MAGIC and tail[0] == Opcode.FOOTER
                           and int.from_bytes(tail[1:9], "little") == 20)
    fh.seek(0)
    src = _File(fh, n)

    header: Header | None = None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    raw_messages: list[Message] = []
    metadata: dict[str, dict[str, str]] = {}
    statistics: Statistics | None = None
    footer: Footer | None = None
    data_end_seen = False
    complete = False                # footer and closing magic read
    good = 0                        # end of the last complete record
    try:
        for record in _Reader(src).records:
            good = src.pos
            if header is None:
                if not isinstance(record, Header):
                    raise LogFormatError(f"{p}: corrupt MCAP: the first record is not a header")
                header = record
            elif isinstance(record, Message):
                if not data_end_seen:
                    raw_messages.append(record)
            elif isinstance(record, Channel):
                if not data_end_seen:
                    channels.setdefault(record.id, record)
            elif isinstance(record, Schema):
                if not data_end_seen:
                    schemas.setdefault(record.id, record)
            elif isinstance(record, Metadata):
                metadata.setdefault(record.name, dict(record.metadata))
            elif isinstance(record, DataEnd):
                data_end_seen = True
            elif isinstance(record, Statistics):
                statistics = record
            elif isinstance(record, Footer):
                footer = record
            # indexes, summary offsets, attachments: not needed
        complete = True
    except LogFormatError:
        raise
    except (McapError, ValueError, *_decoder_errors()) as exc:
        # Raises unless the file simply stops there (then it is read up to `good`).
        _check_truncation(p, fh, exc, src=src, good=good, header_seen=header is not None,
                          footer_seen=footer is not None, data_end_seen=data_end_seen,
                          claims_complete=claims_complete)
    assert header is not None       # the first record read is a Header, or the read raised

    if footer is not None and footer.summary_crc:
        footer_at = good - _FOOTER_BYTES
        start = footer.summary_start or footer_at
        if not 0 < start <= footer_at:
            raise LogFormatError(f"{p}: corrupt MCAP: the footer's summary offset {start} is "
                                 "outside the file")
        fh.seek(start)
        if zlib.crc32(fh.read(footer_at + 9 + 16 - start)) != footer.summary_crc:
            raise LogFormatError(f"{p}: corrupt MCAP: summary CRC mismatch")
    recovered = not complete
    read_upto = good + 8 if complete else good

    # Version before schemas: a newer log may use schemas this version has never heard of.
    info = metadata.get(METADATA_NAME)
    if info is None:
        if not recovered or metadata:
            raise LogFormatError(f"{p}: not a missionplan log (no '{METADATA_NAME}' metadata record)")
        raise LogFormatError(f"{p}: truncated before its '{METADATA_NAME}' metadata record")
    try:
        version = int(info.get("log_schema_version", ""))
    except ValueError:
        raise LogFormatError(f"{p}: corrupt metadata: log_schema_version "
                             f"{info.get('log_schema_version')!r} is not an integer") from None
    if version > LOG_SCHEMA_VERSION:
        raise LogFormatError(f"{p}: written by a newer missionplan (log schema version {version}; "
                             f"this missionplan {__version__} reads up to {LOG_SCHEMA_VERSION})")
    if version < 1:
        raise LogFormatError(f"{p}: corrupt metadata: log_schema_version {version}")

    if complete and statistics is not None and statistics.message_count != len(raw_messages):
        raise LogFormatError(f"{p}: corrupt MCAP: the summary counts {statistics.message_count} "
                             f"messages, the data section holds {len(raw_messages)}")

    schema_of_channel: dict[int, str] = {}
    for cid, ch in channels.items():
        sch = schemas.get(ch.schema_id)
        if sch is None:
            raise LogFormatError(f"{p}: channel {ch.topic!r} has no schema (schema id {ch.schema_id})")
        if sch.name not in SCHEMAS or sch.encoding != "jsonschema":
            raise LogFormatError(f"{p}: channel {ch.topic!r} has unknown schema {sch.name!r} "
                                 f"(encoding {sch.encoding!r})")
        if ch.message_encoding != "json":
            raise LogFormatError(f"{p}: channel {ch.topic!r} has message encoding "
                                 f"{ch.message_encoding!r}, expected 'json'")
        schema_of_channel[cid] = sch.name

    messages: dict[str, list[LogMessage]] = {}
    schemas_by_topic: dict[str, str] = {}
    for msg in raw_messages:
        ch = channels.get(msg.channel_id)
        if ch is None:
            raise LogFormatError(f"{p}: message refers to unknown channel id {msg.channel_id}")
        try:
            payload = json.loads(bytes(msg.data))
        except (ValueError, UnicodeDecodeError) as exc:
            raise LogFormatError(f"{p}: message on {ch.topic} (sequence {msg.sequence}) is not valid "
                                 "JSON") from exc
        if not isinstance(payload, dict):
            raise LogFormatError(f"{p}: message on {ch.topic} (sequence {msg.sequence}) is not a "
                                 "JSON object")
        name = schema_of_channel[msg.channel_id]
        if name == "missionplan.MavlinkFrame":
            missing = [k for k in ("direction", "sysid", "msg_name", "time_ns", "raw_b64")
                       if k not in payload]
            if missing:
                raise LogFormatError(f"{p}: frame on {ch.topic} (sequence {msg.sequence}) lacks "
                                     f"field {missing[0]!r}")
        schemas_by_topic[ch.topic] = name
        messages.setdefault(ch.topic, []).append(
            LogMessage(topic=ch.topic, schema=name, log_time_ns=msg.log_time,
                       sequence=msg.sequence, data=payload))

    return Log(path=p, library=header.library, schema_version=version, metadata=metadata,
               messages=messages, complete=complete, recovered=recovered,
               recovered_bytes=min(read_upto, n), file_bytes=n, message_count=len(raw_messages),
               schemas_by_topic=schemas_by_topic)


__all__ = ["LOG_SCHEMA_VERSION", "SCHEMAS", "LinkRecorder", "Log", "LogMessage", "RecordedFrame", "Recorder",
           "VehicleKey", "check_link_label", "check_log_path", "encode_json", "location_fix",
           "plan_document_geojson", "read_log", "vehicle_frame_id", "vehicle_prefix"]
