"""A tiny independent ground station for driving the simulated vehicles in tests.

It is written here, on a raw UDP socket with pymavlink's generated dialect, on purpose: it
shares no code with missionplan's own uploader.
"""

from __future__ import annotations

import math
import socket
import time
from typing import Any, Callable, Iterable

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from missionplan.types import MissionItem

M = mavlink2


def signing_timestamp() -> int:
    return int((time.time() - 1420070400) * 100_000)


class TinyGCS:
    """A raw-socket ground station: send messages, wait for replies, run simple transfers."""

    def __init__(self, vehicle_addr: tuple[str, int] | None = None, *, sysid: int = 255,
                 compid: int = 190, signing_key: bytes | None = None,
                 bind: tuple[str, int] = ("127.0.0.1", 0), sign: bool = True) -> None:
        self.addr = vehicle_addr
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.sock.settimeout(0.02)
        self.mav = M.MAVLink(None, sysid, compid)
        self.rx_signing = M.MAVLinkSigning()
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = sign
            self.mav.signing.timestamp = signing_timestamp()
            self.rx_signing.secret_key = signing_key
            self.rx_signing.timestamp = signing_timestamp()
        self.received: list[Any] = []
        self._pending: list[Any] = []
        self.sender: tuple[str, int] | None = None

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def close(self) -> None:
        self.sock.close()

    # --- sending
    def send(self, msg: Any) -> bytes:
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        self.send_raw(buf)
        return buf

    def send_raw(self, data: bytes) -> None:
        dest = self.addr if self.addr is not None else self.sender
        assert dest is not None, "no vehicle address yet"
        self.sock.sendto(data, dest)

    # --- receiving
    def _pump(self) -> None:
        try:
            data, addr = self.sock.recvfrom(65535)
        except (socket.timeout, BlockingIOError):
            return
        self.sender = addr
        parser = M.MAVLink(None, 0, 0)
        parser.robust_parsing = True
        parser.signing = self.rx_signing
        for m in parser.parse_buffer(data) or []:
            if m.get_type() != "BAD_DATA":
                self.received.append(m)
                self._pending.append(m)

    def wait(self, types: str | Iterable[str], timeout_s: float = 2.0,
             cond: Callable[[Any], bool] | None = None) -> Any | None:
        """First message (received from now on, or pending) of these types matching cond."""
        types = {types} if isinstance(types, str) else set(types)
        deadline = time.monotonic() + timeout_s
        while True:
            for i, m in enumerate(self._pending):
                if m.get_type() in types and (cond is None or cond(m)):
                    del self._pending[i]
                    return m
            if time.monotonic() >= deadline:
                return None
            self._pump()

    def drain(self, duration_s: float = 0.1) -> list[Any]:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self._pump()
        out, self._pending = self._pending, []
        return out

    def flush(self) -> None:
        self.drain(0.05)

    # --- transfers
    def item_msg(self, it: MissionItem, target: int, seq: int | None = None, legacy: bool = False):
        s = it.seq if seq is None else seq
        if legacy:
            return self.mav.mission_item_encode(target, 1, s, it.frame, it.command, it.current,
                                                it.autocontinue, it.param1, it.param2, it.param3,
                                                it.param4, it.x * 1e-7, it.y * 1e-7, it.z, 0)
        return self.mav.mission_item_int_encode(target, 1, s, it.frame, it.command, it.current,
                                                it.autocontinue, it.param1, it.param2, it.param3,
                                                it.param4, it.x, it.y, it.z, it.mission_type)

    def upload(self, items: list[MissionItem], target: int = 1, timeout_s: float = 5.0,
               retries: int = 5, on_request: Callable[[Any], bool] | None = None,
               mission_type: int = 0) -> dict:
        """Upload and return {'ack': type or None, 'requests': [(type, seq)], 'acks': [...]}."""
        self.flush()
        self.send(self.mav.mission_count_encode(target, 1, len(items), mission_type))
        requests: list[tuple[str, int]] = []
        acks: list[int] = []
        deadline = time.monotonic() + timeout_s
        resend_at = time.monotonic() + 1.5
        tries = 0
        last_sent: Any = None
        while time.monotonic() < deadline:
            m = self.wait({"MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"}, 0.1,
                          cond=lambda m: m.get_srcSystem() == target)
            if m is None:
                if time.monotonic() > resend_at and tries < retries:
                    tries += 1
                    resend_at = time.monotonic() + 1.5
                    if last_sent is None:
                        self.send(self.mav.mission_count_encode(target, 1, len(items), mission_type))
                    else:
                        self.send(last_sent)
                continue
            if m.get_type() == "MISSION_ACK":
                acks.append(m.type)
                if m.type == M.MAV_MISSION_INVALID_SEQUENCE:
                    continue
                return {"ack": m.type, "requests": requests, "acks": acks}
            requests.append((m.get_type(), m.seq))
            if on_request is not None and on_request(m) is False:
                continue
            if 0 <= m.seq < len(items):
                last_sent = self.item_msg(items[m.seq], target)
                self.send(last_sent)
                resend_at = time.monotonic() + 1.5
        return {"ack": None, "requests": requests, "acks": acks}

    def download(self, target: int = 1, use_int: bool = True, timeout_s: float = 5.0,
                 mission_type: int = 0) -> list[Any] | None:
        self.flush()
        self.send(self.mav.mission_request_list_encode(target, 1, mission_type))
        cnt = self.wait("MISSION_COUNT", 2.0, cond=lambda m: m.get_srcSystem() == target)
        if cnt is None:
            return None
        out = []
        want = "MISSION_ITEM_INT" if use_int else "MISSION_ITEM"
        for seq in range(cnt.count):
            got = None
            for _ in range(5):
                if use_int:
                    self.send(self.mav.mission_request_int_encode(target, 1, seq, mission_type))
                else:
                    self.send(self.mav.mission_request_encode(target, 1, seq, mission_type))
                got = self.wait(want, 0.5, cond=lambda m: m.seq == seq
                                and m.get_srcSystem() == target)
                if got is not None:
                    break
            if got is None:
                return None
            out.append(got)
        self.send(self.mav.mission_ack_encode(target, 1, M.MAV_MISSION_ACCEPTED, mission_type))
        return out

    def clear(self, target: int = 1, mission_type: int = 0) -> int | None:
        self.flush()
        self.send(self.mav.mission_clear_all_encode(target, 1, mission_type))
        ack = self.wait("MISSION_ACK", 2.0, cond=lambda m: m.get_srcSystem() == target)
        return None if ack is None else ack.type

    def command(self, target: int, command: int, *params: float, timeout_s: float = 2.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.flush()
        self.send(self.mav.command_long_encode(target, 1, command, 0, *p))
        return self.wait("COMMAND_ACK", timeout_s,
                         cond=lambda m: m.command == command and m.get_srcSystem() == target)


def wp(seq: int, lat_deg: float, lon_deg: float, alt_m: float, *, command: int = 16,
       frame: int = 3, p1: float = 0.0, p2: float = 0.0, p3: float = 0.0, p4: float = 0.0,
       autocontinue: int = 1) -> MissionItem:
    return MissionItem(seq=seq, frame=frame, command=command, current=0,
                       autocontinue=autocontinue, param1=p1, param2=p2, param3=p3, param4=p4,
                       x=round(lat_deg * 1e7), y=round(lon_deg * 1e7), z=alt_m)


def do(seq: int, command: int, *, frame: int = 2, p1: float = 0.0, p2: float = 0.0,
       p3: float = 0.0, p4: float = 0.0, x: int = 0, y: int = 0, z: float = 0.0) -> MissionItem:
    return MissionItem(seq=seq, frame=frame, command=command, current=0, autocontinue=1,
                       param1=p1, param2=p2, param3=p3, param4=p4, x=x, y=y, z=z)


HOME = (33.6405, -117.8443)


def deployment_mission(autopilot: str, yaw_deg: float = 120.0, pitch_deg: float = -45.0,
                       alt_m: float = 20.0, north_m: float = 30.0, east_m: float = 40.0
                       ) -> list[MissionItem]:
    """takeoff -> waypoint at the pose -> yaw (+gimbal) -> loiter at the pose, per profile."""
    lat = HOME[0] + north_m / 111_320.0
    lon = HOME[1] + east_m / (111_320.0 * math.cos(math.radians(HOME[0])))
    if autopilot == "ardupilot":
        items = [wp(0, *HOME, 0.0),                                  # home placeholder
                 wp(1, *HOME, alt_m, command=22),                    # takeoff
                 wp(2, lat, lon, alt_m),                             # arrive
                 do(3, 115, p1=yaw_deg, p2=0, p3=0, p4=0),            # CONDITION_YAW
                 do(4, 1000, p1=pitch_deg),                          # gimbal pitch
                 wp(5, lat, lon, alt_m, command=17)]                 # loiter at the pose
    else:
        items = [wp(0, *HOME, alt_m, command=22, p4=yaw_deg),
                 wp(1, lat, lon, alt_m, p4=yaw_deg),
                 do(2, 1001, p1=-2, p2=-2, p3=-1, p4=-1),            # gimbal control to itself
                 do(3, 1000, p1=pitch_deg),
                 wp(4, lat, lon, alt_m, command=17, p4=yaw_deg)]
    return items


@pytest.fixture
def gcs_factory():
    made: list[TinyGCS] = []

    def make(vehicle_addr=None, **kw) -> TinyGCS:
        g = TinyGCS(vehicle_addr, **kw)
        made.append(g)
        return g

    yield make
    for g in made:
        g.close()


@pytest.fixture
def helpers():
    class H:
        pass
    H.TinyGCS = TinyGCS
    H.wp = staticmethod(wp)
    H.do = staticmethod(do)
    H.deployment_mission = staticmethod(deployment_mission)
    H.HOME = HOME
    return H
