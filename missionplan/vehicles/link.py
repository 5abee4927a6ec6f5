"""The MAVLink link: the one module of missionplan that imports ``pymavlink.mavutil``.

A ``Link`` is one connection, opened from a pymavlink-style connection string:

* ``udpin:HOST:PORT`` -- we bind HOST:PORT and the vehicles send to us (port 0 binds a free
  port; ``Link.local_address`` tells which). Frames for a sysid go to the addresses that
  sysid was heard from (in the last 5 s), so vehicles on different ports share one socket.
* ``udpout:HOST:PORT`` -- we send to HOST:PORT (a vehicle, or a fleet sharing one port, is
  listening there) and accept frames from that address only. We send a GCS HEARTBEAT once a
  second so the vehicle learns our address.
* On every link our GCS HEARTBEAT goes out once a second, or as often as the fastest vehicle on
  it sends its own (1 Hz of *its* clock): a SITL sped up 20 times is answered 20 times a second.
  PX4 forgets a ground station it has not heard for 2.5 s of its clock (and then sends it no
  STATUSTEXT), which at speed-up 20 is an eighth of a second.
* ``tcp:HOST:PORT`` -- we connect to a TCP server (ArduPilot SITL's 5760).
* a serial port -- a telemetry radio (SiK, RFD900) or an autopilot on USB: ``/dev/ttyUSB0``,
  ``/dev/ttyUSB0,57600`` (MAVProxy's form) or ``serial:/dev/ttyUSB0:57600``; 57600 baud unless
  given. Opened through pymavlink's ``mavserial`` (pyserial); the bytes are a stream, as on TCP,
  and the vehicles behind it are routed by sysid. A device that does not exist is refused by
  ``run.check_connection_string`` (InputError) and by ``Link.open`` (LinkError).

Frames are MAVLink 2 (``MAVLINK20=1`` is set before pymavlink is imported). Messages are
routed by the sender's sysid; ``recv`` hands back ``Frame`` objects. Each UDP datagram is
parsed on its own, so a truncated or garbled datagram cannot swallow the next one.

Signing: with ``signing_key`` set (32 bytes; ``load_signing_key`` reads a key file) every
outgoing frame is signed and every received frame without a valid signature is dropped
(counted in ``Link.stats['rejected']`` and reported to the sink as ``link_rejected``).

Every frame sent or received goes to ``sink.frame(direction, sysid, raw, msg_name, fields,
time_ns)``: the whole frame bytes plus the decoded fields.

Labels: a sysid is unique only within a link, so where a run's sysids repeat, each link has a
``label`` (``LinkPool.label``; chosen by ``run.link_labels``) and its sink is the one the run's
sink gives it, ``sink.for_link(label)`` (a ``run.RunSink``: the recorder files it under
``/link/<label>/...``). Connection strings are parsed by ``run.parse_connection``.
"""

from __future__ import annotations

import collections
import errno
import hashlib
import math
import os
import select
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"        # before pymavlink is imported, here or anywhere

from ..errors import InputError, LinkError  # noqa: E402
from ..run import RunSink, parse_connection, serial_device_problem  # noqa: E402
from .frames import Codec, Decoded  # noqa: E402
from .serialport import SerialPort  # noqa: E402
from ..types import EventSink, NullSink  # noqa: E402

__all__ = ["Frame", "Link", "LinkPool", "load_signing_key", "autopilot_name", "mavlink"]

_STREAMS = ("tcp", "serial")            # byte streams: frames may span reads
_UDP_MAX = 65535
_MIN_HEARTBEAT_S = 0.02                  # our GCS HEARTBEAT at most 50 times a second

# pymavlink.mavutil and its dialect (about 0.1 s to import) come in on first use: a process that
# never opens a link (a plan without --upload) does not pay for them. ``mavlink`` (the dialect
# module) is a module attribute all the same (PEP 562 ``__getattr__`` below).
_MAVUTIL: Any = None
_CODEC: Codec | None = None             # unsigned scalar frames packed and parsed without pymavlink
_AUTOPILOTS: dict[int, str] = {}
_AUTOPILOT_GENERIC = _AUTOPILOT_INVALID = -1


def _mavutil() -> Any:
    global _MAVUTIL, _CODEC, _AUTOPILOTS, _AUTOPILOT_GENERIC, _AUTOPILOT_INVALID
    if _MAVUTIL is None:
        from pymavlink import mavutil

        if getattr(mavutil.mavlink, "WIRE_PROTOCOL_VERSION", "1.0") != "2.0":
            # pymavlink was imported earlier without MAVLINK20: load the MAVLink 2 dialect now.
            mavutil.set_dialect(mavutil.current_dialect)
        ml = mavutil.mavlink
        _CODEC = Codec(ml)
        _AUTOPILOTS = {ml.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", ml.MAV_AUTOPILOT_PX4: "px4"}
        _AUTOPILOT_GENERIC, _AUTOPILOT_INVALID = ml.MAV_AUTOPILOT_GENERIC, ml.MAV_AUTOPILOT_INVALID
        _MAVUTIL = mavutil
    return _MAVUTIL


def __getattr__(name: str) -> Any:
    if name == "mavlink":
        return _mavutil().mavlink
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def autopilot_name(mav_autopilot: int) -> str:
    """'ardupilot', 'px4', or 'generic' / 'unknown(N)' from HEARTBEAT.autopilot."""
    _mavutil()
    if mav_autopilot in _AUTOPILOTS:
        return _AUTOPILOTS[mav_autopilot]
    if mav_autopilot == _AUTOPILOT_GENERIC:
        return "generic"
    return f"unknown({int(mav_autopilot)})"


def load_signing_key(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte MAVLink 2 signing key in ``path``.

    A file of exactly 32 bytes is the raw key. Anything else is a passphrase (one line of
    ASCII, the line ending stripped) turned into a key as MAVProxy's ``signing`` module does
    it: ``sha256(passphrase.encode('ascii')).digest()``.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{p}: cannot read signing key: {exc.strerror or exc}") from exc
    if len(data) == 32:
        return data
    text = data.rstrip(b"\r\n")
    if not text:
        raise InputError(f"{p}: signing key file is empty (need 32 raw bytes or a passphrase)")
    if b"\n" in text or b"\r" in text:
        raise InputError(f"{p}: signing passphrase must be one line")
    try:
        passphrase = text.decode("ascii")
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: signing key is neither 32 raw bytes nor an ASCII passphrase"
                         f" ({len(data)} bytes)") from exc
    return hashlib.sha256(passphrase.encode("ascii")).digest()


@dataclass(frozen=True)
class Frame:
    """One received MAVLink message, routed by the sender's sysid."""

    sysid: int
    compid: int
    msg_name: str
    fields: dict[str, Any]
    raw: bytes
    time_ns: int
    signed: bool


def _open_serial(conn: str, device: str, baud: int, source_system: int, source_component: int) -> Any:
    why = serial_device_problem(device)
    if why is not None:
        raise LinkError(f"cannot open {conn}: {why}")
    try:
        f = _mavutil().mavserial(device, baud=baud, source_system=source_system,
                                 source_component=source_component)
    except (OSError, ValueError) as exc:      # serial.SerialException is an OSError
        err = getattr(exc, "errno", None)
        if err in (errno.EACCES, errno.EPERM):
            why = "permission denied (on Linux: add yourself to the 'dialout' group, then log in again)"
        elif err == errno.EBUSY:
            why = "the device is busy (another program has it open?)"
        elif "configure port" in str(exc) or err == errno.ENOTTY:
            why = f"{device} is not a serial port ({exc})"
        else:
            why = str(getattr(exc, "strerror", None) or exc)
        raise LinkError(f"cannot open {conn}: {why}") from exc
    f.port = SerialPort(f.port, device, baud)
    return f


def _fields_of(msg: Any) -> dict[str, Any]:
    d = msg.to_dict()
    d.pop("mavpackettype", None)
    return d



class Link:
    """One MAVLink 2 connection shared by any number of vehicles (routed by sysid)."""

    ROUTE_MEMORY_S = 5.0

    def __init__(self, conn: str, mavfile: Any, scheme: str, *, sink: EventSink,
                 signing_key: bytes | None, source_system: int, source_component: int,
                 heartbeat_interval_s: float):
        _mavutil()                          # the codec and the constants (imported once)
        self.connection = conn
        self.label: str | None = None       # set by LinkPool where the run's sysids repeat
        self._file = mavfile
        self._sock: socket.socket = mavfile.port
        self._mav = mavfile.mav
        self.scheme = scheme
        self.sink = sink
        self.signing = signing_key is not None
        # unsigned links pack frames themselves; UDP ones parse them too (a datagram holds
        # whole frames; a byte stream (TCP, serial) is left to pymavlink's buffering parser)
        self._fast_tx = signing_key is None
        self._fast_rx = signing_key is None and scheme not in _STREAMS
        self.source_system = source_system
        self.source_component = source_component
        self.heartbeat_interval_s = heartbeat_interval_s
        # udpin: every address each sysid was heard from, with when (monotonic s).
        self._addrs_of: dict[int, dict[tuple[str, int], float]] = {}
        self._clients: dict[tuple[str, int], float] = {}
        self._peer: tuple[str, int] | None = None      # udpout: the one address we talk to
        if scheme == "udpout":
            host, port = mavfile.destination_addr
            try:
                self._peer = (socket.gethostbyname(host), int(port))
            except OSError as exc:
                raise LinkError(f"cannot open {conn}: cannot resolve '{host}'") from exc
            mavfile.destination_addr = self._peer
        self._lock = threading.RLock()
        self._backlog: collections.deque[Frame] = collections.deque()
        self._last_hb_sent = -1e18
        self._closed = False
        self.heartbeat_fields: dict[int, dict[str, Any]] = {}  # sysid -> its latest HEARTBEAT
        self._vehicle_hb: dict[int, tuple[float, float]] = {}  # sysid -> (last seen, mean gap) s
        # sysid -> why its HEARTBEATs were dropped ('unsigned' / 'signed with another key')
        self._refused_heartbeats: dict[int, str] = {}
        self.stats = collections.Counter()

    # ------------------------------------------------------------------ opening
    @classmethod
    def open(cls, conn: str, *, signing_key: bytes | None = None, sink: EventSink | None = None,
             source_system: int = 255, source_component: int = 190,
             heartbeat_interval_s: float = 1.0) -> "Link":
        scheme, host, port = parse_connection(conn)
        if signing_key is not None and len(signing_key) != 32:
            raise LinkError(f"signing key for {conn} must be 32 bytes, got {len(signing_key)}")
        device = f"{scheme}:{host}:{port}"
        mavutil = _mavutil()
        try:
            if scheme == "serial":
                f = _open_serial(conn, host, port, source_system, source_component)
            elif scheme == "tcp":
                f = mavutil.mavlink_connection(device, source_system=source_system,
                                               source_component=source_component, retries=0)
            else:
                f = mavutil.mavlink_connection(device, source_system=source_system,
                                               source_component=source_component)
        except (OSError, ValueError) as exc:
            raise LinkError(f"cannot open {conn}: {getattr(exc, 'strerror', None) or exc}"
                            ) from exc
        f.mav.robust_parsing = True
        if signing_key is not None:
            # No allow_unsigned_callback: unsigned and badly signed frames are rejected.
            f.setup_signing(bytes(signing_key), sign_outgoing=True, allow_unsigned_callback=None)
        return cls(conn, f, scheme, sink=sink or NullSink(), signing_key=signing_key,
                   source_system=source_system, source_component=source_component,
                   heartbeat_interval_s=heartbeat_interval_s)

    def __enter__(self) -> "Link":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def local_address(self) -> tuple[str, int]:
        """The (host, port) our socket is bound to."""
        host, port = self._sock.getsockname()[:2]
        return host, port

    def fileno(self) -> int:
        return self._sock.fileno()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._file.close()
            except OSError:
                pass

    @property
    def closed(self) -> bool:
        return self._closed

    # ------------------------------------------------------------------ sending
    def send(self, sysid: int, msg_name: str, **fields: Any) -> bytes:
        """Encode and send one message meant for vehicle ``sysid``; returns the frame bytes."""
        name = msg_name.upper()
        lay = _CODEC.by_name(name) if self._fast_tx else None
        msg = None
        if lay is None:
            encoder = getattr(self._mav, msg_name.lower() + "_encode", None)
            if encoder is None:
                raise LinkError(f"unknown MAVLink message {msg_name} for sysid {sysid}")
            msg = encoder(**fields)
        with self._lock:
            if self._closed:
                raise LinkError(f"link {self.connection} is closed (sending {msg_name} to "
                                f"sysid {sysid})")
            mav = self._mav
            if lay is not None:
                buf, fields = _CODEC.encode(lay, fields, mav.seq, mav.srcSystem, mav.srcComponent)
            else:
                buf = bytes(msg.pack(mav))
            mav.seq = (mav.seq + 1) % 256
            self._write(buf, sysid)
            self.stats["tx"] += 1
        if type(self.sink) is not NullSink:          # nothing to encode for a run without a record
            shown = {n: fields[n] for n in lay.fieldnames} if lay is not None else _fields_of(msg)
            self.sink.frame("tx", int(sysid), buf, name, shown, time.time_ns())
        return buf

    def send_raw(self, data: bytes, sysid: int = 0) -> None:
        """Send bytes as they are (tests and fault injection)."""
        with self._lock:
            self._write(bytes(data), sysid)

    def _write(self, buf: bytes, sysid: int) -> None:
        try:
            if self.scheme == "udpin":
                for a in self._targets(sysid):
                    self._sock.sendto(buf, a)
            elif self.scheme == "udpout":
                self._sock.sendto(buf, self._peer)
            else:
                self._sock.sendall(buf)
        except BlockingIOError:
            self.stats["tx_dropped"] += 1    # socket buffer full: like a lost datagram
        except OSError as exc:
            if self.scheme in _STREAMS:
                raise LinkError(f"{self.connection}: send to sysid {sysid} failed: "
                                f"{exc.strerror or exc}") from exc
            self.stats["tx_error"] += 1      # e.g. ECONNREFUSED from an earlier datagram

    def _targets(self, sysid: int) -> list[tuple[str, int]]:
        """udpin: where a frame for ``sysid`` goes -- every address that sysid was heard from
        in the last ``ROUTE_MEMORY_S`` (so a frame forged with its sysid from elsewhere can
        add a destination but never take the vehicle's own away); all clients if unknown."""
        seen = self._addrs_of.get(sysid)
        if not seen:
            return list(self._clients)
        newest = max(seen.values())
        return [a for a, t in seen.items() if newest - t <= self.ROUTE_MEMORY_S]

    def _heartbeat_every_s(self) -> float:
        gaps = [gap for _, gap in self._vehicle_hb.values()]
        fastest = min(gaps) if gaps else self.heartbeat_interval_s
        return max(_MIN_HEARTBEAT_S, min(self.heartbeat_interval_s, fastest))

    def _maybe_heartbeat(self) -> None:
        now = time.monotonic()
        if now - self._last_hb_sent < self._heartbeat_every_s():
            return
        self._last_hb_sent = now
        if self.scheme == "udpin" and not self._clients:
            return
        ml = _mavutil().mavlink
        self.send(0, "HEARTBEAT", type=ml.MAV_TYPE_GCS, autopilot=ml.MAV_AUTOPILOT_INVALID,
                  base_mode=0, custom_mode=0, system_status=ml.MAV_STATE_ACTIVE)

    # ------------------------------------------------------------------ receiving
    def recv(self, timeout_s: float = 0.0) -> list[Frame]:
        """Frames received within ``timeout_s`` (at least one if any arrived; may be empty).

        Sends our GCS HEARTBEAT when one is due. With ``timeout_s`` 0 it only reads what is
        already there (no ``select``: the driver has done that for all its links at once).
        """
        with self._lock:
            if self._closed:
                raise LinkError(f"link {self.connection} is closed")
            self._maybe_heartbeat()
            if self._backlog:
                out = list(self._backlog)
                self._backlog.clear()
                out.extend(self._read_available())
                return out
            if timeout_s > 0:
                try:
                    ready, _, _ = select.select([self._sock], [], [], timeout_s)
                except (OSError, ValueError) as exc:
                    raise LinkError(f"{self.connection}: {exc}") from exc
                if not ready:
                    return []
            return self._read_available()

    def recv_ready(self, reads: int = 1) -> list[Frame]:
        """The frames of up to ``reads`` datagrams (UDP) or reads (a stream) of what ``select``
        found ready, plus any kept back. With one vehicle on a link one read is what there is,
        and the read that would find nothing is saved (the driver's next ``select`` over all its
        links says whether more is waiting); a link shared by many vehicles is read for as many.
        Sends our GCS HEARTBEAT when one is due."""
        with self._lock:
            if self._closed:
                raise LinkError(f"link {self.connection} is closed")
            self._maybe_heartbeat()
            out = list(self._backlog)
            self._backlog.clear()
            out.extend(self._read_available(max(1, reads)))
            return out

    def keepalive(self) -> None:
        """Send our GCS HEARTBEAT if one is due (what ``recv`` does first)."""
        with self._lock:
            if not self._closed:
                self._maybe_heartbeat()

    @property
    def pending(self) -> bool:
        """Frames are kept for the next ``recv`` (heard while waiting for a heartbeat)."""
        return bool(self._backlog)

    def _read_available(self, reads: int = 10_000) -> list[Frame]:
        out: list[Frame] = []
        sock = self._sock
        stream = self.scheme in _STREAMS
        for _ in range(reads):           # bounded: never spin forever on a flood
            try:
                if stream:
                    data = sock.recv(_UDP_MAX)
                    addr = None
                    if data == b"":
                        raise LinkError(f"{self.connection}: connection closed by the vehicle")
                else:
                    data, addr = sock.recvfrom(_UDP_MAX)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                self.stats["refused"] += 1    # ICMP port unreachable after a udpout send
                continue
            except OSError as exc:
                raise LinkError(f"{self.connection}: receive failed: {exc.strerror or exc}"
                                ) from exc
            self.stats["rx_bytes"] += len(data)
            out.extend(self._parse(data, addr))
        return out

    def _parse(self, data: bytes, addr: tuple[str, int] | None) -> list[Frame]:
        now_ns = time.time_ns()
        decoded: list[Decoded] = []
        start = 0
        if self._fast_rx:
            decoded, start = _CODEC.decode(data)
        if start < len(data):
            decoded.extend(self._parse_slow(data[start:] if start else data, addr))
        frames: list[Frame] = []
        sink = None if type(self.sink) is NullSink else self.sink
        for sysid, compid, name, fields, raw, signed in decoded:
            if sysid == self.source_system and compid == self.source_component:
                continue                  # our own frame reflected back
            if self._peer is not None and addr != self._peer:
                # udpout: only the address we send to speaks for the vehicles behind it.
                self._reject(f"frame from {addr[0]}:{addr[1]}, not from {self._peer[0]}:"
                             f"{self._peer[1]}", raw)
                continue
            if self.scheme == "udpin" and addr is not None and sysid != 0:
                t = time.monotonic()
                self._addrs_of.setdefault(sysid, {})[addr] = t
                self._clients[addr] = t
            if name == "HEARTBEAT" and fields.get("autopilot") != _AUTOPILOT_INVALID:
                self.heartbeat_fields[sysid] = fields
                self._note_vehicle_heartbeat(sysid)
            self.stats["rx"] += 1
            if sink is not None:
                sink.frame("rx", sysid, raw, name, fields, now_ns)
            frames.append(Frame(sysid, compid, name, fields, raw, now_ns, signed))
        return frames

    def _parse_slow(self, data: bytes, addr: tuple[str, int] | None) -> list[Decoded]:
        """pymavlink's parser: signed frames, MAVLink 1, messages with arrays, and junk."""
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception as exc:  # noqa: BLE001 - pymavlink raises bare Exceptions on junk
            msgs = []
            self._reject(f"unparsable: {type(exc).__name__}: {exc}", data)
        if addr is not None:
            # A UDP datagram holds whole frames: drop a partial frame rather than let it
            # swallow the start of the next datagram.
            if self._mav.buf_len() > 0:
                self._reject("truncated frame", bytes(self._mav.buf[self._mav.buf_index:]))
            self._mav.buf = bytearray()
            self._mav.buf_index = 0
            self._mav.expected_length = _mavutil().mavlink.HEADER_LEN_V1 + 2
        out: list[Decoded] = []
        for m in msgs:
            name = m.get_type()
            if name == "BAD_DATA":
                self._reject(getattr(m, "reason", "bad data"), bytes(m.get_msgbuf()))
                continue
            out.append((m.get_srcSystem(), m.get_srcComponent(), name, _fields_of(m),
                        bytes(m.get_msgbuf()), bool(getattr(m, "_signed", False))))
        return out

    def _note_vehicle_heartbeat(self, sysid: int) -> None:
        """Track how often a vehicle heartbeats (a smoothed wall gap), to answer as often."""
        t = time.monotonic()
        last = self._vehicle_hb.get(sysid)
        if last is None:
            self._vehicle_hb[sysid] = (t, math.inf)             # no gap known yet
        else:
            gap = t - last[0]
            self._vehicle_hb[sysid] = (t, gap if math.isinf(last[1]) else 0.5 * last[1] + 0.5 * gap)

    def _reject(self, reason: str, data: bytes) -> None:
        self.stats["rejected"] += 1
        if self.signing and "signature" in str(reason).lower():
            self._note_refused_heartbeat(data)
        self.sink.event("link_rejected", {"connection": self.connection, "reason": str(reason),
                                          "bytes": len(data), "hex": data[:64].hex()})

    def _note_refused_heartbeat(self, data: bytes) -> None:
        """Remember a HEARTBEAT dropped by the signature check, to say why a vehicle seems silent."""
        # MAVLink 2 header: magic 0xFD, len, incompat_flags, compat_flags, seq, sysid, compid, msgid[3]
        if len(data) < 10 or data[0] != 0xFD:
            return
        msg_id = data[7] | data[8] << 8 | data[9] << 16
        ml = _mavutil().mavlink
        if msg_id != ml.MAVLINK_MSG_ID_HEARTBEAT:
            return
        signed = bool(data[2] & ml.MAVLINK_IFLAG_SIGNED)
        self._refused_heartbeats[data[5]] = "signed with another key" if signed else "unsigned"

    def silence_reason(self, sysid: int) -> str | None:
        """Why no valid HEARTBEAT of ``sysid`` got through, when the link saw some it refused."""
        how = self._refused_heartbeats.get(sysid)
        if how is None or sysid in self.heartbeat_fields:
            return None
        return (f"its heartbeats arrive {how} and are refused (check --signing-key: both ends "
                "need the same key)")

    # ------------------------------------------------------------------ heartbeats
    def wait_heartbeat(self, sysid: int, timeout_s: float = 10.0) -> str:
        """The autopilot name ('ardupilot', 'px4', ...) of ``sysid``'s HEARTBEAT.

        Other frames received meanwhile are kept for the next ``recv``. Raises LinkError
        "no heartbeat from sysid N on CONN within T s".
        """
        deadline = time.monotonic() + timeout_s
        kept: list[Frame] = []
        try:
            while True:
                hb = self._heartbeat_of(sysid)
                if hb is not None:
                    return hb
                left = deadline - time.monotonic()
                if left <= 0:
                    why = self.silence_reason(sysid)
                    raise LinkError(f"no heartbeat from sysid {sysid} on {self.connection} "
                                    f"within {timeout_s:g} s" + (f": {why}" if why else ""))
                for fr in self.recv(min(left, self.heartbeat_interval_s / 2)):
                    if not (fr.msg_name == "HEARTBEAT" and fr.sysid == sysid):
                        kept.append(fr)
        finally:
            with self._lock:
                self._backlog.extend(kept)

    def _heartbeat_of(self, sysid: int) -> str | None:
        hb = self.heartbeat_fields.get(sysid)
        return autopilot_name(hb.get("autopilot", 0)) if hb is not None else None

    def peer_connection_string(self) -> str:
        """For udpin links: the udpout string a peer on this machine would send to."""
        host, port = self.local_address
        if host in ("0.0.0.0", ""):
            host = "127.0.0.1"
        return f"udpout:{host}:{port}"


class LinkPool:
    """Links opened once per connection string and shared by every phase of a run
    (autopilot detection, upload, flight), closed together. ``label(conn, label)`` names the
    link of a connection string before it opens (where the run's sysids repeat); its sink is
    then ``sink.for_link(label)``."""

    def __init__(self, *, signing_key: bytes | None = None, sink: RunSink | None = None):
        self.signing_key = signing_key
        self.sink = sink if sink is not None else NullSink()
        self._links: dict[str, Link] = {}
        self._failed: dict[str, LinkError] = {}
        self._labels: dict[str, str] = {}

    def label(self, conn: str, label: str) -> None:
        """Label the link of ``conn`` (its frames and events are recorded under the label)."""
        self._labels[conn] = label
        link = self._links.get(conn)
        if link is not None:
            link.label = label
            link.sink = self._sink_for(label)

    def get(self, conn: str) -> Link:
        """The open link for ``conn`` (raises the LinkError it failed to open with, every time)."""
        if conn in self._failed:
            raise self._failed[conn]
        link = self._links.get(conn)
        if link is None:
            label = self._labels.get(conn)
            try:
                link = Link.open(conn, signing_key=self.signing_key, sink=self._sink_for(label))
            except LinkError as exc:
                self._failed[conn] = exc
                raise
            link.label = label
            self._links[conn] = link
        return link

    def _sink_for(self, label: str | None) -> EventSink:
        return self.sink if label is None else self.sink.for_link(label)

    def set_sink(self, sink: RunSink) -> None:
        self.sink = sink
        for link in self._links.values():
            link.sink = self._sink_for(link.label)

    def close(self) -> None:
        for link in self._links.values():
            link.close()
        self._links.clear()

    def __enter__(self) -> "LinkPool":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
