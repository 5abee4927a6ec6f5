"""The MAVLink link on real loopback sockets, against a bare pymavlink peer."""

from __future__ import annotations

import socket
import time

import pytest

from missionplan.errors import InputError, LinkError
from missionplan.vehicles.link import Link, load_signing_key, mavlink

pytestmark = pytest.mark.timeout(60)


class Recorder:
    def __init__(self) -> None:
        self.frames: list[tuple] = []
        self.events: list[tuple] = []

    def frame(self, direction, sysid, raw, msg_name, fields, time_ns):
        self.frames.append((direction, sysid, bytes(raw), msg_name, dict(fields), time_ns))

    def event(self, topic, payload, time_ns=None):
        self.events.append((topic, dict(payload)))


class _Null:
    def write(self, b):
        pass


class Peer:
    """A vehicle made of a UDP socket and pymavlink's MAVLink 2 codec (no mavutil)."""

    def __init__(self, sysid: int, *, key: bytes | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(_Null(), srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 1
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.addr = None

    def heartbeat(self, autopilot: int) -> bytes:
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, autopilot, 0, 0,
                                         mavlink.MAV_STATE_STANDBY).pack(self.mav)

    def recv(self):
        data, self.addr = self.sock.recvfrom(65535)
        return data, self.mav.parse_buffer(data) or []

    def recv_until(self, name: str, tries: int = 20):
        for _ in range(tries):
            data, msgs = self.recv()
            for m in msgs:
                if m.get_type() == name:
                    return data, m
        raise AssertionError(f"no {name} received")

    def send(self, data: bytes, addr=None):
        self.sock.sendto(data, addr or self.addr)

    def close(self):
        self.sock.close()


@pytest.fixture
def peer():
    p = Peer(3)
    yield p
    p.close()


@pytest.mark.parametrize("conn", ["/dev/ttyUSB0", "udp:127.0.0.1:5", "serial:x", "udpout:",
                                  "udpout:127.0.0.1", "udpout:127.0.0.1:abc",
                                  "udpout:127.0.0.1:0", "tcp:127.0.0.1:70000", "udpin::14550"])
def test_bad_connection_strings_are_link_errors_naming_the_string(conn):
    with pytest.raises(LinkError) as e:
        Link.open(conn)
    assert conn in str(e.value) and "\n" not in str(e.value)


def test_tcp_to_a_closed_port_is_a_link_error():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(LinkError, match=f"cannot open tcp:127.0.0.1:{port}"):
        Link.open(f"tcp:127.0.0.1:{port}")


def test_udpout_sends_gcs_heartbeat_and_learns_vehicles_by_sysid(peer):
    rec = Recorder()
    with Link.open(f"udpout:127.0.0.1:{peer.port}", sink=rec) as link:
        assert link.recv(0.0) == []          # sends our HEARTBEAT
        data, hb = peer.recv_until("HEARTBEAT")
        assert data[0] == 0xFD                # MAVLink 2
        assert hb.get_srcSystem() == 255 and hb.get_srcComponent() == 190
        assert hb.type == mavlink.MAV_TYPE_GCS
        peer.send(peer.heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA))
        other = mavlink.MAVLink(_Null(), srcSystem=4, srcComponent=1)
        peer.send(other.heartbeat_encode(2, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3).pack(other))
        assert link.wait_heartbeat(3, 2.0) == "ardupilot"
        assert link.wait_heartbeat(4, 2.0) == "px4"
        # The px4 HEARTBEAT seen while waiting for sysid 3 is handed to the next recv.
        frames = link.recv(0.2)
        assert [(f.sysid, f.msg_name) for f in frames] == [(4, "HEARTBEAT")]
        link.send(3, "MISSION_COUNT", target_system=3, target_component=1, count=2,
                  mission_type=0)
        _, m = peer.recv_until("MISSION_COUNT")
        assert (m.target_system, m.count) == (3, 2)
    tx = [f for f in rec.frames if f[0] == "tx"]
    rx = [f for f in rec.frames if f[0] == "rx"]
    assert [f[3] for f in tx] == ["HEARTBEAT", "MISSION_COUNT"]
    assert tx[1][1] == 3 and tx[1][4]["count"] == 2
    assert {(f[1], f[3]) for f in rx} == {(3, "HEARTBEAT"), (4, "HEARTBEAT")}
    # The raw bytes given to the sink are whole frames that decode to the reported fields.
    decoder = mavlink.MAVLink(_Null())
    for direction, sysid, raw, name, fields, t_ns in rec.frames:
        (m,) = decoder.parse_buffer(raw)
        assert m.get_type() == name and t_ns > 0
        assert {k: v for k, v in m.to_dict().items() if k != "mavpackettype"} == fields


def test_our_heartbeat_keeps_pace_with_a_vehicle_whose_clock_runs_fast(peer, monkeypatch):
    """A vehicle heartbeating 20 times a second (a SITL at speed-up 20: 1 Hz of its clock) is
    answered as often, so PX4 keeps counting us as its ground station (2.5 s of its clock)."""
    import missionplan.vehicles.link as link_mod

    clock = [1000.0]
    monkeypatch.setattr(link_mod.time, "monotonic", lambda: clock[0])
    with Link.open(f"udpout:127.0.0.1:{peer.port}") as link:
        link.recv(0.0)
        peer.recv_until("HEARTBEAT")                  # learns our address
        sent = 0
        for _ in range(40):                            # 2 s of wall time in 50 ms steps
            clock[0] += 0.05
            peer.send(peer.heartbeat(mavlink.MAV_AUTOPILOT_PX4))
            time.sleep(0.005)
            link.recv(0.05)
        peer.sock.settimeout(0.2)
        try:
            while True:
                _, msgs = peer.recv()
                sent += sum(m.get_type() == "HEARTBEAT" for m in msgs)
        except socket.timeout:
            pass
    assert sent >= 20, sent                            # once a second would be 2


def test_no_heartbeat_message_is_exact(peer):
    conn = f"udpout:127.0.0.1:{peer.port}"
    with Link.open(conn) as link:
        t0 = time.monotonic()
        with pytest.raises(LinkError) as e:
            link.wait_heartbeat(3, 0.3)
        assert time.monotonic() - t0 >= 0.3           # the whole timeout (the test's own timeout
                                                      # catches a wait that never ends)
    assert str(e.value) == f"no heartbeat from sysid 3 on {conn} within 0.3 s"


def test_a_ground_station_heartbeat_is_not_a_vehicle(peer):
    with Link.open(f"udpout:127.0.0.1:{peer.port}") as link:
        link.recv(0.0)
        peer.recv_until("HEARTBEAT")
        gcs = peer.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                        0, 0, 0).pack(peer.mav)
        peer.send(gcs)
        with pytest.raises(LinkError):
            link.wait_heartbeat(3, 0.3)


def test_udpin_routes_replies_to_the_address_of_each_sysid():
    a, b = Peer(1), Peer(2)
    try:
        with Link.open("udpin:127.0.0.1:0") as link:
            host, port = link.local_address
            assert port != 0 and link.peer_connection_string() == f"udpout:127.0.0.1:{port}"
            a.send(a.heartbeat(mavlink.MAV_AUTOPILOT_PX4), (host, port))
            b.send(b.heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA), (host, port))
            assert link.wait_heartbeat(1, 2.0) == "px4"
            assert link.wait_heartbeat(2, 2.0) == "ardupilot"
            link.send(2, "MISSION_REQUEST_LIST", target_system=2, target_component=1,
                      mission_type=0)
            link.send(1, "MISSION_CLEAR_ALL", target_system=1, target_component=1,
                      mission_type=0)
            _, m = b.recv_until("MISSION_REQUEST_LIST")
            assert m.target_system == 2
            _, m = a.recv_until("MISSION_CLEAR_ALL")
            assert m.target_system == 1
            # Neither got the other's message.
            for p, wrong in ((a, "MISSION_REQUEST_LIST"), (b, "MISSION_CLEAR_ALL")):
                p.sock.settimeout(0.2)
                try:
                    while True:
                        _, msgs = p.recv()
                        assert all(x.get_type() != wrong for x in msgs)
                except socket.timeout:
                    pass
    finally:
        a.close()
        b.close()


def test_tcp_link_exchanges_frames_and_reports_a_closed_peer():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    try:
        link = Link.open(f"tcp:127.0.0.1:{port}")
        conn, _ = srv.accept()
        conn.settimeout(2.0)
        mav = mavlink.MAVLink(_Null(), srcSystem=5, srcComponent=1)
        hb = mav.heartbeat_encode(2, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 3).pack(mav)
        # Two frames in one TCP segment, the second split across two writes.
        cnt = mav.mission_count_encode(255, 190, 4, 0).pack(mav)
        conn.sendall(hb + cnt[:5])
        time.sleep(0.05)
        conn.sendall(cnt[5:])
        assert link.wait_heartbeat(5, 2.0) == "ardupilot"
        got = []
        deadline = time.monotonic() + 2
        while not got and time.monotonic() < deadline:
            got = [f for f in link.recv(0.2) if f.msg_name == "MISSION_COUNT"]
        assert got and got[0].fields["count"] == 4
        link.send(5, "MISSION_ACK", target_system=5, target_component=1, type=0,
                  mission_type=0)
        data = b""
        msgs = []
        while not any(m.get_type() == "MISSION_ACK" for m in msgs):
            data = conn.recv(4096)
            msgs += mavlink.MAVLink(_Null()).parse_buffer(data) or []
        conn.close()
        with pytest.raises(LinkError, match="closed by the vehicle"):
            for _ in range(50):
                link.recv(0.1)
        link.close()
    finally:
        srv.close()


def test_signing_signs_outgoing_and_rejects_unsigned_and_wrong_key(tmp_path):
    key = bytes(range(32))
    signed_peer, plain_peer, wrong_peer = Peer(3, key=key), Peer(4), Peer(6, key=b"x" * 32)
    rec = Recorder()
    try:
        with Link.open("udpin:127.0.0.1:0", signing_key=key, sink=rec) as link:
            addr = link.local_address
            plain_peer.send(plain_peer.heartbeat(mavlink.MAV_AUTOPILOT_PX4), addr)
            wrong_peer.send(wrong_peer.heartbeat(mavlink.MAV_AUTOPILOT_PX4), addr)
            signed_peer.send(signed_peer.heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA), addr)
            assert link.wait_heartbeat(3, 2.0) == "ardupilot"
            time.sleep(0.1)
            link.recv(0.1)
            assert 4 not in link.heartbeat_fields and 6 not in link.heartbeat_fields
            assert link.stats["rejected"] == 2
            reasons = [p["reason"] for t, p in rec.events if t == "link_rejected"]
            assert len(reasons) == 2 and all("signature" in r.lower() for r in reasons)
            link.send(3, "MISSION_REQUEST_LIST", target_system=3, target_component=1,
                      mission_type=0)
            data, m = signed_peer.recv_until("MISSION_REQUEST_LIST")
            assert data[2] & 0x01                       # MAVLINK_IFLAG_SIGNED
            assert m._signed and signed_peer.mav.signing.badsig_count == 0
    finally:
        for p in (signed_peer, plain_peer, wrong_peer):
            p.close()


def test_signing_key_must_be_32_bytes():
    with pytest.raises(LinkError, match="32 bytes"):
        Link.open("udpin:127.0.0.1:0", signing_key=b"short")


def test_malformed_datagrams_are_rejected_without_losing_the_next_frame(peer):
    rec = Recorder()
    with Link.open("udpin:127.0.0.1:0", sink=rec) as link:
        addr = link.local_address
        hb = peer.heartbeat(mavlink.MAV_AUTOPILOT_PX4)
        bad_crc = bytearray(hb)
        bad_crc[-1] ^= 0xFF
        # A frame header that promises 255 bytes, alone in its datagram.
        truncated = bytes([0xFD, 255, 0, 0, 0, 3, 1, 0, 0, 0]) + b"\x00" * 10
        for junk in (b"", b"\x00", b"hello world", bytes(bad_crc), truncated, b"\xfe\x05",
                     bytes(range(256))):
            peer.send(junk, addr)
        peer.send(hb, addr)
        assert link.wait_heartbeat(3, 2.0) == "px4"
        assert link.stats["rejected"] >= 5
        assert all(f[3] == "HEARTBEAT" for f in rec.frames if f[0] == "rx")


def test_load_signing_key_raw_and_passphrase_as_mavproxy(tmp_path):
    from MAVProxy.modules.mavproxy_signing import SigningModule

    raw = bytes(range(100, 132))
    (tmp_path / "raw.key").write_bytes(raw)
    assert load_signing_key(tmp_path / "raw.key") == raw
    (tmp_path / "pass.txt").write_text("correct horse battery staple\n")
    assert load_signing_key(tmp_path / "pass.txt") == \
        SigningModule.passphrase_to_key(None, "correct horse battery staple")
    (tmp_path / "crlf.txt").write_bytes(b"abc\r\n")
    assert load_signing_key(tmp_path / "crlf.txt") == SigningModule.passphrase_to_key(None, "abc")


@pytest.mark.parametrize("content, words", [
    (b"", "empty"), (b"\n", "empty"), (b"two\nlines\n", "one line"),
    ("pässword".encode(), "neither"),
])
def test_load_signing_key_refuses_unusable_files(tmp_path, content, words):
    p = tmp_path / "k"
    p.write_bytes(content)
    with pytest.raises(InputError) as e:
        load_signing_key(p)
    assert words in str(e.value) and str(p) in str(e.value)


def test_load_signing_key_missing_file(tmp_path):
    with pytest.raises(InputError, match="cannot read signing key"):
        load_signing_key(tmp_path / "nope")


def test_send_after_close_and_unknown_message_are_link_errors(peer):
    link = Link.open(f"udpout:127.0.0.1:{peer.port}")
    with pytest.raises(LinkError, match="unknown MAVLink message NOT_A_MESSAGE"):
        link.send(3, "NOT_A_MESSAGE")
    link.close()
    with pytest.raises(LinkError, match="closed"):
        link.send(3, "MISSION_REQUEST_LIST", target_system=3, target_component=1)
    with pytest.raises(LinkError, match="closed"):
        link.recv(0.0)


def test_udpout_accepts_frames_only_from_the_address_it_sends_to(peer):
    stranger = Peer(3)
    try:
        with Link.open(f"udpout:127.0.0.1:{peer.port}") as link:
            link.recv(0.0)
            peer.recv_until("HEARTBEAT")
            addr = peer.addr
            stranger.send(stranger.heartbeat(mavlink.MAV_AUTOPILOT_PX4), addr)
            with pytest.raises(LinkError):
                link.wait_heartbeat(3, 0.3)
            assert link.stats["rejected"] == 1
            peer.send(peer.heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA))
            assert link.wait_heartbeat(3, 2.0) == "ardupilot"
    finally:
        stranger.close()


def test_udpin_forged_sysid_cannot_take_the_route_away_from_the_vehicle():
    vehicle, forger = Peer(1), Peer(1)
    try:
        with Link.open("udpin:127.0.0.1:0") as link:
            addr = link.local_address
            vehicle.send(vehicle.heartbeat(mavlink.MAV_AUTOPILOT_PX4), addr)
            assert link.wait_heartbeat(1, 2.0) == "px4"
            forger.send(forger.heartbeat(mavlink.MAV_AUTOPILOT_PX4), addr)
            time.sleep(0.05)
            link.recv(0.1)
            link.send(1, "MISSION_REQUEST_LIST", target_system=1, target_component=1,
                      mission_type=0)
            _, m = vehicle.recv_until("MISSION_REQUEST_LIST")
            assert m.target_system == 1
    finally:
        vehicle.close()
        forger.close()


def test_a_labelled_link_reports_to_the_sink_its_run_gives_it():
    from missionplan.vehicles.link import LinkPool
    from missionplan.types import NullSink

    class RunRecord(NullSink):
        """A run's sink: a labelled link gets the sink ``for_link`` gives (here: one per label)."""

        def __init__(self):
            self.frames, self.events, self.of_link = [], [], {}

        def frame(self, *a):
            self.frames.append(a)

        def event(self, topic, payload, time_ns=None):
            self.events.append((topic, payload))

        def for_link(self, label):
            return self.of_link.setdefault(label, RunRecord())

    null = NullSink()
    assert null.for_link("north") is null            # a run without a record: nothing, on every link
    record = RunRecord()
    with LinkPool(sink=record) as pool:
        pool.label("udpin:127.0.0.1:0", "south")
        a = pool.get("udpin:127.0.0.1:0")
        b = pool.get("udpout:127.0.0.1:9")
        assert a.label == "south" and a.sink is record.of_link["south"]
        assert b.label is None and b.sink is record
        other = RunRecord()
        pool.set_sink(other)
        assert a.sink is other.of_link["south"] and b.sink is other
        pool.label("udpout:127.0.0.1:9", "east")          # a link already open takes its label
        assert b.label == "east" and b.sink is other.of_link["east"]
