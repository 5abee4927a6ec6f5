"""The UDP endpoint of the simulated vehicles: one socket and one thread serving one or more
vehicles (routed by sysid), MAVLink 2 signing, robust per-datagram parsing, timers.

Link: the endpoint listens on ``bind`` (port 0 picks a free port) and sends everything its
vehicles have to say to every ground station that has sent it a valid frame, and also to
``gcs`` when given (vehicle-initiated, as SITL does towards 14550; the ground station then
uses ``udpin:``). A ground station heard for the first time is greeted with a heartbeat at
once, so the first message it gets from a vehicle names the autopilot. Messages are routed by
``target_system`` (0 = broadcast); messages for other sysids are ignored and counted.

Signing: with ``signing_key`` (32 bytes) every incoming frame must carry a valid signature;
unsigned or badly signed frames are dropped and counted in ``stats['bad_signature']``.

Robustness: every datagram is parsed on its own (UDP carries whole frames); garbage,
truncated frames, bad CRCs and unknown messages are counted in ``stats['bad_frames']``. A
handler error is counted in ``handler_errors`` (and kept in ``last_error``) instead of
stopping the vehicle.
"""

from __future__ import annotations

import hashlib
import heapq
import itertools
import logging
import select
import socket
import struct
import threading
import time
import traceback
import types
from collections import OrderedDict
from typing import Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .errors import SimConfigError, SimLinkError
from .interface import Served

log = logging.getLogger("sitl.mock_vehicle")


def signing_timestamp() -> int:
    """MAVLink 2 signing timestamp: 10 us units since 2015-01-01 (as pymavlink's mavutil)."""
    return int(max(time.time() - 1420070400, 0) * 100_000)


def check_key(signing_key: bytes | None, where: str) -> bytes | None:
    if signing_key is None:
        return None
    if not isinstance(signing_key, (bytes, bytearray)) or len(signing_key) != 32:
        raise SimConfigError(f"{where}: signing_key must be 32 bytes, "
                         f"got {type(signing_key).__name__} of length "
                         f"{len(signing_key) if hasattr(signing_key, '__len__') else '?'}")
    return bytes(signing_key)


def check_signature(parser: Any, msgbuf: bytearray, src_system: int, src_component: int
                     ) -> bool:
    """MAVLink 2 signature check in the order of the C library (mavlink_signature_check).

    pymavlink's own check records a stream's timestamp before it compares the signature, so
    one forged frame could lock out the real sender of that stream; here the signature is
    verified first and only a verified frame moves the stream's timestamp.
    """
    signing = parser.signing
    h = hashlib.sha256()
    h.update(signing.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
    timestamp = tlow + (thigh << 32)
    stream = (msgbuf[-13], src_system, src_component)
    last = signing.stream_timestamps.get(stream)
    if last is not None:
        if timestamp <= last:
            return False                       # replayed or reordered frame
    elif timestamp + 6000 * 1000 < signing.timestamp:
        return False                           # a new stream more than a minute old
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


class Endpoint:
    """One UDP socket and one thread serving one or more vehicles (routed by sysid)."""

    MAX_PEERS = 16
    IDLE_WAIT_S = 0.005

    def __init__(self, bind: tuple[str, int], gcs: tuple[str, int] | None,
                 signing_key: bytes | None) -> None:
        self.bind = (str(bind[0]), int(bind[1]))
        self.gcs = (str(gcs[0]), int(gcs[1])) if gcs is not None else None
        self.signing_key = signing_key
        self.vehicles: dict[int, Served] = {}
        self.lock = threading.RLock()
        self.peers: "OrderedDict[tuple[str, int], float]" = OrderedDict()
        self.sock: socket.socket | None = None
        self.thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._timers: list[tuple[float, int, Callable[[], None]]] = []
        self._timer_ids = itertools.count()
        self.rx_signing = mavlink2.MAVLinkSigning()
        if signing_key is not None:
            self.rx_signing.secret_key = signing_key
            self.rx_signing.timestamp = signing_timestamp()
        self.stats: dict[str, int] = {"datagrams_rx": 0, "bad_frames": 0, "bad_signature": 0,
                                      "ignored_other_sysid": 0, "unknown_messages": 0,
                                      "send_errors": 0}

    # --- lifecycle
    def add(self, vehicle: Served) -> None:
        if vehicle.sysid in self.vehicles:
            raise SimConfigError(f"sysid {vehicle.sysid}: two vehicles with the same sysid on "
                             f"one port")
        self.vehicles[vehicle.sysid] = vehicle
        vehicle.attach(self)

    @property
    def running(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    def open(self) -> None:
        if self.sock is not None:
            return
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(self.bind)
        except OSError as exc:
            sock.close()
            raise SimLinkError(f"cannot bind UDP {self.bind[0]}:{self.bind[1]} for the simulated "
                            f"vehicle: {exc.strerror or exc}") from exc
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        except OSError:
            pass
        sock.setblocking(False)
        self.sock = sock

    def start(self) -> None:
        self.open()
        if self.running:
            return
        self._stop.clear()
        now = time.monotonic()
        for v in self.vehicles.values():
            v.on_start(now)
        self.thread = threading.Thread(target=self._run, name=f"mock-vehicle:{self.address[1]}",
                                       daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self.thread is not None and self.thread is not threading.current_thread():
            self.thread.join(timeout=5.0)
        self.thread = None
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    @property
    def address(self) -> tuple[str, int]:
        if self.sock is None:
            return self.bind
        host, port = self.sock.getsockname()[:2]
        return host, port

    # --- sending
    def destinations(self) -> list[tuple[str, int]]:
        out = list(self.peers.keys())
        if self.gcs is not None and self.gcs not in self.peers:
            out.append(self.gcs)
        return out

    def transmit(self, buf: bytes) -> None:
        sock = self.sock
        if sock is None:
            return
        for dest in self.destinations():
            try:
                sock.sendto(buf, dest)
            except OSError:
                self.stats["send_errors"] += 1

    def schedule(self, delay_s: float, fn: Callable[[], None]) -> None:
        heapq.heappush(self._timers, (time.monotonic() + delay_s, next(self._timer_ids), fn))

    # --- receiving
    def _parse(self, data: bytes) -> list[Any]:
        parser = mavlink2.MAVLink(None, 0, 0)
        parser.robust_parsing = True
        parser.signing = self.rx_signing
        parser.check_signature = types.MethodType(check_signature, parser)
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - any parser failure is a bad datagram
            self.stats["bad_frames"] += 1
            return []
        if parser.buf_len() > 0:
            self.stats["bad_frames"] += 1          # truncated frame at the end
        good = []
        for m in msgs:
            name = m.get_type()
            if name == "BAD_DATA":
                reason = str(getattr(m, "reason", ""))
                if "signature" in reason.lower():
                    self.stats["bad_signature"] += 1
                else:
                    self.stats["bad_frames"] += 1
            elif name == "UNKNOWN" or name.startswith("UNKNOWN"):
                self.stats["unknown_messages"] += 1
            else:
                good.append(m)
        return good

    def _datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        self.stats["datagrams_rx"] += 1
        msgs = self._parse(data)
        if not msgs:
            return
        new_peer = addr not in self.peers
        if new_peer and len(self.peers) >= self.MAX_PEERS:
            self.peers.popitem(last=False)
        self.peers[addr] = time.monotonic()
        self.peers.move_to_end(addr)
        if new_peer:
            # Greet a new ground station with a heartbeat before anything else, so the
            # first thing it hears from each vehicle says which autopilot it is.
            for v in self.vehicles.values():
                v.greet()
        for m in msgs:
            target = getattr(m, "target_system", None)
            if target is None or target == 0:
                targets = list(self.vehicles.values())
            else:
                v = self.vehicles.get(int(target))
                if v is None:
                    self.stats["ignored_other_sysid"] += 1
                    continue
                targets = [v]
            for v in targets:
                v.receive(m, addr)

    def _run(self) -> None:
        sock = self.sock
        assert sock is not None
        while not self._stop.is_set():
            now = time.monotonic()
            with self.lock:
                while self._timers and self._timers[0][0] <= now:
                    _, _, fn = heapq.heappop(self._timers)
                    self._guard(fn)
                for v in list(self.vehicles.values()):
                    self._guard(lambda v=v: v.tick(now))
            wait = self.IDLE_WAIT_S
            if self._timers:
                wait = max(0.0, min(wait, self._timers[0][0] - time.monotonic()))
            try:
                ready, _, _ = select.select([sock], [], [], wait)
            except (OSError, ValueError):
                break                                # socket closed under us
            if not ready:
                continue
            for _ in range(256):
                try:
                    data, addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break                            # e.g. ICMP port unreachable echoes
                with self.lock:
                    self._guard(lambda: self._datagram(data, addr))

    def _guard(self, fn: Callable[[], None]) -> None:
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - a simulated vehicle must not die
            error = "".join(traceback.format_exception(exc))
            for v in self.vehicles.values():
                v.handler_failed(error)
            log.exception("simulated vehicle handler failed")

