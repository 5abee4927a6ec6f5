"""One conformance suite, two vehicles per autopilot: our simulated vehicle and the real SITL.

Every behaviour in this folder is a *scenario*: a function ``scenario(link, vehicle)`` that
drives a vehicle through :class:`Link` (pymavlink only; none of missionplan's ground code)
and asserts what it sees. The ``run_on`` fixture runs one scenario against the target of the
test's parameter:

- ``sim``: ``sitl.mock_vehicle.MockVehicle`` (ArduPilot profile) in this process, on loopback;
  always runs.
- ``ardupilot``: a real ArduCopter SITL (``$MISSIONPLAN_ARDUPILOT_BIN``, which ``.ci/run``
  sets to ``../shared/ardupilot/build/sitl/bin/arducopter`` when it exists) launched through
  ``sitl.bridge``. SITL binds every address, so the scenario and SITL run together in a forked
  child process inside a fresh network namespace that has only loopback (:func:`in_fresh_netns`).
  Skipped, saying why, without the binary or where no namespace can be made (needs root).

PX4 (``test_conformance_px4.py``) has its own pair, ``run_on_px4``: ``sim`` (``MockVehicle``, PX4
profile) and ``px4`` (PX4 SIH, ``$MISSIONPLAN_PX4_BIN``, one instance at ``PX4_SITL_SPEEDUP``), in
a namespace the same way. PX4 keeps a lock per instance number in ``/tmp``, shared by every
namespace on the machine, so the PX4 scenarios of parallel test workers take turns
(:func:`px4_machine_lock`).

Timeouts are in *vehicle* seconds (``vehicle.wall_s(...)`` converts with the speed-up), so the
same scenario holds at any speed-up. PX4 SIH runs in lock-step and only *up to* its speed factor
on a busy machine, so its scenarios wait on the vehicle's own clock (``Link.pump_vehicle_s``).
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import math
import os
import pickle
import select
import signal
import socket
import struct
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

M = mavutil.mavlink

TARGETS = ("sim", "ardupilot")
PX4_TARGETS = ("sim", "px4")
HOME = (33.6405, -117.8443, 12.5)            # lat, lon, alt AMSL (m)
SITL_SPEEDUP = 10.0
SIM_SPEEDUP = 20.0
PX4_SITL_SPEEDUP = 5.0
PX4_LOCK_PATH = "/tmp/missionplan-px4-sitl.lock"

# ----------------------------------------------------------------------------- network namespace

_CLONE_NEWNET = 0x40000000
_SIOCGIFFLAGS, _SIOCSIFFLAGS, _IFF_UP = 0x8913, 0x8914, 0x1


class NetnsError(RuntimeError):
    pass


def _enter_fresh_netns() -> None:
    """unshare(CLONE_NEWNET) for this process and bring its loopback up."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.unshare(_CLONE_NEWNET) != 0:
        e = ctypes.get_errno()
        raise NetnsError(f"unshare(CLONE_NEWNET) failed: {os.strerror(e)} "
                         f"({errno.errorcode.get(e, e)}); a private network namespace needs root")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        ifr = struct.pack("16sh", b"lo", 0)
        flags = struct.unpack("16sh", fcntl.ioctl(s, _SIOCGIFFLAGS, ifr)[:18])[1]
        fcntl.ioctl(s, _SIOCSIFFLAGS, struct.pack("16sh", b"lo", flags | _IFF_UP))


class ChildFailed(AssertionError):
    """The scenario failed inside the namespace; the message carries its traceback."""


def in_fresh_netns(fn: Callable[..., Any], *args: Any, timeout_s: float = 240.0,
                   **kwargs: Any) -> Any:
    """Run ``fn(*args, **kwargs)`` in a forked child inside a new loopback-only network
    namespace and return its (picklable) result. An exception in the child is raised here as
    :class:`ChildFailed` (an AssertionError) with the child's traceback; a child that overruns
    ``timeout_s`` gets SIGTERM (its ``finally`` blocks stop what it started), then SIGKILL.
    Subprocesses the child starts (SITL, a CLI command) share its namespace."""
    rfd, wfd = os.pipe()
    pid = os.fork()
    if pid == 0:                                          # child
        code = 0
        try:
            os.close(rfd)
            signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(SystemExit(3)))
            _enter_fresh_netns()
            out = ("ok", fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - reported to the parent
            out = ("err", f"{type(exc).__name__}: {exc}", traceback.format_exc())
            code = 1
        try:
            data = pickle.dumps(out)
        except Exception as exc:  # noqa: BLE001
            data = pickle.dumps(("err", f"unpicklable result: {exc}", ""))
        try:
            os.write(wfd, struct.pack("<Q", len(data)))
            view = memoryview(data)
            while view:
                view = view[os.write(wfd, view):]
        finally:
            os._exit(code)
    os.close(wfd)
    buf = b""
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                os.kill(pid, signal.SIGTERM)
                try:
                    _wait_child(pid, 15.0)
                except TimeoutError:
                    os.kill(pid, signal.SIGKILL)
                raise ChildFailed(f"scenario in the network namespace overran {timeout_s:.0f} s")
            ready, _, _ = select.select([rfd], [], [], min(left, 1.0))
            if ready:
                chunk = os.read(rfd, 1 << 16)
                if not chunk:
                    break
                buf += chunk
    finally:
        os.close(rfd)
    _wait_child(pid, 30.0)
    if len(buf) < 8:
        raise ChildFailed("the namespace child died without a result")
    out = pickle.loads(buf[8:8 + struct.unpack("<Q", buf[:8])[0]])
    if out[0] == "ok":
        return out[1]
    raise ChildFailed(f"{out[1]}\n--- in the network namespace ---\n{out[2]}")


def _wait_child(pid: int, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        done, _ = os.waitpid(pid, os.WNOHANG)
        if done:
            return
        time.sleep(0.05)
    raise TimeoutError(pid)


_NETNS_REASON: list[str | None] = []


def netns_unavailable_reason() -> str | None:
    """None if a loopback-only namespace can be made here, else why not (cached)."""
    if not _NETNS_REASON:
        try:
            ok = in_fresh_netns(_loopback_works, timeout_s=30)
            _NETNS_REASON.append(None if ok else "loopback does not work in a new namespace")
        except ChildFailed as exc:
            _NETNS_REASON.append("cannot make a private network namespace: "
                                 + str(exc).splitlines()[0])
    return _NETNS_REASON[0]


def _loopback_works() -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
        a.bind(("127.0.0.1", 0))
        b.sendto(b"x", a.getsockname())
        a.settimeout(1.0)
        return a.recv(4) == b"x"


def ardupilot_binary_or_skip() -> str:
    path = os.environ.get("MISSIONPLAN_ARDUPILOT_BIN")
    if not path:
        pytest.skip("MISSIONPLAN_ARDUPILOT_BIN is not set: no ArduCopter SITL binary here")
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        pytest.skip(f"MISSIONPLAN_ARDUPILOT_BIN={path} is not an executable file")
    reason = netns_unavailable_reason()
    if reason:
        pytest.skip(f"real SITL needs a loopback-only network namespace: {reason}")
    return path


def px4_binary_or_skip() -> str:
    path = os.environ.get("MISSIONPLAN_PX4_BIN")
    if not path:
        pytest.skip("MISSIONPLAN_PX4_BIN is not set: no PX4 SITL binary here")
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        pytest.skip(f"MISSIONPLAN_PX4_BIN={path} is not an executable file")
    reason = netns_unavailable_reason()
    if reason:
        pytest.skip(f"real SITL needs a loopback-only network namespace: {reason}")
    return path


class px4_machine_lock:
    """Hold the machine-wide turn for PX4 SITL instances (an flock on ``PX4_LOCK_PATH``): PX4's
    own per-instance lock and socket live in ``/tmp``, outside any network namespace."""

    def __enter__(self) -> "px4_machine_lock":
        self._fd = os.open(PX4_LOCK_PATH, os.O_RDWR | os.O_CREAT, 0o666)
        fcntl.flock(self._fd, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc: Any) -> None:
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)


# ----------------------------------------------------------------------------- a small GCS


def q_to_pitch_yaw_deg(q: Iterable[float]) -> tuple[float, float]:
    w, x, y, z = q
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))
    yaw = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    return pitch, yaw


def wrap180(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


@dataclass
class VehicleInfo:
    target: str
    sysid: int
    speedup: float
    home: tuple[float, float, float]
    options: dict = field(default_factory=dict)

    def wall_s(self, vehicle_s: float) -> float:
        """Wall seconds for a span of vehicle time (plus a margin for a loaded machine)."""
        return vehicle_s / self.speedup + 2.0

    def offset(self, north_m: float, east_m: float) -> tuple[float, float]:
        """(lat, lon) of a point north/east of home (metres)."""
        lat0, lon0 = self.home[0], self.home[1]
        return (lat0 + north_m / 111_320.0,
                lon0 + east_m / (111_320.0 * math.cos(math.radians(lat0))))

    def local_ne_m(self, lat_e7: int, lon_e7: int) -> tuple[float, float]:
        lat0, lon0 = self.home[0], self.home[1]
        return ((lat_e7 * 1e-7 - lat0) * 111_320.0,
                (lon_e7 * 1e-7 - lon0) * 111_320.0 * math.cos(math.radians(lat0)))

    def deployment_mission(self, *, north_m: float = 30.0, east_m: float = 40.0,
                           alt_m: float = 20.0, yaw_deg: float = 120.0,
                           pitch_deg: float = -50.0, hold_s: float = 0.0,
                           yaw_last: bool = False) -> list[tuple]:
        """ArduPilot deployment mission as (frame, command, p1..p4, x, y, z) rows: home slot,
        takeoff, waypoint at the pose, CONDITION_YAW, gimbal pitch, loiter at the pose
        (``yaw_last``: the yaw item last, with no navigation item after it)."""
        lat, lon = self.offset(north_m, east_m)
        x, y = round(lat * 1e7), round(lon * 1e7)
        rel, mis = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_MISSION
        rows = [(rel, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, 0.0),
                (rel, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m),
                (rel, M.MAV_CMD_NAV_WAYPOINT, hold_s, 0, 0, 77, x, y, alt_m)]
        yaw = (mis, M.MAV_CMD_CONDITION_YAW, yaw_deg, 0, 0, 0, 0, 0, 0.0)
        gimbal = (mis, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, pitch_deg, 0, 0, 0, 0, 0, 0.0)
        if yaw_last:
            return rows + [gimbal, yaw]
        return rows + [yaw, gimbal, (rel, M.MAV_CMD_NAV_LOITER_UNLIM, 0, 0, 0, 0, x, y, alt_m)]


class Link:
    """A ground station on one pymavlink connection: it keeps every message it receives."""

    def __init__(self, conn: str, sysid: int, *, connect_timeout_s: float = 20.0) -> None:
        self.sysid = sysid
        end = time.monotonic() + connect_timeout_s
        while True:
            try:
                self.m = mavutil.mavlink_connection(conn, source_system=255,
                                                    source_component=190, autoreconnect=False)
                break
            except OSError:
                if time.monotonic() > end:
                    raise
                time.sleep(0.1)
        self.log: list[tuple[float, Any]] = []
        self.texts: list[str] = []
        self.last: dict[str, Any] = {}
        self._pending: list[Any] = []
        self._boot_s: float | None = None
        self._hb_sent = -1e9
        self._chunk: tuple | None = None
        self._raw_text = ""
        self.t0 = time.monotonic()

    def close(self) -> None:
        self.m.close()

    # --- receiving
    def _pump(self, timeout_s: float) -> None:
        now = time.monotonic()
        if now - self._hb_sent >= 0.05:
            # a ground station heard within 2.5 s of PX4's clock gets its STATUSTEXTs: at
            # speed-up 10 that is a quarter of a second of ours
            self._hb_sent = now
            self.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        msg = self.m.recv_match(blocking=True, timeout=max(0.001, timeout_s))
        while msg is not None:
            if msg.get_srcSystem() == self.sysid and msg.get_type() != "BAD_DATA":
                self.log.append((time.monotonic() - self.t0, msg))
                self.last[msg.get_type()] = msg
                boot_ms = getattr(msg, "time_boot_ms", None)
                if boot_ms is not None:
                    self._boot_s = boot_ms / 1000.0
                if msg.get_type() == "STATUSTEXT":
                    self._add_text(msg)
                self._pending.append(msg)
            msg = self.m.recv_match(blocking=False)

    def _add_text(self, msg: Any) -> None:
        """STATUSTEXT put back together: PX4 sends a text over 50 characters in chunks of one
        ``id`` (``chunk_seq`` 0, 1, ...) and ends each with a tab (its events marker)."""
        chunk = str(msg.text).split("\x00")[0]
        mid, seq = getattr(msg, "id", 0), getattr(msg, "chunk_seq", 0)
        prev = self._chunk
        if prev is not None and prev[0] == mid and prev[1] + 1 == seq and prev[2]:
            self.texts[-1] = (self._raw_text + chunk).strip()
            self._raw_text += chunk
        else:
            self.texts.append(chunk.strip())
            self._raw_text = chunk
        self._chunk = (mid, seq, len(chunk) >= 50)

    def wait(self, types: str | Iterable[str], timeout_s: float,
             cond: Callable[[Any], bool] | None = None) -> Any | None:
        """The first message (pending or new) of these types that satisfies cond."""
        want = {types} if isinstance(types, str) else set(types)
        end = time.monotonic() + timeout_s
        while True:
            for i, m in enumerate(self._pending):
                if m.get_type() in want and (cond is None or cond(m)):
                    del self._pending[i]
                    return m
            self._pending = [m for m in self._pending if m.get_type() not in want][-500:]
            left = end - time.monotonic()
            if left <= 0:
                return None
            self._pump(min(left, 0.1))

    def flush(self) -> None:
        self._pump(0.01)
        self._pending.clear()

    def pump_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._pump(min(0.1, end - time.monotonic()))

    def heartbeat(self, timeout_s: float = 15.0) -> Any:
        self.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = self.wait("HEARTBEAT", timeout_s, cond=lambda m: m.type != M.MAV_TYPE_GCS)
        assert hb is not None, "no HEARTBEAT from the vehicle"
        return hb

    def vehicle_time_s(self) -> float | None:
        """The vehicle's own clock (time_boot_ms of its latest message carrying one: PX4 sends
        no GLOBAL_POSITION_INT without a position, ATTITUDE all the same)."""
        return self._boot_s

    def pump_vehicle_s(self, vehicle_s: float, cond: Callable[[], bool] | None = None,
                       wall_cap_s: float | None = None) -> bool:
        """Receive until ``cond()`` holds (True) or the vehicle's own clock has run ``vehicle_s``
        (False); never longer than ``wall_cap_s`` wall seconds (default: real time plus 10 s,
        the slowest a lock-stepped SITL runs)."""
        cap = time.monotonic() + (vehicle_s + 10.0 if wall_cap_s is None else wall_cap_s)
        start = self.vehicle_time_s()
        while time.monotonic() < cap:
            if cond is not None and cond():
                return True
            now = self.vehicle_time_s()
            if start is None:
                start = now
            elif now is not None and now - start >= vehicle_s:
                break
            self._pump(0.02)
        return bool(cond is not None and cond())

    def wait_booted(self, vehicle: "VehicleInfo") -> bool:
        """Until the autopilot says "ArduPilot Ready" (the end of its start-up)."""
        end = time.monotonic() + vehicle.wall_s(10.0)
        while time.monotonic() < end:
            if "ArduPilot Ready" in self.texts:
                return True
            self._pump(0.05)
        return "ArduPilot Ready" in self.texts

    def request_streams(self, hz: float = 5.0) -> None:
        for name in ("GLOBAL_POSITION_INT", "GIMBAL_DEVICE_ATTITUDE_STATUS", "SYS_STATUS",
                     "GPS_RAW_INT", "EKF_STATUS_REPORT", "EXTENDED_SYS_STATE",
                     "MISSION_CURRENT"):
            msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")
            self.m.mav.command_long_send(self.sysid, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                         msg_id, 1e6 / hz, 0, 0, 0, 0, 0)

    # --- mission transfer (MISSION_ITEM_INT for every request, as a ground station should)
    def upload(self, items: list[tuple], timeout_s: float = 10.0, mission_type: int = 0) -> int | None:
        """items: (frame, command, p1, p2, p3, p4, x, y, z); the final MISSION_ACK type."""
        self.flush()
        self.m.mav.mission_count_send(self.sysid, 1, len(items), mission_type)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msg = self.wait({"MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"}, 0.5)
            if msg is None:
                continue
            if getattr(msg, "mission_type", 0) != mission_type:
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.type == M.MAV_MISSION_INVALID_SEQUENCE:
                    continue
                return msg.type
            fr, cmd, p1, p2, p3, p4, x, y, z = items[msg.seq]
            self.m.mav.mission_item_int_send(self.sysid, 1, msg.seq, fr, cmd, 0, 1, p1, p2, p3,
                                             p4, x, y, z, mission_type)
        return None

    def upload_retrying(self, items: list[tuple], vehicle: VehicleInfo,
                        within_vehicle_s: float = 30.0) -> list[int | None]:
        """Upload until accepted; the list of final ACKs (NO_SPACE ones first)."""
        acks: list[int | None] = []
        end = time.monotonic() + vehicle.wall_s(within_vehicle_s)
        while time.monotonic() < end:
            acks.append(self.upload(items))
            if acks[-1] == M.MAV_MISSION_ACCEPTED:
                break
            time.sleep(0.05)
        return acks

    def download(self, timeout_s: float = 10.0, mission_type: int = 0) -> list[Any] | None:
        self.flush()
        self.m.mav.mission_request_list_send(self.sysid, 1, mission_type)
        cnt = self.wait("MISSION_COUNT", 3.0, cond=lambda m: getattr(m, "mission_type", 0) == mission_type)
        if cnt is None:
            return None
        out = []
        for seq in range(cnt.count):
            got = None
            for _ in range(5):
                self.m.mav.mission_request_int_send(self.sysid, 1, seq, mission_type)
                got = self.wait("MISSION_ITEM_INT", 1.0, cond=lambda m, s=seq: m.seq == s
                                and getattr(m, "mission_type", 0) == mission_type)
                if got is not None:
                    break
            assert got is not None, f"no MISSION_ITEM_INT {seq} in the download"
            out.append(got)
        self.m.mav.mission_ack_send(self.sysid, 1, M.MAV_MISSION_ACCEPTED, mission_type)
        return out

    def clear(self, mission_type: int = 0) -> int | None:
        self.flush()
        self.m.mav.mission_clear_all_send(self.sysid, 1, mission_type)
        ack = self.wait("MISSION_ACK", 3.0, cond=lambda m: getattr(m, "mission_type", 0) == mission_type)
        return None if ack is None else ack.type

    def set_param(self, name: str, value: float, param_type: int, timeout_s: float = 3.0) -> Any | None:
        """PARAM_SET, then the vehicle's PARAM_VALUE of that name (None if none came)."""
        for _ in range(3):
            self.m.mav.param_set_send(self.sysid, 1, name.encode(), value, param_type)
            got = self.wait("PARAM_VALUE", timeout_s / 3, cond=lambda m: m.param_id == name)
            if got is not None:
                return got
        return None

    # --- commands and modes
    def command(self, command: int, *params: float, timeout_s: float = 3.0) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        self._pending = [m for m in self._pending if m.get_type() != "COMMAND_ACK"]
        self.m.mav.command_long_send(self.sysid, 1, command, 0, *p)
        ack = self.wait("COMMAND_ACK", timeout_s, cond=lambda m: m.command == command)
        return None if ack is None else ack.result

    def set_mode(self, custom_mode: int, vehicle: VehicleInfo) -> bool:
        """SET_MODE, then True once a HEARTBEAT shows the mode."""
        self.m.mav.set_mode_send(self.sysid, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)
        hb = self.wait("HEARTBEAT", vehicle.wall_s(5.0) + 2.0,
                       cond=lambda m: m.type != M.MAV_TYPE_GCS and m.custom_mode == custom_mode)
        return hb is not None

    def arm_until_accepted(self, vehicle: VehicleInfo, within_vehicle_s: float = 120.0,
                           mode: int | None = 4) -> tuple[float | None, list[str]]:
        """Arm every 2 s of vehicle time, first putting the vehicle (back) in ``mode`` when its
        last HEARTBEAT shows another one (ArduCopter drops a mode set during its start-up);
        (wall seconds until accepted or None, the texts received meanwhile)."""
        start = time.monotonic()
        end = start + vehicle.wall_s(within_vehicle_s)
        first_text = len(self.texts)
        while time.monotonic() < end:
            hb = self.last.get("HEARTBEAT")
            if mode is not None and (hb is None or hb.custom_mode != mode):
                self.set_mode(mode, vehicle)
            result = self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if result == M.MAV_RESULT_ACCEPTED:
                return time.monotonic() - start, self.texts[first_text:]
            self.pump_for(max(0.05, 2.0 / vehicle.speedup))
        return None, self.texts[first_text:]


# ----------------------------------------------------------------------------- the two targets

def _start_sim(options: dict) -> tuple[str, Callable[[], None], VehicleInfo]:
    from sitl.mock_vehicle import MockVehicle
    from sitl.readiness import ARDUPILOT_BOOT_S

    kw = dict(options)
    never_ready = kw.pop("never_ready", False)
    kw.setdefault("boot_no_space_s", max(0.3, ARDUPILOT_BOOT_S / SIM_SPEEDUP))
    v = MockVehicle(1, autopilot="ardupilot", speedup=SIM_SPEEDUP, home_lat_deg=HOME[0],
                    home_lon_deg=HOME[1], home_alt_m=HOME[2], gps_enabled=not never_ready, **kw)
    v.start()
    return v.connection_string, v.stop, VehicleInfo("sim", 1, SIM_SPEEDUP, HOME, options)


def _sitl_child(binary: str, scenario: Callable[[Link, VehicleInfo], Any], options: dict,
                root: str) -> Any:
    from sitl.bridge import ARDUPILOT_NO_GPS_PARAMS, start_fleet

    per = {1: ARDUPILOT_NO_GPS_PARAMS} if options.get("never_ready") else None
    fleet = start_fleet("ardupilot", [1], binary=binary, home_lat_deg=HOME[0],
                        home_lon_deg=HOME[1], home_alt_m=HOME[2], root=root, settle_s=0.0,
                        speedup=SITL_SPEEDUP, instance_params=per)
    link = None
    try:
        link = Link(fleet.connection_strings()[1], 1)
        info = VehicleInfo("ardupilot", 1, SITL_SPEEDUP, HOME, options)
        return scenario(link, info)
    except BaseException:
        fleet.mark_failed(1, "failed a conformance scenario")
        raise
    finally:
        if link is not None:
            link.close()
        fleet.stop()


@pytest.fixture(params=[t if t == "sim" else pytest.param(t, marks=pytest.mark.slow) for t in TARGETS])
def target(request) -> str:
    """The vehicle a scenario runs on; a real SITL only in the slow tier."""
    return request.param


@pytest.fixture
def run_on(target, tmp_path):
    """run_on(scenario, **options) -> the scenario's result, on this test's target.

    options: ``never_ready=True`` (no GPS: SITL ``SIM_GPS1_ENABLE 0``, mock ``gps_enabled``);
    other keys go to ``MockVehicle`` only."""

    def run(scenario: Callable[[Link, VehicleInfo], Any], **options: Any) -> Any:
        if target == "sim":
            conn, stop, info = _start_sim(options)
            link = Link(conn, 1)
            try:
                return scenario(link, info)
            finally:
                link.close()
                stop()
        binary = ardupilot_binary_or_skip()
        root = tempfile.mkdtemp(prefix="sitl-", dir=tmp_path)
        return in_fresh_netns(_sitl_child, binary, scenario,
                              {k: v for k, v in options.items() if k == "never_ready"}, root)

    return run


def _start_sim_px4(options: dict) -> tuple[str, Callable[[], None], VehicleInfo]:
    from sitl.mock_vehicle import MockVehicle

    kw = dict(options)
    never_ready = kw.pop("never_ready", False)
    v = MockVehicle(1, autopilot="px4", speedup=SIM_SPEEDUP, home_lat_deg=HOME[0],
                    home_lon_deg=HOME[1], home_alt_m=HOME[2], gps_enabled=not never_ready, **kw)
    v.start()
    return v.connection_string, v.stop, VehicleInfo("sim", 1, SIM_SPEEDUP, HOME, options)


def _px4_child(binary: str, scenario: Callable[[Link, VehicleInfo], Any], options: dict,
               root: str) -> Any:
    from sitl.bridge import PX4_NO_GPS_PARAMS, start_fleet

    per = {1: PX4_NO_GPS_PARAMS} if options.get("never_ready") else None
    with px4_machine_lock():
        fleet = start_fleet("px4", [1], binary=binary, home_lat_deg=HOME[0], home_lon_deg=HOME[1],
                            home_alt_m=HOME[2], root=root, settle_s=0.0, speedup=PX4_SITL_SPEEDUP,
                            instance_params=per)
        link = None
        try:
            link = Link(fleet.connection_strings()[1], 1)
            info = VehicleInfo("px4", 1, PX4_SITL_SPEEDUP, HOME, options)
            return scenario(link, info)
        except BaseException:
            fleet.mark_failed(1, "failed a conformance scenario")
            raise
        finally:
            if link is not None:
                link.close()
            fleet.stop()


@pytest.fixture(params=PX4_TARGETS)
def px4_target(request) -> str:
    return request.param


@pytest.fixture
def run_on_px4(px4_target, tmp_path):
    """run_on_px4(scenario, **options): the scenario on this test's PX4 target (``sim``: our
    simulated PX4; ``px4``: PX4 SIH). ``never_ready=True``: no GPS fix (SIH ``SIM_GPS_USED 0``,
    mock ``gps_enabled``); other keys go to ``MockVehicle`` only."""

    def run(scenario: Callable[[Link, VehicleInfo], Any], **options: Any) -> Any:
        if px4_target == "sim":
            conn, stop, info = _start_sim_px4(options)
            link = Link(conn, 1)
            try:
                return scenario(link, info)
            finally:
                link.close()
                stop()
        binary = px4_binary_or_skip()
        root = tempfile.mkdtemp(prefix="px4-", dir=tmp_path)
        return in_fresh_netns(_px4_child, binary, scenario,
                              {k: v for k, v in options.items() if k == "never_ready"}, root)

    return run


@pytest.fixture
def sitl_tools():
    """For end-to-end tests that drive the CLI: ``.ardupilot_binary()`` / ``.px4_binary()`` (skip
    without the binary or a namespace), ``.px4_machine_lock()``, ``.in_fresh_netns(fn, *args,
    timeout_s=...)``, ``.netns_unavailable_reason()`` and ``.Link`` (the suite's pymavlink ground
    station)."""
    import types

    return types.SimpleNamespace(ardupilot_binary=ardupilot_binary_or_skip,
                                 px4_binary=px4_binary_or_skip, px4_machine_lock=px4_machine_lock,
                                 in_fresh_netns=in_fresh_netns,
                                 netns_unavailable_reason=netns_unavailable_reason, Link=Link)
