"""Writing a run's log: the :class:`Recorder` (an MCAP file, a writer thread) and the checks
that a log path is safe to write.

A :class:`Recorder` is a ``run.RunSink``: the links hand it every MAVLink frame, the uploader
every MISSION_ACK and result, the operations the run's missions and telemetry, the façade the
inputs, the plan, the GeoJSON layers and the planned poses, each by vehicle (``run.VehicleKey``).
Everything goes to one MCAP file with JSON-encoded channels and ``jsonschema`` schemas
(:mod:`.topics`), so Foxglove opens it as is (its Map panel shows the ``foxglove.GeoJSON`` and
``foxglove.LocationFix`` channels). The sink of a labelled link is ``Recorder.for_link(label)``
(a :class:`LinkRecorder`): the link thread's cost per frame stays one extra call.

Crash safety: messages are queued, then written into an MCAP chunk by the recorder's writer
thread; a flush closes the chunk, writes it and fsyncs, so whatever was flushed survives a
SIGKILL. ``record_plan``/``record_inputs``/``record_missions`` flush before they return; after a
``mission_ack`` or ``upload_result`` event the writer thread flushes as soon as the link has been
quiet for 20 ms (at most 0.2 s later), off the link's thread; everything is flushed at least every
``flush_interval_s`` (1 s).

Log paths: a log never replaces an input of its run nor a file that is not a missionplan log
(:func:`check_log_path`, and the Recorder itself).
"""

from __future__ import annotations

import atexit
import functools
import itertools
import json
import os
import platform
import re
import struct
import threading
import time
import weakref
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

from mcap.exceptions import McapError
from mcap.writer import CompressionType, IndexType, Writer

from .. import __version__
from ..codec import mission_to_dict
from ..errors import InputError, RecordingError
from ..run import VehicleKey
from ..types import Mission
from .reader import is_missionplan_log
from .topics import (EVENT_SCHEMA, LOG_SCHEMA_VERSION, MCAP_MAGIC, METADATA_NAME, SCHEMAS, TOPIC_RE,
                     check_link_label, encode_json, frame_json, location_fix, vehicle_frame_id,
                     vehicle_prefix)

_EPOCH_FLOOR_NS = 100_000_000_000_000_000   # 1973: smaller frame times are a monotonic clock
# No attachment index: we write no attachments, and the writer would point a summary offset at
# the empty group (MCAP doctors flag that). Every log has metadata and, through /run/end, a chunk.
_INDEXES = IndexType.CHUNK | IndexType.MESSAGE | IndexType.METADATA
_FLUSH_EVENTS = frozenset({"mission_ack", "upload_result"})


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
                if not is_missionplan_log(fh, size):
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
    existing missionplan log may be (re)written; its folder must exist (the default ``logs/`` is
    made by ``Recorder.default_path``). Reads at most the first records of an existing file, so
    call it before any work."""
    p = Path(path)
    for inp in inputs:
        if inp is not None and str(inp) != "" and _samefile(p, Path(inp)):
            raise InputError(f"{what} {path}: is {inp}, an input of this run; a log never replaces "
                             "an input (give another log path)")
    if _check_existing(p, what):
        return
    from ..files import check_writable_file

    check_writable_file(p, what)        # its folder must exist: a log never makes folders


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

    def record_geo(self, geojson: dict[str, Any] | str, topic: str = "/plan/geo") -> None:
        """A GeoJSON object (FeatureCollection) as foxglove.GeoJSON."""
        text = geojson if isinstance(geojson, str) else encode_json(geojson).decode("utf-8")
        self._write(topic, "foxglove.GeoJSON", encode_json({"geojson": text}), None)

    def record_pose(self, vehicle: VehicleKey, lat_deg: float, lon_deg: float, alt_m: float,
                    time_ns: int | None = None, topic: str = "/plan/poses") -> None:
        """A planned vehicle position as foxglove.LocationFix (frame_id ``vehicle/<sysid>``, or
        ``link/<label>/vehicle/<sysid>`` for a vehicle of a labelled link)."""
        t = self._epoch_ns(time_ns)
        frame_id = vehicle_frame_id(_checked(vehicle))
        self._write(topic, "foxglove.LocationFix",
                    encode_json(location_fix(lat_deg, lon_deg, alt_m, t, frame_id)), t)

    def record_telemetry(self, vehicle: VehicleKey, lat_deg: float, lon_deg: float, alt_m: float,
                         time_ns: int | None = None) -> None:
        """A flown position as foxglove.LocationFix on ``/vehicle/<sysid>/position`` (on
        ``/link/<label>/vehicle/<sysid>/position`` for a vehicle of a labelled link)."""
        self.record_pose(vehicle, lat_deg, lon_deg, alt_m, time_ns,
                         topic=vehicle_prefix(_checked(vehicle)) + "/position")

    def record_mission(self, mission: Mission, vehicle: VehicleKey | None = None) -> None:
        """The mission items as uploaded, on ``/vehicle/<sysid>/mission`` (or the labelled
        link's topic, for a ``vehicle`` on a labelled link); flushed."""
        self.record_missions([(vehicle or VehicleKey(mission.sysid), mission)])

    def record_missions(self, missions: Iterable[tuple[VehicleKey, Mission]]) -> None:
        """Every (vehicle, mission) of a fleet (as ``record_mission``), then one flush: a swarm's
        thousand missions cost one fsync, not a thousand."""
        for vehicle, mission in missions:
            if int(vehicle.sysid) != mission.sysid:
                raise RecordingError(f"{self.path}: mission of {mission.vehicle} (sysid {mission.sysid}) "
                                     f"filed under vehicle {vehicle}")
            doc = mission_to_dict(mission)
            if vehicle.link is not None:
                doc = {**doc, "link": check_link_label(vehicle.link)}
            self._write(vehicle_prefix(vehicle) + "/mission", "missionplan.Mission", encode_json(doc), None)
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
            self.record_telemetry(VehicleKey(int(sysid), link), payload["lat_deg"], payload["lon_deg"],
                                  payload["alt_m"], time_ns)
            return
        if topic.startswith("/"):
            full = topic
        elif sysid is not None:
            full = f"{vehicle_prefix(VehicleKey(int(sysid), link))}/{topic}"
        else:
            full = f"/run/{topic}"
        # Encoded by the writer thread; a shallow copy keeps it from later changes by the caller.
        payload = dict(payload)
        if link is not None:
            payload["link"] = link
        self._write(full, EVENT_SCHEMA.get(name, "missionplan.Event"), None,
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
        if not TOPIC_RE.match(topic):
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
        if topic is not None and topic not in self._channels and not TOPIC_RE.match(topic):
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
                    topic = f"{vehicle_prefix(VehicleKey(frame[1], link))}/mavlink/{frame[0]}"
                    data = frame_json(*frame)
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


class LinkRecorder:
    """The sink of one labelled link (``Recorder.for_link``): its frames and events go to the
    recorder under the link's label. An EventSink."""

    __slots__ = ("link", "recorder")

    def __init__(self, recorder: Recorder, link: str):
        self.recorder = recorder
        self.link = link

    def frame(self, direction: str, sysid: int, raw: bytes, msg_name: str,
              fields: dict[str, Any] | None, time_ns: int) -> None:
        self.recorder.frame(direction, sysid, raw, msg_name, fields, time_ns, self.link)

    def event(self, topic: str, payload: dict[str, Any] | Any, time_ns: int | None = None) -> None:
        self.recorder.event(topic, payload, time_ns, link=self.link)



def _close_at_exit(ref: "weakref.ref[Recorder]") -> None:
    rec = ref()
    if rec is not None:
        try:
            rec.close()
        except RecordingError:
            pass


def _checked(vehicle: VehicleKey) -> VehicleKey:
    """``vehicle`` with a link label that can name topics (RecordingError otherwise)."""
    if vehicle.link is not None:
        check_link_label(vehicle.link)
    return vehicle


__all__ = ["LinkRecorder", "Recorder", "check_log_path"]
