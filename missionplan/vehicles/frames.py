"""MAVLink 2 frames packed and parsed with one ``struct`` call, for the link's hot path.

pymavlink parses byte by byte through several Python calls and builds a message object for
every frame (about 10 us a frame), and encodes through a message object too. For the frames a
ground station exchanges most -- unsigned MAVLink 2 frames of messages made of scalar fields
only (the mission protocol, HEARTBEAT, COMMAND_ACK, position telemetry) -- ``vehicles.link``
packs and unpacks them with this codec, the layouts and CRC_EXTRA read from the generated
classes of the pymavlink dialect it is given (this module imports no pymavlink). Anything else
(signed frames, MAVLink 1, messages with arrays or strings, unknown ids, a bad CRC or length)
is left to pymavlink, from the first frame of a datagram the codec does not take, so junk is
judged by one parser only. tests/missionplan/test_link_codec.py checks both directions byte for
byte against pymavlink.
"""

from __future__ import annotations

import binascii
import inspect
import operator
import struct
from typing import Any

__all__ = ["Codec", "Decoded", "crc16"]

Decoded = tuple  # (sysid, compid, msg_name, fields, raw frame bytes, signed)

_STX_V2 = 0xFD
_V2_HEADER = struct.Struct("<BBBBBBBHB")
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def crc16(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX: the reflected CCITT CRC, computed by the C ``crc_hqx`` (the
    unreflected one) over bit-reversed bytes, the result reversed back."""
    c = binascii.crc_hqx(data.translate(_REV8), 0xFFFF)
    return _REV8[c >> 8] | _REV8[c & 0xFF] << 8


class _Layout:
    """One message's wire layout, for messages whose fields are all scalars."""

    __slots__ = ("msgid", "name", "struct", "size", "crc_extra", "fieldnames", "names",
                 "wire_names", "to_fields", "defaults")

    def __init__(self, cls: Any, defaults: dict[str, Any]):
        self.msgid = int(cls.id)
        self.name = str(cls.msgname)
        self.struct = cls.unpacker
        self.size = cls.unpacker.size
        self.crc_extra = int(cls.crc_extra)
        self.fieldnames = tuple(cls.fieldnames)                 # declaration order (to_dict's)
        self.names = frozenset(self.fieldnames)
        self.wire_names = tuple(cls.ordered_fieldnames)          # payload order
        getter = operator.itemgetter(*cls.orders)
        self.to_fields = getter if len(cls.orders) > 1 else (lambda t, _g=getter: (_g(t),))
        self.defaults = defaults                                 # extension fields default to 0


def _scalar_only(cls: Any) -> bool:
    fmt = cls.unpacker.format
    return all(n == 1 for n in cls.lengths) and "s" not in fmt and "c" not in fmt


class Codec:
    """Layouts by id and by name from a pymavlink dialect module, made on first use (a few
    hundred messages, few ever used)."""

    def __init__(self, dialect: Any) -> None:
        self._dialect = dialect
        self._by_id: dict[int, _Layout | None] = {}
        self._by_name: dict[str, _Layout | None] = {}

    def _make(self, cls: Any | None) -> _Layout | None:
        if cls is None or not _scalar_only(cls):
            return None
        encoder = getattr(self._dialect.MAVLink, cls.msgname.lower() + "_encode", None)
        defaults: dict[str, Any] = {}
        if encoder is not None:
            for p in inspect.signature(encoder).parameters.values():
                if p.default is not inspect.Parameter.empty:
                    defaults[p.name] = p.default
        return _Layout(cls, defaults)

    def by_id(self, msgid: int) -> _Layout | None:
        try:
            return self._by_id[msgid]
        except KeyError:
            lay = self._by_id[msgid] = self._make(self._dialect.mavlink_map.get(msgid))
            return lay

    def by_name(self, name: str) -> _Layout | None:
        try:
            return self._by_name[name]
        except KeyError:
            msgid = getattr(self._dialect, "MAVLINK_MSG_ID_" + name, None)
            lay = self._by_name[name] = None if msgid is None else self.by_id(msgid)
            return lay

    def encode(self, lay: _Layout, fields: dict[str, Any], seq: int, sysid: int,
               compid: int) -> tuple[bytes, dict[str, Any]]:
        """(frame bytes, the fields with defaults filled in) as pymavlink's
        ``<msg>_encode(**fields).pack`` gives them on an unsigned MAVLink 2 link. Unknown or
        missing fields raise TypeError, as the encoder's call would."""
        if fields.keys() != lay.names:
            unknown = fields.keys() - lay.names
            missing = lay.names - fields.keys() - lay.defaults.keys()
            if unknown or missing:
                raise TypeError(f"{lay.name}: unknown fields {sorted(unknown)}, missing fields "
                                f"{sorted(missing)}")
            fields = {**lay.defaults, **fields}
        payload = lay.struct.pack(*[fields[n] for n in lay.wire_names])
        cut = payload.rstrip(b"\0") or payload[:1]          # MAVLink 2 drops trailing zeros
        head = _V2_HEADER.pack(_STX_V2, len(cut), 0, 0, seq, sysid, compid,
                               lay.msgid & 0xFFFF, lay.msgid >> 16)
        body = head[1:] + cut
        crc = crc16(body + bytes((lay.crc_extra,)))
        return head[:1] + body + crc.to_bytes(2, "little"), fields

    def decode(self, data: bytes) -> tuple[list[Decoded], int]:
        """The leading frames of a datagram the fast path takes, as (sysid, compid, name,
        fields, raw, signed=False), and the offset where it stopped (``len(data)`` when it took
        them all)."""
        out = []
        i, n = 0, len(data)
        while i < n:
            if n - i < 12 or data[i] != _STX_V2 or data[i + 2] != 0 or data[i + 3] != 0:
                break                      # MAVLink 1, signed, unknown flags or too short
            plen = data[i + 1]
            end = i + 12 + plen
            if end > n:
                break
            lay = self.by_id(data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16)
            if lay is None:
                break
            if crc16(data[i + 1:end - 2] + bytes((lay.crc_extra,))) != \
                    data[end - 2] | data[end - 1] << 8:
                break
            payload = data[i + 10:end - 2]
            if plen < lay.size:
                payload += bytes(lay.size - plen)      # MAVLink 2 trailing zeros restored
            elif plen > lay.size:
                payload = payload[:lay.size]           # a newer dialect's extension fields
            values = lay.to_fields(lay.struct.unpack(payload))
            out.append((data[i + 5], data[i + 6], lay.name, dict(zip(lay.fieldnames, values)),
                        data[i:end], False))
            i = end
        return out, i
