"""Serial ports for the link: the connection-string forms and a pyserial port with the socket
methods ``link.Link`` uses (``vehicles/link.py`` opens it through pymavlink's ``mavserial``).

Forms (MAVProxy's and pymavlink's): ``/dev/ttyUSB0``, ``/dev/ttyUSB0,57600`` and
``serial:/dev/ttyUSB0:57600`` (the device may itself hold ':' as ``/dev/serial/by-path/``
names do; a trailing ``:BAUD`` is the baud rate). 57600 baud unless given: the serial rate of
SiK and RFD900 telemetry radios and ArduPilot's telemetry ports.
"""

from __future__ import annotations

import errno
import os
import select
import stat
from typing import Any

from ..errors import LinkError

__all__ = ["SERIAL_BAUD_DEFAULT", "SerialPort", "parse_serial", "serial_device_problem"]

SERIAL_BAUD_DEFAULT = 57600


def parse_serial(conn: str) -> tuple[str, str, int] | None:
    """("serial", device, baud) for the serial forms, None for anything else."""
    text = str(conn)
    if text.startswith("serial:"):
        device, baud_text = text[len("serial:"):], ""
        head, sep, tail = device.rpartition(":")
        if sep and tail.isdigit():
            device, baud_text = head, tail
    elif text.startswith("/"):
        device, baud_text = text, ""
        head, sep, tail = text.rpartition(",")
        if sep and not os.path.exists(text):
            device, baud_text = head, tail
    else:
        return None
    if not device:
        raise LinkError(f"bad connection string '{conn}': no serial device (e.g. serial:/dev/ttyUSB0:57600)")
    baud = SERIAL_BAUD_DEFAULT
    if baud_text:
        if not baud_text.isdigit() or not 50 <= int(baud_text) <= 12_000_000:
            raise LinkError(f"bad connection string '{conn}': baud rate '{baud_text}' is not a whole "
                            "number in 50..12000000 (e.g. 57600)")
        baud = int(baud_text)
    return "serial", device, baud


def serial_device_problem(device: str) -> str | None:
    """Why ``device`` cannot be a serial port (missing, a folder, a regular file), else None."""
    try:
        st = os.stat(device)
    except FileNotFoundError:
        return (f"no such serial device {device} (is the radio or autopilot plugged in? "
                "ls /dev/serial/by-id/)")
    except OSError as exc:
        return f"cannot use {device}: {exc.strerror or exc}"
    if not stat.S_ISCHR(st.st_mode):
        return f"{device} is not a serial device (not a character device)"
    return None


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
