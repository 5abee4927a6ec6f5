"""Mission items per autopilot profile: exact MAVLink semantics, yaw, validation."""

from __future__ import annotations

import math
import os
import struct

os.environ.setdefault("MAVLINK20", "1")

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common

from missionplan.vehicles import mission as M
from missionplan.errors import InputError
from missionplan.types import VehiclePose

HOME = dict(home_lat_deg=33.6400000, home_lon_deg=-117.8450000, home_alt_m=12.5)


def pose(**kw) -> VehiclePose:
    base = dict(name="uav1", sysid=1, sensor_kind="camera", cluster=0, x_enu_m=48.2, y_enu_m=56.9,
                heading_enu_rad=math.radians(90 - 72.8112), lat_deg=33.6405123, lon_deg=-117.8443456,
                alt_m=30.0, yaw_deg=72.8112, gimbal_pitch_deg=-45.3, cost=1.5)
    base.update(kw)
    return VehiclePose(**base)


def commands(m):
    return [it.command for it in m.items]


def is_nav(cmd: int) -> bool:
    return cmd < 100          # MAVLink: NAV commands are 16..99 (CONDITION 112.., DO 176..)


# --------------------------------------------------------------------------- constants


def test_constants_from_the_dialect_are_the_mavlink_numbers_the_profiles_rely_on():
    # numbers and hasLocation as common.xml defines them (and the autopilots were measured with)
    spec = {"NAV_WAYPOINT": (16, True), "NAV_LOITER_UNLIM": (17, True), "NAV_LOITER_TURNS": (18, True),
            "NAV_LOITER_TIME": (19, True), "NAV_RETURN_TO_LAUNCH": (20, False), "NAV_LAND": (21, True),
            "NAV_TAKEOFF": (22, True), "NAV_LOITER_TO_ALT": (31, True), "CONDITION_YAW": (115, False),
            "DO_GIMBAL_MANAGER_PITCHYAW": (1000, False), "DO_GIMBAL_MANAGER_CONFIGURE": (1001, False)}
    assert M.COMMAND_NAMES == {number: name for name, (number, _) in spec.items()}
    for name, (number, location) in spec.items():
        assert getattr(M, f"MAV_CMD_{name}") == number, name
        assert M.command_name(number) == name and M.has_location(number) is location, name
    frames = {"GLOBAL": 0, "MISSION": 2, "GLOBAL_RELATIVE_ALT": 3, "GLOBAL_INT": 5,
              "GLOBAL_RELATIVE_ALT_INT": 6, "GLOBAL_TERRAIN_ALT": 10, "GLOBAL_TERRAIN_ALT_INT": 11}
    for name, number in frames.items():
        assert getattr(M, f"MAV_FRAME_{name}") == number, name
    assert M.GIMBAL_FLAGS == 12 and not M.GIMBAL_FLAGS & common.GIMBAL_MANAGER_FLAGS_YAW_LOCK
    assert (M.MAV_AUTOPILOT_ARDUPILOTMEGA, M.MAV_AUTOPILOT_PX4, M.MAV_TYPE_QUADROTOR) == (3, 12, 2)
    assert M.MAV_MISSION_TYPE_MISSION == 0


def test_has_location_of_unlisted_commands_comes_from_the_dialect():
    assert M.has_location(common.MAV_CMD_DO_SET_ROI_LOCATION) is True
    assert M.has_location(common.MAV_CMD_DO_SET_SERVO) is False
    assert M.command_name(183) == "MAV_CMD 183"
    # a command number no dialect knows: a position unless its frame says it is a plain item
    assert M.has_location(60999, M.MAV_FRAME_GLOBAL_RELATIVE_ALT) is True
    assert M.has_location(60999, M.MAV_FRAME_MISSION) is False and M.has_location(60999) is False


# --------------------------------------------------------------------------- shape per profile


@pytest.mark.parametrize("autopilot", M.AUTOPILOTS)
@pytest.mark.parametrize("hold_s", [None, 30.0])
@pytest.mark.parametrize("pitch", [-45.3, None])
def test_common_invariants(autopilot, hold_s, pitch):
    m = M.build_mission(pose(gimbal_pitch_deg=pitch), autopilot=autopilot, hold_s=hold_s, **HOME)
    assert m.autopilot == autopilot and m.vehicle == "uav1" and m.sysid == 1
    assert [it.seq for it in m.items] == list(range(len(m.items)))
    assert [it.current for it in m.items] == [1] + [0] * (len(m.items) - 1)
    assert all(it.autocontinue == 1 and it.mission_type == 0 for it in m.items)
    for it in m.items:
        assert isinstance(it.x, int) and isinstance(it.y, int)
        assert -2**31 <= it.x < 2**31 and -2**31 <= it.y < 2**31
        if M.has_location(it.command) and it.seq > 0 or autopilot == "px4" and M.has_location(it.command):
            assert it.frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT, it
        if not M.has_location(it.command):                 # DO/CONDITION items and RTL
            assert it.frame == M.MAV_FRAME_MISSION, it
    gimbal = [it for it in m.items if it.command == M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW]
    assert len(gimbal) == (0 if pitch is None else 1)
    # the vehicle ends at the pose: the last navigation item at the pose is a loiter
    at_pose = [it for it in m.items if it.x == 336405123 and it.y == -1178443456]
    assert at_pose[0].command == M.MAV_CMD_NAV_WAYPOINT
    assert at_pose[-1].command == (M.MAV_CMD_NAV_LOITER_UNLIM if hold_s is None else M.MAV_CMD_NAV_LOITER_TIME)
    assert all(it.z == 30.0 for it in at_pose)
    if hold_s is None:
        assert m.items[-1].command == M.MAV_CMD_NAV_LOITER_UNLIM
    else:
        assert m.items[-1].command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH
        assert m.items[-2].param1 == 30.0


def test_ardupilot_items_exactly():
    m = M.build_mission(pose(), autopilot="ardupilot", **HOME)
    assert commands(m) == [16, 22, 16, 115, 1000, 17]
    home, takeoff, wp, yaw, gimbal, loiter = m.items
    # seq 0: home placeholder, frame 0 GLOBAL with AMSL altitude, current
    assert (home.frame, home.x, home.y, home.z, home.current) == (0, 336400000, -1178450000, 12.5, 1)
    assert (takeoff.frame, takeoff.x, takeoff.y, takeoff.z) == (3, 0, 0, 30.0)
    assert (wp.frame, wp.x, wp.y, wp.z, wp.param1) == (3, 336405123, -1178443456, 30.0, 0.0)
    # CONDITION_YAW: absolute angle, default rate, shortest direction
    assert (yaw.frame, yaw.param1, yaw.param2, yaw.param3, yaw.param4) == (2, 72.8112, 0.0, 0.0, 0.0)
    # gimbal: whole degrees (ArduPilot keeps an int8), rates 0 = angle control, flags 12
    assert (gimbal.frame, gimbal.param1, gimbal.param2, gimbal.param3, gimbal.param4) == (2, -45.0, 0.0, 0.0, 0.0)
    assert (gimbal.x, gimbal.y, gimbal.z) == (12, 0, 0.0)
    assert (loiter.frame, loiter.x, loiter.y, loiter.z) == (3, 336405123, -1178443456, 30.0)


def test_ardupilot_condition_yaw_is_followed_by_a_navigation_item_at_the_pose():
    for kw in ({}, {"hold_s": 12.0}):
        for pitch in (-30.0, None):
            m = M.build_mission(pose(gimbal_pitch_deg=pitch), autopilot="ardupilot", **HOME, **kw)
            idx = [i for i, it in enumerate(m.items) if it.command == M.MAV_CMD_CONDITION_YAW]
            assert len(idx) == 1
            after = [it for it in m.items[idx[0] + 1:] if is_nav(it.command)]
            assert after, "CONDITION_YAW is the last item: ArduPilot would ignore it"
            assert after[0].command in (M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TIME)
            assert (after[0].x, after[0].y) == (m.items[idx[0] - 1].x, m.items[idx[0] - 1].y)
            before = m.items[idx[0] - 1]
            assert before.command == M.MAV_CMD_NAV_WAYPOINT and before.seq > 0


@pytest.mark.parametrize("hold_s", [None, 7.6])
def test_ardupilot_has_no_nan_and_whole_second_times(hold_s):
    m = M.build_mission(pose(), autopilot="ardupilot", hold_s=hold_s, **HOME)
    for it in m.items:
        for v in (it.param1, it.param2, it.param3, it.param4, it.z):
            assert math.isfinite(v), it
    for it in m.items:
        if it.command in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME):
            assert it.param1 == int(it.param1)
    if hold_s is not None:
        assert m.items[-2].param1 == 8.0


def test_px4_items_exactly():
    m = M.build_mission(pose(), autopilot="px4", **HOME)
    assert commands(m) == [22, 16, 1001, 1000, 17]
    assert M.MAV_CMD_CONDITION_YAW not in commands(m)
    takeoff, wp, control, gimbal, loiter = m.items
    # the autopilot takes primary control of PX4's gimbal manager (-2: itself), else PX4 refuses
    # the mission's PITCHYAW; secondary control is left as it is (-1)
    assert (control.frame, control.param1, control.param2, control.param3, control.param4) == \
        (2, -2.0, -2.0, -1.0, -1.0)
    assert (control.x, control.y, control.z) == (0, 0, 0.0)
    assert (takeoff.seq, takeoff.current, takeoff.frame) == (0, 1, 3)
    assert (takeoff.x, takeoff.y, takeoff.z) == (336400000, -1178450000, 30.0)
    assert math.isnan(takeoff.param4)                      # keep the current heading
    assert (wp.x, wp.y, wp.z, wp.param1, wp.param4) == (336405123, -1178443456, 30.0, 0.0, 72.8112)
    assert (gimbal.frame, gimbal.param1, gimbal.param2, gimbal.x, gimbal.z) == (2, -45.3, 0.0, 12, 0.0)
    assert math.isnan(gimbal.param3) and math.isnan(gimbal.param4)
    assert (loiter.x, loiter.y, loiter.param4) == (336405123, -1178443456, 72.8112)


@pytest.mark.parametrize("hold_s", [None, 2.5])
def test_px4_yaw_param4_equals_pose_yaw(hold_s):
    p = pose(yaw_deg=211.25)
    m = M.build_mission(p, autopilot="px4", hold_s=hold_s, **HOME)
    yaw_items = [it for it in m.items if it.command in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM,
                                                         M.MAV_CMD_NAV_LOITER_TIME)]
    assert len(yaw_items) == 2
    assert all(it.param4 == p.yaw_deg for it in yaw_items)
    if hold_s is not None:
        assert m.items[-2].param1 == 2.5                 # PX4 keeps fractional seconds


def test_takeoff_altitude_defaults_to_pose_altitude_and_can_be_set():
    for ap in M.AUTOPILOTS:
        m = M.build_mission(pose(alt_m=42.0), autopilot=ap, **HOME)
        assert [it.z for it in m.items if it.command == M.MAV_CMD_NAV_TAKEOFF] == [42.0]
        m = M.build_mission(pose(alt_m=42.0), autopilot=ap, takeoff_alt_m=10.0, **HOME)
        assert [it.z for it in m.items if it.command == M.MAV_CMD_NAV_TAKEOFF] == [10.0]


def test_lat_lon_are_rounded_not_truncated():
    m = M.build_mission(pose(lat_deg=10.00000006, lon_deg=-20.00000006), autopilot="px4", **HOME)
    assert (m.items[1].x, m.items[1].y) == (100000001, -200000001)


# --------------------------------------------------------------------------- yaw


@pytest.mark.parametrize("yaw_in, yaw_out", [
    (0.0, 0.0), (90.0, 90.0), (180.0, 180.0), (270.0, 270.0), (359.99, 359.99),
    (360.0, 0.0), (-90.0, 270.0), (720.25, 0.25), (-0.0, 0.0), (-1e-17, 0.0),
    (359.99999999, 0.0),           # 360.0 as a float32 on the wire: sent as 0
])
def test_yaw_conversion_and_wrap(yaw_in, yaw_out):
    assert M.wrap_yaw_deg(yaw_in) == pytest.approx(yaw_out, abs=1e-9)
    ap = M.build_mission(pose(yaw_deg=yaw_in), autopilot="ardupilot", **HOME)
    px = M.build_mission(pose(yaw_deg=yaw_in), autopilot="px4", **HOME)
    cy = [it for it in ap.items if it.command == M.MAV_CMD_CONDITION_YAW][0]
    assert cy.param1 == pytest.approx(yaw_out, abs=1e-9)
    assert px.items[1].param4 == pytest.approx(yaw_out, abs=1e-9)
    for v in (cy.param1, px.items[1].param4):
        assert 0.0 <= struct.unpack("<f", struct.pack("<f", v))[0] < 360.0
        assert math.copysign(1.0, v) == 1.0


@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
@settings(max_examples=300, deadline=None)
def test_wrapped_yaw_is_in_range_and_congruent(yaw):
    w = M.wrap_yaw_deg(yaw)
    assert 0.0 <= w < 360.0
    assert struct.unpack("<f", struct.pack("<f", w))[0] < 360.0
    d = abs(w - yaw) % 360.0
    assert min(d, 360.0 - d) < 4e-5      # at most a float32 step at 360 (3.05e-5)


def test_yaw_matches_the_enu_heading_convention():
    # heading 0 (east) is compass 90; heading pi/2 (north) is compass 0
    for heading_rad, yaw in ((0.0, 90.0), (math.pi / 2, 0.0), (math.pi, 270.0), (-math.pi / 2, 180.0)):
        m = M.build_mission(pose(heading_enu_rad=heading_rad, yaw_deg=(90 - math.degrees(heading_rad)) % 360),
                            autopilot="px4", **HOME)
        assert m.items[1].param4 == pytest.approx(yaw)


# --------------------------------------------------------------------------- wire format


@pytest.mark.parametrize("autopilot", M.AUTOPILOTS)
def test_items_pack_into_real_mavlink2_frames(autopilot):
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    m = M.build_mission(pose(), autopilot=autopilot, hold_s=20, **HOME)
    for it in m.items:
        msg = common.MAVLink_mission_item_int_message(
            1, 1, it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1, it.param2,
            it.param3, it.param4, it.x, it.y, it.z, it.mission_type)
        frame = msg.pack(mav)
        assert frame[0] == 0xFD                                   # MAVLink 2 start byte
        back = common.MAVLink(None).decode(bytearray(frame))
        assert back.get_type() == "MISSION_ITEM_INT"
        assert (back.seq, back.frame, back.command, back.x, back.y) == (it.seq, it.frame, it.command, it.x, it.y)
        for k in ("param1", "param2", "param3", "param4", "z"):
            a, b = getattr(it, k), getattr(back, k)
            assert (math.isnan(a) and math.isnan(b)) or b == pytest.approx(a, rel=1e-6, abs=1e-6), k
        assert M.describe_item(back) == M.describe_item(it)


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize("kw, needle", [
    (dict(lat_deg=91.0), "lat_deg"), (dict(lon_deg=float("nan")), "lon_deg"),
    (dict(alt_m=0.0), "alt_m"), (dict(alt_m=-5.0), "alt_m"), (dict(yaw_deg=float("inf")), "yaw_deg"),
    (dict(gimbal_pitch_deg=-120.0), "gimbal_pitch_deg"), (dict(sysid=0), "sysid"),
])
def test_bad_pose_raises_input_error_naming_vehicle_and_field(kw, needle):
    with pytest.raises(InputError) as exc:
        M.build_mission(pose(name="uav7", **kw), autopilot="ardupilot", **HOME)
    assert "uav7" in str(exc.value) and needle in str(exc.value)


def test_bad_arguments_raise_input_error():
    with pytest.raises(InputError, match="unknown autopilot 'apm'"):
        M.build_mission(pose(), autopilot="apm", **HOME)
    with pytest.raises(InputError, match="hold_s"):
        M.build_mission(pose(), autopilot="px4", hold_s=0.0, **HOME)
    with pytest.raises(InputError, match="whole seconds"):
        M.build_mission(pose(), autopilot="ardupilot", hold_s=0.4, **HOME)
    with pytest.raises(InputError, match="takeoff_alt_m"):
        M.build_mission(pose(), autopilot="px4", takeoff_alt_m=-1.0, **HOME)
    with pytest.raises(InputError, match="home_lat_deg"):
        M.build_mission(pose(), autopilot="px4", home_lat_deg=100.0, home_lon_deg=0.0)


def test_describe_item():
    m = M.build_mission(pose(), autopilot="ardupilot", hold_s=5, **HOME)
    text = [M.describe_item(it) for it in m.items]
    assert text[2] == "seq 2 NAV_WAYPOINT lat 33.6405123 lon -117.8443456 alt 30.0 m"
    assert text[3] == "seq 3 CONDITION_YAW yaw 72.8112 deg"
    assert text[4] == "seq 4 DO_GIMBAL_MANAGER_PITCHYAW pitch -45 deg yaw 0 deg"
    assert text[5].endswith("for 5 s") and text[6] == "seq 6 NAV_RETURN_TO_LAUNCH"
