"""The simulated vehicle's mission protocol, driven by a tiny independent GCS over real UDP."""

from __future__ import annotations

import dataclasses
import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from sitl.mock_vehicle import MockVehicle

pytestmark = pytest.mark.timeout(60)

KEY = bytes(range(32))


def sem(items):
    """The fields a semantic comparison looks at."""
    return [(i.command, i.x, i.y, round(i.z, 2)) for i in items]


@pytest.fixture(params=["ardupilot", "px4"])
def autopilot(request):
    return request.param


def test_upload_download_clear_round_trip(autopilot, gcs_factory, helpers):
    items = helpers.deployment_mission(autopilot)
    with MockVehicle(1, autopilot=autopilot) as v:
        g = gcs_factory(v.address)
        res = g.upload(items)
        assert res["ack"] == M.MAV_MISSION_ACCEPTED, res
        assert [r[1] for r in res["requests"]] == list(range(len(items)))
        if autopilot == "ardupilot":
            assert {r[0] for r in res["requests"]} == {"MISSION_REQUEST"}
        else:       # PX4 starts in float mode, then follows the MISSION_ITEM_INT answers
            assert [r[0] for r in res["requests"]] == ["MISSION_REQUEST"] + \
                ["MISSION_REQUEST_INT"] * (len(items) - 1)
        assert v.mission == items
        down = g.download()
        assert down is not None and len(down) == len(items)
        # everything but ArduPilot's seq 0 (home) comes back at the same place
        first = 1 if autopilot == "ardupilot" else 0
        assert [(m.command, m.x, m.y) for m in down[first:]] == \
            [(i.command, i.x, i.y) for i in items[first:]]
        assert all(m.autocontinue == 1 for m in down)
        assert g.clear() == M.MAV_MISSION_ACCEPTED
        assert v.mission == []
        assert g.download() == []
        s = v.stats
        assert s["uploads_completed"] == 1 and s["items_received"] == len(items)
        assert s["handler_errors"] == 0 and s["bad_frames"] == 0


def test_legacy_mission_item_upload_and_download(autopilot, gcs_factory, helpers):
    items = [helpers.wp(0, 33.64, -117.84, 15.0, command=22),
             helpers.wp(1, 33.641, -117.841, 15.0)]
    with MockVehicle(2, autopilot=autopilot) as v:
        g = gcs_factory(v.address)
        g.send(g.mav.mission_count_encode(2, 1, 2, 0))
        for seq in range(2):
            req = g.wait({"MISSION_REQUEST", "MISSION_REQUEST_INT"}, 2.0)
            assert req is not None and req.seq == seq
            g.send(g.item_msg(items[seq], 2, legacy=True))
        ack = g.wait("MISSION_ACK", 2.0)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
        stored = v.mission
        # float32 degrees keep ~7 digits (< 1e-5 deg near 118 deg); stored as degE7 integers
        assert all(abs(s.x - i.x) <= 100 and abs(s.y - i.y) <= 100 for s, i in zip(stored, items))
        down = g.download(target=2, use_int=False)
        assert down is not None and [d.get_type() for d in down] == ["MISSION_ITEM"] * 2
        assert abs(down[1].x - 33.641) < 1e-5 and abs(down[1].y + 117.841) < 1e-5


def test_ardupilot_seq0_is_home_and_fields_rewritten(gcs_factory, helpers):
    h = helpers
    items = [h.wp(0, 10.0, 20.0, 99.0),                                 # placeholder: discarded
             h.wp(1, 33.6405, -117.8443, 12.345, command=22, frame=6, p4=77.0),
             h.wp(2, 33.6406, -117.8442, 20.0, frame=6, p1=2.7, p2=3.0, p3=4.0, p4=123.0,
                  autocontinue=0),
             h.do(3, 115, p1=250.0, p2=30.0, p3=1.0, p4=0.0, frame=2),
             h.do(4, 1000, p1=-45.6, p2=10.0, frame=2, x=12, y=34, z=0.0),
             h.wp(5, 33.6406, -117.8442, 20.0, command=19, p1=30.0, p3=0.0, frame=3),
             h.wp(6, 33.6406, -117.8442, 20.0, command=17, p3=-5.0, p1=9.0, frame=3)]
    with MockVehicle(1, autopilot="ardupilot", home_lat_deg=33.6405, home_lon_deg=-117.8443,
                     home_alt_m=11.5, speedup=5.0, ready_after_s=8.0) as v:
        g = gcs_factory(v.address)
        assert g.upload(items)["ack"] == M.MAV_MISSION_ACCEPTED
        early = g.download()                       # before home is set: seq 0 is all zeros
        assert (early[0].x, early[0].y, early[0].z) == (0, 0, 0.0)
        assert g.wait("HOME_POSITION", 3.0) is not None
        down = g.download()
        assert down is not None and len(down) == 7
        home = down[0]
        assert (home.command, home.frame, home.x, home.y) == (16, 0, 336405000, -1178443000)
        assert home.z == pytest.approx(11.5)
        to = down[1]
        assert (to.frame, to.param4) == (3, 0.0) and to.z == pytest.approx(12.34, abs=1e-4)
        w = down[2]
        assert (w.frame, w.param1, w.param2, w.param3, w.param4, w.autocontinue) == \
            (3, 2.0, 0.0, 0.0, 0.0, 1)
        yaw = down[3]
        assert (yaw.frame, yaw.param1, yaw.param2, yaw.param3, yaw.x, yaw.y) == \
            (0, 250.0, 30.0, 1.0, 0, 0)
        gim = down[4]
        assert (gim.frame, gim.param1, gim.param2, gim.x, gim.y) == (0, -45.0, 10.0, 12, 0)
        lt = down[5]
        assert (lt.param1, lt.param3, lt.param4) == (30.0, 1.0, 0.0)
        lu = down[6]
        assert (lu.param1, lu.param3) == (0.0, -5.0)
        # what was uploaded is kept as received
        assert v.mission[0] == items[0] and v.mission[2].param4 == 123.0


def test_px4_wraps_yaw_and_reports_int_frames(gcs_factory, helpers):
    h = helpers
    items = [h.wp(0, 33.6405, -117.8443, 20.0, command=22, p4=-90.0),
             h.wp(1, 33.6406, -117.8442, 20.0, p1=1.0, p2=2.0, p3=3.0, p4=450.0),
             h.do(2, 1000, p1=-45.6, p2=float("nan")),
             h.wp(3, 33.6406, -117.8442, 20.0, command=17, p4=359.5, autocontinue=0)]
    with MockVehicle(1, autopilot="px4") as v:
        g = gcs_factory(v.address)
        assert g.upload(items)["ack"] == M.MAV_MISSION_ACCEPTED
        down = g.download()
        assert [d.frame for d in down] == [6, 6, 2, 6]
        assert down[0].param4 == pytest.approx(270.0, abs=1e-3)
        assert (down[1].param1, down[1].param2, down[1].param3) == (1.0, 2.0, 0.0)
        assert down[1].param4 == pytest.approx(90.0, abs=1e-3)
        assert down[2].param1 == pytest.approx(-45.6, abs=1e-4) and math.isnan(down[2].param2)
        assert down[3].param4 == pytest.approx(359.5, abs=1e-3) and down[3].autocontinue == 0
        legacy = g.download(use_int=False)
        assert [d.frame for d in legacy] == [3, 3, 2, 3]


def test_failed_upload_px4_keeps_old_mission_ardupilot_truncates(autopilot, gcs_factory,
                                                                  helpers):
    h = helpers
    old = [h.wp(i, 33.64 + i * 1e-4, -117.84, 20.0 + i) for i in range(5)]
    new = [h.wp(i, 33.65 + i * 1e-4, -117.85, 30.0 + i) for i in range(4)]
    new[2] = h.do(2, 31337)                                   # not a MAV_CMD anyone knows
    with MockVehicle(1, autopilot=autopilot) as v:
        g = gcs_factory(v.address)
        assert g.upload(old)["ack"] == M.MAV_MISSION_ACCEPTED
        res = g.upload(new)
        assert res["ack"] == M.MAV_MISSION_UNSUPPORTED
        if autopilot == "px4":
            assert v.mission == old
        else:
            # truncated to the new count on MISSION_COUNT, then overwritten item by item
            assert v.mission == [new[0], new[1], old[2], old[3]]
        assert v.stats["uploads_failed"] == 1


def test_truncate_on_count_can_be_switched(gcs_factory, helpers):
    h = helpers
    old = [h.wp(i, 33.64, -117.84, 20.0 + i) for i in range(3)]
    bad = [h.wp(0, 33.7, -117.8, 5.0), h.do(1, 31337)]
    with MockVehicle(1, autopilot="ardupilot", truncate_on_count=False) as v:
        g = gcs_factory(v.address)
        assert g.upload(old)["ack"] == M.MAV_MISSION_ACCEPTED
        assert g.upload(bad)["ack"] == M.MAV_MISSION_UNSUPPORTED
        assert v.mission == old
    with MockVehicle(1, autopilot="px4", truncate_on_count=True) as v:
        g = gcs_factory(v.address)
        assert g.upload(old)["ack"] == M.MAV_MISSION_ACCEPTED
        assert g.upload(bad)["ack"] == M.MAV_MISSION_UNSUPPORTED
        assert v.mission == [bad[0], old[1]]       # truncated to 2, item 0 overwritten


def test_no_space_right_after_boot(autopilot, gcs_factory, helpers):
    items = helpers.deployment_mission(autopilot)
    with MockVehicle(1, autopilot=autopilot, boot_no_space_s=0.6) as v:
        g = gcs_factory(v.address)
        g.send(g.mav.mission_count_encode(1, 1, len(items), 0))
        ack = g.wait("MISSION_ACK", 1.0)
        assert ack is not None and ack.type == M.MAV_MISSION_NO_SPACE
        time.sleep(0.7)
        assert g.upload(items)["ack"] == M.MAV_MISSION_ACCEPTED


def test_count_limit_is_no_space(autopilot, gcs_factory, helpers):
    with MockVehicle(1, autopilot=autopilot, max_items=5) as v:
        g = gcs_factory(v.address)
        items = [helpers.wp(i, 33.64, -117.84, 20.0) for i in range(6)]
        assert g.upload(items)["ack"] == M.MAV_MISSION_NO_SPACE
        assert g.upload(items[:5])["ack"] == M.MAV_MISSION_ACCEPTED


def test_duplicate_item_ardupilot_nacks_invalid_sequence_and_carries_on(gcs_factory, helpers):
    items = [helpers.wp(i, 33.64, -117.84, 20.0 + i) for i in range(3)]
    with MockVehicle(1, autopilot="ardupilot") as v:
        g = gcs_factory(v.address)
        g.send(g.mav.mission_count_encode(1, 1, 3, 0))
        assert g.wait("MISSION_REQUEST", 1.0).seq == 0
        g.send(g.item_msg(items[0], 1))
        assert g.wait("MISSION_REQUEST", 1.0).seq == 1
        g.send(g.item_msg(items[0], 1))                      # duplicate of seq 0
        nack = g.wait("MISSION_ACK", 1.0)
        assert nack is not None and nack.type == M.MAV_MISSION_INVALID_SEQUENCE
        g.send(g.item_msg(items[1], 1))
        assert g.wait("MISSION_REQUEST", 1.0, cond=lambda m: m.seq == 2) is not None
        g.send(g.item_msg(items[2], 1))
        ack = g.wait("MISSION_ACK", 1.0)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
        assert v.mission == items


def test_duplicate_item_px4_is_ignored(gcs_factory, helpers):
    items = [helpers.wp(i, 33.64, -117.84, 20.0 + i) for i in range(2)]
    with MockVehicle(1, autopilot="px4") as v:
        g = gcs_factory(v.address)
        g.send(g.mav.mission_count_encode(1, 1, 2, 0))
        assert g.wait("MISSION_REQUEST", 1.0).seq == 0      # float mode until an ITEM_INT
        g.send(g.item_msg(items[0], 1))
        assert g.wait("MISSION_REQUEST_INT", 1.0).seq == 1
        g.send(g.item_msg(items[0], 1))
        assert g.wait("MISSION_ACK", 0.15) is None          # PX4 says nothing
        g.send(g.item_msg(items[1], 1))
        ack = g.wait("MISSION_ACK", 1.0)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
        assert v.mission == items


def test_vehicle_re_requests_on_its_own_timeout(autopilot, gcs_factory, helpers):
    with MockVehicle(1, autopilot=autopilot) as v:
        g = gcs_factory(v.address)
        g.send(g.mav.mission_count_encode(1, 1, 2, 0))
        reqs = []
        end = time.monotonic() + 1.3
        while time.monotonic() < end:
            m = g.wait({"MISSION_REQUEST", "MISSION_REQUEST_INT"}, 0.1)
            if m is not None:
                reqs.append((time.monotonic(), m.seq))
        assert all(seq == 0 for _, seq in reqs)
        assert len(reqs) >= 2, reqs                 # ArduPilot 1.0 s, PX4 0.25 s
        assert v.stats["rerequests"] >= 1


def test_px4_rejects_condition_yaw(gcs_factory, helpers):
    h = helpers
    old = helpers.deployment_mission("px4")
    bad = [h.wp(0, 33.64, -117.84, 20.0, command=22), h.do(1, 115, p1=90.0),
           h.wp(2, 33.64, -117.84, 20.0, command=17)]
    with MockVehicle(1, autopilot="px4") as v:
        g = gcs_factory(v.address)
        assert g.upload(old)["ack"] == M.MAV_MISSION_ACCEPTED
        assert g.upload(bad)["ack"] == M.MAV_MISSION_UNSUPPORTED
        assert v.mission == old
    with MockVehicle(1, autopilot="ardupilot") as v:          # ArduPilot takes it
        g = gcs_factory(v.address)
        ap = [h.wp(0, 33.64, -117.84, 0.0)] + [dataclasses.replace(i, seq=i.seq + 1) for i in bad]
        assert g.upload(ap)["ack"] == M.MAV_MISSION_ACCEPTED


@pytest.mark.parametrize("autopilot,item,result", [
    ("ardupilot", dict(command=16, frame=1), M.MAV_MISSION_UNSUPPORTED_FRAME),
    ("px4", dict(command=16, frame=1), M.MAV_MISSION_UNSUPPORTED_FRAME),
    ("px4", dict(command=16, frame=2), M.MAV_MISSION_UNSUPPORTED),       # nav item in MISSION
    ("px4", dict(command=20, frame=3), M.MAV_MISSION_UNSUPPORTED),       # RTL wants frame 2
    ("ardupilot", dict(command=4242), M.MAV_MISSION_UNSUPPORTED),
    ("px4", dict(command=4242), M.MAV_MISSION_UNSUPPORTED),
    ("ardupilot", dict(command=115, frame=2, p1=float("nan")), M.MAV_MISSION_INVALID_PARAM1),
    ("ardupilot", dict(command=16, p2=float("nan")), M.MAV_MISSION_INVALID_PARAM2),
    ("ardupilot", dict(command=16, p3=float("inf")), M.MAV_MISSION_INVALID_PARAM3),
    ("ardupilot", dict(command=1000, frame=2, p4=float("nan")), M.MAV_MISSION_INVALID_PARAM4),
    ("ardupilot", dict(command=16, p4=float("nan")), M.MAV_MISSION_ACCEPTED),
    ("ardupilot", dict(command=16, lat=95.0), M.MAV_MISSION_INVALID_PARAM5_X),
    ("ardupilot", dict(command=16, alt=float("nan")), M.MAV_MISSION_INVALID_PARAM7),
    ("px4", dict(command=16, p4=float("nan")), M.MAV_MISSION_ACCEPTED),
])
def test_item_validation(autopilot, item, result, gcs_factory, helpers):
    kw = dict(item)
    lat, alt = kw.pop("lat", 33.64), kw.pop("alt", 20.0)
    cmd, frame = kw.pop("command"), kw.pop("frame", 3)
    bad = helpers.wp(1, lat, -117.84, alt, command=cmd, frame=frame, **kw)
    items = [helpers.wp(0, 33.64, -117.84, 20.0), bad]
    with MockVehicle(1, autopilot=autopilot) as v:
        g = gcs_factory(v.address)
        assert g.upload(items)["ack"] == result


def test_lost_final_ack_profiles(autopilot, gcs_factory, helpers):
    from sitl.faults import FaultConfig

    items = helpers.deployment_mission(autopilot)
    with MockVehicle(1, autopilot=autopilot, faults=FaultConfig(seed=3, lose_final_ack=True)) as v:
        g = gcs_factory(v.address)
        g.send(g.mav.mission_count_encode(1, 1, len(items), 0))
        for seq in range(len(items)):
            req = g.wait({"MISSION_REQUEST", "MISSION_REQUEST_INT"}, 1.0,
                         cond=lambda m, s=seq: m.seq == s)
            assert req is not None
            g.send(g.item_msg(items[seq], 1))
        assert g.wait("MISSION_ACK", 0.5) is None                 # the final ACK is lost
        g.send(g.item_msg(items[-1], 1))                           # GCS re-sends the last item
        ack = g.wait("MISSION_ACK", 1.0)
        assert ack is not None
        # PX4 answers the duplicate with ACCEPTED; ArduPilot is no longer receiving: ERROR.
        want = M.MAV_MISSION_ACCEPTED if autopilot == "px4" else M.MAV_MISSION_ERROR
        assert ack.type == want
        assert v.mission == items                                  # a read-back decides
        assert v.stats["final_acks_lost"] == 1


def test_set_current_and_partial_write(gcs_factory, helpers):
    items = [helpers.wp(i, 33.64, -117.84, 20.0 + i) for i in range(4)]
    with MockVehicle(1, autopilot="ardupilot") as v:
        g = gcs_factory(v.address)
        assert g.upload(items)["ack"] == M.MAV_MISSION_ACCEPTED
        g.flush()
        g.send(g.mav.mission_set_current_encode(1, 1, 2))
        cur = g.wait("MISSION_CURRENT", 2.0, cond=lambda m: m.seq == 2)
        assert cur is not None and cur.total == 3
        repl = helpers.wp(3, 33.65, -117.85, 42.0)
        g.send(g.mav.mission_write_partial_list_encode(1, 1, 3, 3, 0))
        req = g.wait("MISSION_REQUEST", 1.0)
        assert req is not None and req.seq == 3
        g.send(g.item_msg(repl, 1))
        ack = g.wait("MISSION_ACK", 1.0)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
        assert v.mission == items[:3] + [repl]
        g.send(g.mav.mission_write_partial_list_encode(1, 1, 3, 9, 0))
        assert g.wait("MISSION_ACK", 1.0).type == M.MAV_MISSION_ERROR
    with MockVehicle(1, autopilot="px4") as v:
        g = gcs_factory(v.address)
        assert g.upload(items)["ack"] == M.MAV_MISSION_ACCEPTED
        g.send(g.mav.mission_write_partial_list_encode(1, 1, 3, 3, 0))
        assert g.wait({"MISSION_REQUEST_INT", "MISSION_ACK"}, 0.3) is None
        g.send(g.mav.mission_set_current_encode(1, 1, 1))
        assert g.wait("MISSION_CURRENT", 2.0, cond=lambda m: m.seq == 1) is not None


def test_heartbeat_profile_and_vehicle_initiated_link(gcs_factory):
    listener = gcs_factory(None)                      # a GCS that only listens (udpin)
    with MockVehicle(7, autopilot="px4", gcs=("127.0.0.1", listener.port)) as v:
        hb = listener.wait("HEARTBEAT", 2.5)
        assert hb is not None and hb.get_srcSystem() == 7
        assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4)
        assert (hb.custom_mode >> 16) & 0xFF == 4 and hb.custom_mode >> 24 == 3   # AUTO.LOITER
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        # the listener answers on the address the vehicle wrote from
        listener.send(listener.mav.mission_request_list_encode(7, 1, 0))
        cnt = listener.wait("MISSION_COUNT", 2.0)
        assert cnt is not None and cnt.count == 0
    with MockVehicle(3, autopilot="ardupilot") as v:
        g = gcs_factory(v.address)
        g.send(g.mav.heartbeat_encode(6, 8, 0, 0, 0))
        hb = g.wait("HEARTBEAT", 2.5)
        assert (hb.autopilot, hb.custom_mode, hb.base_mode) == \
            (M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 81)


def test_several_gcs_peers_and_other_sysids(gcs_factory, helpers):
    items = helpers.deployment_mission("px4")
    with MockVehicle(4, autopilot="px4") as v:
        a, b = gcs_factory(v.address, sysid=255), gcs_factory(v.address, sysid=254)
        b.send(b.mav.heartbeat_encode(6, 8, 0, 0, 0))
        assert a.upload(items, target=4)["ack"] == M.MAV_MISSION_ACCEPTED
        assert b.wait("HEARTBEAT", 2.5) is not None                 # b hears the vehicle too
        down = b.download(target=4)
        assert down is not None and len(down) == len(items)
        # a clear for another sysid does nothing
        a.send(a.mav.mission_clear_all_encode(9, 1, 0))
        assert a.wait("MISSION_ACK", 0.3) is None
        assert v.mission == items and v.stats["ignored_other_sysid"] == 1


def test_signing_accepts_signed_and_rejects_others(autopilot, gcs_factory, helpers):
    items = helpers.deployment_mission(autopilot)
    with MockVehicle(1, autopilot=autopilot, signing_key=KEY) as v:
        good = gcs_factory(v.address, signing_key=KEY)
        res = good.upload(items)
        assert res["ack"] == M.MAV_MISSION_ACCEPTED
        assert all(m._signed for m in good.received), "every vehicle frame must be signed"
        unsigned = gcs_factory(v.address)
        unsigned.send(unsigned.mav.mission_clear_all_encode(1, 1, 0))
        wrong = gcs_factory(v.address, signing_key=bytes(32))
        wrong.send(wrong.mav.mission_clear_all_encode(1, 1, 0))
        time.sleep(0.3)
        assert v.mission == items
        assert v.stats["bad_signature"] >= 2
        assert good.clear() == M.MAV_MISSION_ACCEPTED
        assert v.mission == []
