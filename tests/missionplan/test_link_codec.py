"""The codec of the link's hot path (vehicles.frames), byte for byte against pymavlink."""

from __future__ import annotations

import math
import random
import socket
import time

import pytest
from hypothesis import given, settings, strategies as st

from missionplan.vehicles.frames import Codec
from missionplan.vehicles.link import Link, mavlink

pytestmark = pytest.mark.timeout(120)


class _Null:
    def write(self, b):
        pass


def _scalar(cls) -> bool:
    fmt = cls.unpacker.format
    return all(n == 1 for n in cls.lengths) and "s" not in fmt and "c" not in fmt


SCALAR = sorted((c for c in mavlink.mavlink_map.values() if _scalar(c)), key=lambda c: c.id)
WITH_ARRAYS = sorted((c for c in mavlink.mavlink_map.values() if not _scalar(c)), key=lambda c: c.id)

_INTS = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "h": (-32768, 32767),
         "I": (0, 2**32 - 1), "i": (-2**31, 2**31 - 1), "Q": (0, 2**64 - 1), "q": (-2**63, 2**63 - 1)}


def _value(code: str):
    zero = st.just(0.0 if code in "fd" else 0)      # zeros often: MAVLink 2 cuts trailing zeros
    if code == "f":
        return st.one_of(zero, st.floats(width=32))
    if code == "d":
        return st.one_of(zero, st.floats())
    lo, hi = _INTS[code]
    return st.one_of(zero, st.integers(lo, hi))


@st.composite
def messages(draw):
    cls = draw(st.sampled_from(SCALAR))
    codes = cls.unpacker.format.lstrip("<")
    by_wire = dict(zip(cls.ordered_fieldnames, codes))
    fields = {n: draw(_value(by_wire[n])) for n in cls.fieldnames}
    return cls, fields


def _same(a, b) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


_CODEC = Codec(mavlink)


def _codec():
    return _CODEC


@settings(max_examples=400, deadline=None, derandomize=True)
@given(messages(), st.integers(0, 255), st.integers(1, 255), st.integers(0, 255))
def test_packing_matches_pymavlink_byte_for_byte(msg, seq, sysid, compid):
    cls, fields = msg
    mav = mavlink.MAVLink(_Null(), srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    theirs = getattr(mav, cls.msgname.lower() + "_encode")(**fields).pack(mav)
    codec = _codec()
    ours, _ = codec.encode(codec.by_name(cls.msgname), dict(fields), seq, sysid, compid)
    assert ours == theirs


@settings(max_examples=400, deadline=None, derandomize=True)
@given(messages(), st.integers(1, 255), st.integers(0, 255))
def test_parsing_matches_pymavlink_field_for_field(msg, sysid, compid):
    cls, fields = msg
    mav = mavlink.MAVLink(_Null(), srcSystem=sysid, srcComponent=compid)
    frame = getattr(mav, cls.msgname.lower() + "_encode")(**fields).pack(mav)
    parser = mavlink.MAVLink(_Null())
    (theirs,) = parser.parse_buffer(frame)
    expected = theirs.to_dict()
    expected.pop("mavpackettype")
    decoded, stop = _codec().decode(frame * 2)
    assert stop == 2 * len(frame) and len(decoded) == 2
    got_sysid, got_compid, name, got, raw, signed = decoded[0]
    assert (got_sysid, got_compid, name, raw, signed) == (sysid, compid, cls.msgname, frame, False)
    assert list(got) == list(expected)
    assert all(_same(got[k], expected[k]) for k in expected), (got, expected)


def test_missing_extension_fields_take_the_encoders_defaults_and_bad_fields_are_refused():
    codec = _codec()
    lay = codec.by_name("MISSION_COUNT")
    mav = mavlink.MAVLink(_Null(), srcSystem=255, srcComponent=190)
    theirs = mav.mission_count_encode(1, 1, 7).pack(mav)
    ours, filled = codec.encode(lay, {"target_system": 1, "target_component": 1, "count": 7}, 0, 255, 190)
    assert ours == theirs and filled["mission_type"] == 0
    with pytest.raises(TypeError, match="missing fields \\['count'\\]"):
        codec.encode(lay, {"target_system": 1, "target_component": 1}, 0, 255, 190)
    with pytest.raises(TypeError, match="unknown fields \\['bogus'\\]"):
        codec.encode(lay, {"target_system": 1, "target_component": 1, "count": 7, "bogus": 1}, 0, 255, 190)


def test_messages_with_arrays_and_unknown_ids_are_left_to_pymavlink():
    codec = _codec()
    assert codec.by_name("STATUSTEXT") is None and codec.by_name("PARAM_VALUE") is None
    assert codec.by_name("NO_SUCH_MESSAGE") is None and codec.by_id(2**24 - 1) is None
    assert all(codec.by_id(c.id) is None for c in WITH_ARRAYS)


def _datagram(rng: random.Random, mav, signer) -> bytes:
    """A few frames in one datagram: plain, signed, with arrays, MAVLink 1, cut, flipped, junk."""
    parts = []
    for _ in range(rng.randint(1, 4)):
        k = rng.randrange(8)
        if k <= 2:
            f = mav.mission_request_int_encode(255, 190, rng.randint(0, 60), 0).pack(mav)
        elif k == 3:
            f = mav.statustext_encode(6, b"PreArm: Need Position Estimate").pack(mav)
        elif k == 4:
            f = signer.heartbeat_encode(2, 3, 0, 0, 3).pack(signer)
        elif k == 5:
            f = mav.mission_item_int_encode(255, 190, 3, 3, 16, 0, 1, 0, 0, 0, 0, 473977000, 85455000,
                                            30.0, 0).pack(mav, force_mavlink1=rng.random() < 0.5)
        elif k == 6:
            f = bytearray(mav.mission_ack_encode(255, 190, 0, 0).pack(mav))
            f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
            f = bytes(f)
        else:
            f = rng.randbytes(rng.randint(1, 40))
        if rng.random() < 0.15:
            f = f[:rng.randint(1, len(f))]
        parts.append(f)
    return b"".join(parts)


def _view(frames):
    return [(f.sysid, f.compid, f.msg_name, {k: repr(v) for k, v in f.fields.items()}, f.raw, f.signed)
            for f in frames]


def test_a_link_parsing_for_itself_sees_what_pymavlink_alone_sees():
    """Two udpin links get the same 300 datagrams; one leaves every frame to pymavlink. Both hand
    back the same frames and reject the same number of frames."""
    rng = random.Random(23)
    fast = Link.open("udpin:127.0.0.1:0")
    slow = Link.open("udpin:127.0.0.1:0")
    slow._fast_rx = False
    mav = mavlink.MAVLink(_Null(), srcSystem=7, srcComponent=1)
    signer = mavlink.MAVLink(_Null(), srcSystem=7, srcComponent=1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0
    try:
        for i in range(300):
            d = _datagram(rng, mav, signer)
            sent += len(d)
            for link in (fast, slow):
                sock.sendto(d, link.local_address)
            got = {}
            for name, link in (("fast", fast), ("slow", slow)):
                frames, deadline = [], time.monotonic() + 5
                while link.stats["rx_bytes"] < sent and time.monotonic() < deadline:
                    frames += link.recv(0.05)
                got[name] = _view(frames)
            assert got["fast"] == got["slow"], f"datagram {i}: {d.hex()}"
            assert fast.stats["rejected"] == slow.stats["rejected"], f"datagram {i}: {d.hex()}"
        assert fast.stats["rx"] > 100 and fast.stats["rejected"] > 50
    finally:
        sock.close()
        fast.close()
        slow.close()

