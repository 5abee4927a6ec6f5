"""Reading a log back: the query model (messages by topic, frames, missions and events by
vehicle) and recovery of a log that was cut off.

:func:`read_log` reads with ``mcap``'s stream reader (records, chunks, decompression, chunk and
data-section CRCs) and adds what it leaves to the caller: the summary CRC, a file read past its
end (a truncated log is read up to its last complete record, and says how many bytes that was),
a record whose fields overrun its length, and one-line ``LogFormatError``s. Vehicles are
``run.VehicleKey`` values (sysid, link label); the topics and schemas are :mod:`.topics`'.
Missions are read with ``codec.mission_from_dict``. :func:`is_missionplan_log` tells a log of
ours from other files without reading it all (the writer never replaces anything else).
"""

from __future__ import annotations

import base64
import json
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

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

from .. import __version__
from ..codec import mission_from_dict
from ..errors import LogFormatError, PlanFileError
from ..run import VehicleKey
from ..types import Mission
from .topics import LOG_SCHEMA_VERSION, MCAP_MAGIC, METADATA_NAME, SCHEMAS, vehicle_of_topic


@dataclass(frozen=True)
class LogMessage:
    topic: str
    schema: str
    log_time_ns: int
    sequence: int
    data: dict[str, Any]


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
    skipped_chunks: tuple[tuple[int, int], ...] = ()   # (first byte, end byte) of damaged chunks not read
    skipped_messages: int = 0       # messages read whose channel was defined only in a skipped chunk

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
        out = {v[0] for v in map(vehicle_of_topic, self.messages) if v is not None}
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
            got = vehicle_of_topic(topic)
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
            got = vehicle_of_topic(t)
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
        out: dict[VehicleKey, Mission] = {}
        for topic, msgs in self.messages.items():
            if self.schemas_by_topic.get(topic) != "missionplan.Mission" or not msgs:
                continue
            try:
                mission = mission_from_dict(msgs[-1].data, where=topic)
            except PlanFileError as exc:
                raise LogFormatError(f"{self.path}: malformed mission: {exc}") from exc
            got = vehicle_of_topic(topic)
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
            got = vehicle_of_topic(t)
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

    def __init__(self, src: _File, *, resumed: bool = False):
        # resumed past a damaged chunk: no magic to read here, and (as mcap does then) no data
        # section CRC to check, since the reader has not seen the whole data section
        super().__init__(src, skip_magic=resumed, validate_crcs=True, record_size_limit=None)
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


def _damaged_chunk_end(fh, exc: BaseException, *, src: _File, at: int, header_seen: bool,
                       data_end_seen: bool) -> int | None:
    """Where the damaged chunk starting at byte ``at`` ends, when the failure is its content (a
    CRC mismatch, a decompression or decoding error) and the chunk itself was read whole, so the
    records after it can be read; else None."""
    if not header_seen or data_end_seen or isinstance(exc, UnsupportedCompressionError) or src.hit_end:
        return None
    if isinstance(exc, CRCValidationError) and not isinstance(exc.record, Chunk):
        return None                  # the data section's CRC: no chunk to skip
    if isinstance(exc, CRCValidationError) and exc.record.compression not in _KNOWN_COMPRESSIONS:
        return None
    fh.seek(at)
    if fh.read(1) != bytes([Opcode.CHUNK]):
        return None
    end = _record_end(fh, at, src.size)
    if end is None or end != src.pos or end >= src.size:
        return None
    return end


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
    skipped: list[tuple[int, int]] = []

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
    summary_channels: dict[int, Channel] = {}
    summary_schemas: dict[int, Schema] = {}
    resumed = False
    while True:
        try:
            for record in _Reader(src, resumed=resumed).records:
                good = src.pos
                if header is None:
                    if not isinstance(record, Header):
                        raise LogFormatError(f"{p}: corrupt MCAP: the first record is not a header")
                    header = record
                elif isinstance(record, Message):
                    if not data_end_seen:
                        raw_messages.append(record)
                elif isinstance(record, Channel):
                    (summary_channels if data_end_seen else channels).setdefault(record.id, record)
                elif isinstance(record, Schema):
                    (summary_schemas if data_end_seen else schemas).setdefault(record.id, record)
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
            end = _damaged_chunk_end(fh, exc, src=src, at=good, header_seen=header is not None,
                                     data_end_seen=data_end_seen)
            if end is not None:
                # a chunk read whole whose content is damaged: skip it, read on after it
                skipped.append((good, end))
                fh.seek(end)
                src.pos = good = end
                resumed = True
                continue
            # Raises unless the file simply stops there (then it is read up to `good`).
            _check_truncation(p, fh, exc, src=src, good=good, header_seen=header is not None,
                              footer_seen=footer is not None, data_end_seen=data_end_seen,
                              claims_complete=claims_complete)
        break
    for cid, ch in summary_channels.items():        # what a skipped chunk defined, from the summary
        channels.setdefault(cid, ch)
    for sid, sch in summary_schemas.items():
        schemas.setdefault(sid, sch)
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

    if complete and not skipped and statistics is not None and statistics.message_count != len(raw_messages):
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
    orphans = 0
    for msg in raw_messages:
        ch = channels.get(msg.channel_id)
        if ch is None and skipped:
            orphans += 1            # its channel was defined in a skipped chunk only
            continue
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
               schemas_by_topic=schemas_by_topic, skipped_chunks=tuple(skipped), skipped_messages=orphans)


def is_missionplan_log(fh, size: int) -> bool:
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


__all__ = ["Log", "LogMessage", "RecordedFrame", "is_missionplan_log", "read_log"]
