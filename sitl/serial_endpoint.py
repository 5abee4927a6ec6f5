"""A serial endpoint for the simulated vehicles: a pseudo-terminal pair in place of a telemetry
radio (SiK, RFD900) or an autopilot's USB port.

::

    ep = PtyEndpoint()
    ep.add(MockVehicle(1))               # any number of vehicles, routed by sysid
    ep.start()
    ep.path                              # "/dev/pts/7": what the ground station opens
    ...                                  # missionplan upload plan.json --connect /dev/pts/7
    ep.stop()

``os.openpty()`` gives two file descriptors: the vehicles read and write the master side, a
ground station opens the slave side by its path, as it would ``/dev/ttyUSB0`` (pyserial, and
so pymavlink's ``mavserial``, open it like any serial port; the baud rate is ignored). The slave
is put in raw mode (no echo, no line editing, no CR/LF translation) and kept open here, so the
line stays up while no ground station has it open, as a radio does.

A serial line is a byte stream, not datagrams: one parser keeps a partial frame across reads,
and everything the vehicles send goes down the one line (no peers by address). Routing by
``target_system``, signing, the greeting heartbeat, timers and the vehicles' ticks are the UDP
endpoint's (``sitl.endpoint``). When nobody reads the line and its buffer is full, what the
vehicles send is dropped (``stats['send_errors']``), as a radio drops what it cannot send.
"""

from __future__ import annotations

import heapq
import os
import select
import threading
import time
import tty
import types
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .endpoint import Endpoint, check_signature
from .errors import SimLinkError

__all__ = ["PtyEndpoint"]

_PEER = ("pty", 0)          # the one ground station at the other end of the line


class PtyEndpoint(Endpoint):
    """The simulated vehicles on a pseudo-terminal (a serial line). See the module doc."""

    READ_MAX = 4096

    def __init__(self, signing_key: bytes | None = None) -> None:
        super().__init__(("127.0.0.1", 0), None, signing_key)
        self.master_fd: int | None = None
        self._slave_fd: int | None = None
        self.path: str | None = None
        self._parser: Any = None

    def open(self) -> None:
        if self.master_fd is not None:
            return
        try:
            master, slave = os.openpty()
        except OSError as exc:
            raise SimLinkError(f"cannot open a pseudo-terminal for the simulated vehicle: "
                               f"{exc.strerror or exc}") from exc
        tty.setraw(slave)                      # bytes as they are: no echo, no line discipline
        os.set_blocking(master, False)
        self.master_fd, self._slave_fd, self.path = master, slave, os.ttyname(slave)
        parser = mavlink2.MAVLink(None, 0, 0)
        parser.robust_parsing = True
        parser.signing = self.rx_signing
        parser.check_signature = types.MethodType(check_signature, parser)
        self._parser = parser

    def stop(self) -> None:
        self._stop.set()
        if self.thread is not None and self.thread is not threading.current_thread():
            self.thread.join(timeout=5.0)
        self.thread = None
        for fd in (self.master_fd, self._slave_fd):
            if fd is not None:
                os.close(fd)
        self.master_fd = self._slave_fd = None

    @property
    def address(self) -> tuple[str, int]:
        """(the slave's path, 0): what a ground station opens."""
        return (self.path or "pty", 0)

    @property
    def connection_string(self) -> str:
        """How a ground station reaches the vehicles: the slave's path (e.g. ``/dev/pts/7``)."""
        if self.path is None:
            raise SimLinkError("the pseudo-terminal is not open yet (call start())")
        return self.path

    # --- sending
    def transmit(self, buf: bytes) -> None:
        fd = self.master_fd
        if fd is None:
            return
        view = memoryview(buf)
        while view:
            try:
                n = os.write(fd, view)
            except OSError:                    # full (nobody reads) or closed: dropped
                self.stats["send_errors"] += 1
                return
            view = view[n:]

    # --- receiving
    def _parse(self, data: bytes) -> list[Any]:
        """The whole frames completed by ``data`` (a partial one waits for the next read)."""
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - any parser failure is bad data
            self.stats["bad_frames"] += 1
            return []
        good = []
        for m in msgs:
            name = m.get_type()
            if name == "BAD_DATA":
                if "signature" in str(getattr(m, "reason", "")).lower():
                    self.stats["bad_signature"] += 1
                else:
                    self.stats["bad_frames"] += 1
            elif name.startswith("UNKNOWN"):
                self.stats["unknown_messages"] += 1
            else:
                good.append(m)
        return good

    def _run(self) -> None:
        fd = self.master_fd
        assert fd is not None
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
                ready, _, _ = select.select([fd], [], [], wait)
            except (OSError, ValueError):
                break                                # closed under us
            if not ready:
                continue
            for _ in range(64):
                try:
                    data = os.read(fd, self.READ_MAX)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                if not data:
                    break
                with self.lock:
                    self._guard(lambda: self._datagram(data, _PEER))
