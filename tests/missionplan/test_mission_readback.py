"""compare_readback: what ArduPilot and PX4 return on download is accepted, real changes are not.

The two ``*_download`` functions model how each autopilot stores a MISSION_ITEM_INT and what it
sends back (ArduPilot's AP_Mission packs commands into small integer fields and keeps only the
parameters a command uses; PX4 stores floats, radians for yaw, wrapped to [0, 2 pi)). They are
written from the autopilots' storage layout, independently of mission.py's tables.
"""

from __future__ import annotations

import dataclasses
import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from missionplan.vehicles import mission as M
from missionplan.vehicles import readback as R
from missionplan.errors import InputError
from missionplan.types import MissionItem, VehiclePose

HOME = dict(home_lat_deg=33.6400000, home_lon_deg=-117.8450000, home_alt_m=12.5)


def pose(**kw) -> VehiclePose:
    base = dict(name="uav1", sysid=1, sensor_kind="camera", cluster=0, x_enu_m=48.2, y_enu_m=56.9,
                heading_enu_rad=0.3, lat_deg=33.6405123, lon_deg=-117.8443456, alt_m=30.0,
                yaw_deg=72.8112, gimbal_pitch_deg=-45.3, cost=1.5)
    base.update(kw)
    return VehiclePose(**base)


def f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


def c_int(v: float, lo: int, hi: int) -> int:
    """A C float -> small integer field assignment (truncation), clamped for the model."""
    return 0 if math.isnan(v) else max(lo, min(hi, int(v)))


NAV_LOCATION = {16, 17, 19, 21, 22}


def ardupilot_download(items, *, home=(-353632621, 1491652374, 584.3)):
    out = []
    for it in items:
        if it.seq == 0:        # the vehicle reports its own home at seq 0
            out.append(MissionItem(0, 0, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, home[0], home[1], home[2]))
            continue
        p = [0.0, 0.0, 0.0, 0.0]
        x = y = 0
        z = 0.0
        frame = 0                                       # DO/CONDITION items come back in frame 0
        if it.command in NAV_LOCATION:
            frame, x, y = 3, it.x, it.y
            z = f32(round(it.z * 100) / 100.0)          # Location.alt is int32 centimetres
            if it.command in (16, 19, 22):
                p[0] = float(c_int(it.param1, 0, 65535))  # uint16 p1: hold / loiter time / pitch
            if it.command == 17:
                p[2] = abs(it.param3)
        elif it.command == 115:                         # Yaw_Command: float, float, int8, uint8
            p = [f32(it.param1), f32(it.param2), float(c_int(it.param3, -128, 127)),
                 float(c_int(it.param4, 0, 255))]
        elif it.command == 1000:                        # int8 pitch, int16 yaw, int8 rates, uint8 flags/id
            p = [float(c_int(it.param1, -128, 127)), float(c_int(it.param2, -32768, 32767)),
                 float(c_int(it.param3, -128, 127)), float(c_int(it.param4, -128, 127))]
            x, z = c_int(float(it.x), 0, 255), float(c_int(it.z, 0, 255))
        out.append(MissionItem(it.seq, frame, it.command, 0, 1, *p, x, y, z))
    return out


def px4_download(items, *, int_frames=True):
    """PX4's parse_mavlink_mission_item then format_mavlink_mission_item, per command."""
    out = []
    for it in items:
        p = [f32(v) for v in (it.param1, it.param2, it.param3, it.param4)]
        x, y, z, frame = it.x, it.y, f32(it.z), it.frame
        if frame != 2:                       # positions: only the fields PX4 keeps come back
            yaw_rad = math.radians(p[3])
            if math.isfinite(yaw_rad):       # wrap_2pi
                yaw_rad -= 2 * math.pi * math.floor(yaw_rad / (2 * math.pi))
            yaw_deg = f32(math.degrees(yaw_rad))
            back = [0.0, 0.0, 0.0, 0.0]
            if it.command == 16:
                back = [p[0], p[1], 0.0, yaw_deg]
            elif it.command == 17:
                back = [0.0, 0.0, p[2], yaw_deg]
            elif it.command == 19:           # time, force_heading, radius, exit xtrack flag
                back = [p[0], float(p[1] > 0), p[2], float(p[3] > 0)]
            elif it.command == 22:
                back = [0.0, 0.0, 0.0, yaw_deg]
            p = back
            frame = {3: 6, 0: 5}[frame] if int_frames else frame
        out.append(MissionItem(it.seq, frame, it.command, 1 if it.seq == 0 else 0, it.autocontinue, *p, x, y, z))
    return out


def replace(items, seq, **changes):
    items = list(items)
    items[seq] = dataclasses.replace(items[seq], **changes)
    return items


MISSIONS = [dict(), dict(hold_s=45.0), dict(gimbal_pitch_deg=None), dict(yaw_deg=359.99999),
            dict(yaw_deg=0.0001, gimbal_pitch_deg=-89.6), dict(alt_m=30.004, yaw_deg=180.0)]


def build(autopilot, kw):
    kw = dict(kw)
    hold = kw.pop("hold_s", None)
    return M.build_mission(pose(**kw), autopilot=autopilot, hold_s=hold, **HOME).items


@pytest.mark.parametrize("kw", MISSIONS)
def test_accepts_what_ardupilot_returns(kw):
    sent = build("ardupilot", kw)
    received = ardupilot_download(sent)
    assert received[0].x != sent[0].x                  # home really was replaced
    assert R.compare_readback(sent, received, "ardupilot") is None


@pytest.mark.parametrize("kw", MISSIONS)
@pytest.mark.parametrize("int_frames", [True, False])
def test_accepts_what_px4_returns(kw, int_frames):
    sent = build("px4", kw)
    received = px4_download(sent, int_frames=int_frames)
    assert R.compare_readback(sent, received, "px4") is None


def test_px4_yaw_wrap_is_accepted_modulo_360():
    sent = build("px4", dict(yaw_deg=359.9999))
    received = replace(px4_download(sent), 1, param4=0.00005)
    assert R.compare_readback(sent, received, "px4") is None
    received = replace(px4_download(sent), 1, param4=-0.00005 + 360.0)
    assert R.compare_readback(sent, received, "px4") is None


def test_autocontinue_raised_to_one_and_current_flags_are_accepted():
    sent = [dataclasses.replace(it, autocontinue=0) for it in build("px4", {})]
    received = [dataclasses.replace(it, autocontinue=1, current=0) for it in sent]
    assert R.compare_readback(sent, received, "px4") is None
    received = replace(sent, 2, autocontinue=0)
    sent2 = build("px4", {})
    assert "autocontinue" in R.compare_readback(sent2, replace(sent2, 2, autocontinue=0), "px4")


def test_ardupilot_unused_params_may_differ_but_used_ones_may_not():
    sent = build("ardupilot", {})
    received = ardupilot_download(sent)
    received = replace(received, 2, param4=123.0, param2=9.0)          # waypoint yaw / radius dropped
    assert R.compare_readback(sent, received, "ardupilot") is None
    assert R.compare_readback(sent, replace(received, 2, param1=3.0), "ardupilot") == \
        "seq 2 NAV_WAYPOINT param1: sent 0, received 3"


@pytest.mark.parametrize("autopilot", M.AUTOPILOTS)
def test_rejects_real_changes(autopilot):
    sent = build(autopilot, dict(hold_s=45.0))
    download = ardupilot_download if autopilot == "ardupilot" else px4_download
    good = download(sent)
    assert R.compare_readback(sent, good, autopilot) is None
    wp = next(it.seq for it in sent if it.command == M.MAV_CMD_NAV_WAYPOINT and it.seq > 0)
    yaw_seq, yaw_param = ((next(it.seq for it in sent if it.command == M.MAV_CMD_CONDITION_YAW), "param1")
                          if autopilot == "ardupilot" else (wp, "param4"))
    gimbal = next(it.seq for it in sent if it.command == M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW)
    loiter = next(it.seq for it in sent if it.command == M.MAV_CMD_NAV_LOITER_TIME)
    cases = [
        (replace(good, wp, x=good[wp].x + 1), f"seq {wp} NAV_WAYPOINT x (lat degE7)"),
        (replace(good, wp, y=good[wp].y - 1), f"seq {wp} NAV_WAYPOINT y (lon degE7)"),
        (replace(good, wp, z=good[wp].z + 0.02), f"seq {wp} NAV_WAYPOINT z (alt m)"),
        (replace(good, yaw_seq, **{yaw_param: getattr(good[yaw_seq], yaw_param) + 0.5}), f"seq {yaw_seq}"),
        (replace(good, gimbal, param1=good[gimbal].param1 + 1.0), f"seq {gimbal} DO_GIMBAL_MANAGER_PITCHYAW param1"),
        (replace(good, gimbal, x=0), f"seq {gimbal} DO_GIMBAL_MANAGER_PITCHYAW x"),
        (replace(good, loiter, param1=44.0), f"seq {loiter} NAV_LOITER_TIME param1"),
        (replace(good, wp, command=M.MAV_CMD_NAV_LOITER_UNLIM), f"seq {wp} command: sent NAV_WAYPOINT (16)"),
        (replace(good, wp, frame=M.MAV_FRAME_GLOBAL), f"seq {wp} NAV_WAYPOINT frame"),
        (replace(good, wp, mission_type=1), f"seq {wp} NAV_WAYPOINT mission_type"),
        (good[:-1], f"seq {len(good) - 1} NAV_RETURN_TO_LAUNCH missing"),
        (good + [dataclasses.replace(good[-1], seq=len(good))], f"seq {len(good)} NAV_RETURN_TO_LAUNCH not sent"),
        (good[:2] + good[3:], "seq 2"),
    ]
    for received, needle in cases:
        msg = R.compare_readback(sent, received, autopilot)
        assert msg is not None and msg.startswith(needle) and "\n" not in msg, (needle, msg)
    yaw_msg = R.compare_readback(sent, cases[3][0], autopilot)
    assert yaw_param in yaw_msg


def test_px4_nan_must_stay_nan_where_it_is_kept():
    sent = build("px4", {})
    received = replace(px4_download(sent), 0, param4=0.0)      # "keep heading" became "north"
    assert R.compare_readback(sent, received, "px4") == "seq 0 NAV_TAKEOFF param4: sent NaN, received 0"


def test_altitude_tolerance_is_one_centimetre():
    sent = build("px4", {})
    assert R.compare_readback(sent, replace(sent, 1, z=sent[1].z + 0.009), "px4") is None
    assert R.compare_readback(sent, replace(sent, 1, z=sent[1].z + 0.011), "px4") is not None


def test_ardupilot_home_is_ignored_but_must_be_present():
    sent = build("ardupilot", {})
    assert R.compare_readback(sent, replace(ardupilot_download(sent), 0, command=22, z=-5.0), "ardupilot") is None
    assert "missing" in R.compare_readback(sent, [], "ardupilot")
    assert R.compare_readback(sent, ardupilot_download(sent), "px4") is not None     # profile matters


def test_unknown_autopilot():
    with pytest.raises(InputError, match="unknown autopilot"):
        R.compare_readback([], [], "inav")


@given(lat=st.floats(-89.0, 89.0), lon=st.floats(-179.9, 179.9), alt=st.floats(1.0, 400.0),
       yaw=st.floats(-400.0, 400.0), pitch=st.none() | st.floats(-90.0, 0.0),
       hold=st.none() | st.floats(1.0, 600.0), autopilot=st.sampled_from(M.AUTOPILOTS))
@settings(max_examples=200, deadline=None)
def test_any_mission_survives_its_autopilot_model(lat, lon, alt, yaw, pitch, hold, autopilot):
    sent = M.build_mission(pose(lat_deg=lat, lon_deg=lon, alt_m=alt, yaw_deg=yaw, gimbal_pitch_deg=pitch),
                           autopilot=autopilot, hold_s=hold, **HOME).items
    received = ardupilot_download(sent) if autopilot == "ardupilot" else px4_download(sent)
    assert R.compare_readback(sent, received, autopilot) is None
