"""Serial ports for the link: a pyserial port with the socket methods ``link.Link`` uses
(``vehicles/link.py`` opens it through pymavlink's ``mavserial``).

The connection-string forms of a serial port (``/dev/ttyUSB0``, ``/dev/ttyUSB0,57600``,
``serial:/dev/ttyUSB0:57600``) are read with the other connection strings, by
``run.parse_connection`` (``run.parse_serial``, ``run.serial_device_problem``).
"""

from __future__ import annotations

import errno
import os
import select
from typing import Any

__all__ = ["SerialPort"]


class SerialPort:
    """A serial port opened by pymavlink (a pyserial ``Serial``) with the socket methods the
    link uses: ``recv`` reads what is there (BlockingIOError when nothing is, b"" when the port
    is hung up), ``sendall`` writes every byte (pyserial waits while the port's buffer is full)."""

    def __init__(self, port: Any, device: str, baud: int):
        self._port = port
        self._fd = port.fileno()
        os.set_blocking(self._fd, False)
        self.device, self.baud = device, baud

    def fileno(self) -> int:
        return self._fd

    def recv(self, n: int) -> bytes:
        data = os.read(self._fd, n)
        if not data:
            # A raw tty reads 0 bytes when it has none (VMIN = 0); only a hung-up port (an
            # unplugged device) is closed: b"" then, as from a closed socket.
            poll = select.poll()
            poll.register(self._fd, select.POLLIN)
            if not any(ev & (select.POLLHUP | select.POLLERR | select.POLLNVAL)
                       for _, ev in poll.poll(0)):
                raise BlockingIOError(errno.EAGAIN, "no data")
        return data

    def sendall(self, buf: bytes) -> None:
        self._port.write(buf)

    def getsockname(self) -> tuple[str, int]:
        return self.device, self.baud

    def close(self) -> None:
        self._port.close()
