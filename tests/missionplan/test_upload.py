"""Fleet upload, download and clear on real loopback sockets against the mock vehicles."""

from __future__ import annotations

import re

import pytest

from missionplan.errors import LinkError, TransferError
from missionplan.vehicles.mission import build_mission
from missionplan.vehicles.readback import compare_readback
from missionplan import operations as ops
from missionplan.types import NullSink, VehiclePose
from missionplan.vehicles.upload import TransferSettings, format_result
from sitl.fleet import MockFleet
from sitl.mock_vehicle import MockVehicle

pytestmark = pytest.mark.timeout(120)

FAST = TransferSettings(timeout_s=0.5, item_timeout_s=0.1)


class Sink(NullSink):
    def __init__(self) -> None:
        self.frames: list[tuple] = []
        self.events: list[tuple[str, dict]] = []

    def frame(self, direction, sysid, raw, msg_name, fields, time_ns):
        self.frames.append((direction, sysid, msg_name, dict(fields)))

    def event(self, topic, payload, time_ns=None):
        self.events.append((topic, dict(payload)))

    def of(self, topic):
        return [p for t, p in self.events if t == topic]


def upload(missions, connections, *, recorder=None, progress=None, settings=None, **options):
    """Built missions uploaded as a user uploads them: through the façade's ground station."""
    options = ops.LinkOptions(transfer=settings, **options)
    with ops.GroundStation(connections, options=options, recorder=recorder, progress=progress) as gs:
        return gs.upload(missions)


def mission_for(sysid: int, autopilot: str, *, yaw_deg: float = 123.0, hold_s=None):
    pose = VehiclePose(f"uav{sysid}", sysid, "camera", 0, 0.0, 0.0, 0.0,
                       47.3977 + 0.0002 * sysid, 8.5455 + 0.0001 * sysid, 25.0 + sysid,
                       yaw_deg, -45.0, 1.0, autopilot=autopilot)
    return build_mission(pose, autopilot=autopilot, home_lat_deg=47.3970, home_lon_deg=8.5450,
                         hold_s=hold_s)


def holds(vehicle, mission) -> str | None:
    """None when the mock vehicle's stored mission is ``mission`` (semantically)."""
    return compare_readback(mission.items, list(vehicle.mission), mission.autopilot)


@pytest.fixture
def vehicles():
    started = []

    def make(sysid, autopilot="ardupilot", **kw):
        v = MockVehicle(sysid, autopilot=autopilot, **kw)
        v.start()
        started.append(v)
        return v

    yield make
    for v in started:
        v.stop()


@pytest.mark.parametrize("hold_s", [None, 30])
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_single_vehicle_upload_is_verified_and_stored(vehicles, autopilot, hold_s):
    v = vehicles(1, autopilot)
    m = mission_for(1, autopilot, hold_s=hold_s)
    sink = Sink()
    (r,) = upload([m], v.connection_string, recorder=sink, heartbeat_timeout_s=10)
    assert r.ok and r.verified and r.error is None and r.items == len(m.items), r
    assert holds(v, m) is None
    line = format_result(r)
    assert re.fullmatch(rf"uav1 sysid 1: ok, {len(m.items)} items, (1 retry|(0|[2-9]|\d\d+) retries), "
                        r"\d+\.\d\d s, verified", line), line
    acks_rx = [f for f in sink.frames if f[0] == "rx" and f[2] == "MISSION_ACK"]
    assert len(sink.of("mission_ack")) == len(acks_rx) >= 1
    assert sink.of("mission_ack")[0]["result"] == "ACCEPTED"
    (res,) = sink.of("upload_result")
    assert res["ok"] and res["verified"] and res["sysid"] == 1 and res["autopilot"] == autopilot
    # Every frame we sent is in the sink, addressed to the vehicle (or broadcast heartbeats).
    assert {f[2] for f in sink.frames if f[0] == "tx"} >= {"MISSION_COUNT", "MISSION_ITEM_INT",
                                                          "MISSION_REQUEST_LIST", "HEARTBEAT"}


@pytest.mark.parametrize("shared_port", [True, False])
def test_fleet_both_profiles_shared_or_own_ports(shared_port):
    fleet = MockFleet(4, shared_port=shared_port,
                      autopilot=["ardupilot", "px4", "ardupilot", "px4"])
    with fleet:
        conns = fleet.connection_strings()
        assert (len(set(conns.values())) == 1) == shared_port
        missions = [mission_for(s, fleet.vehicle(s).autopilot) for s in sorted(conns)]
        progress = []
        results = upload(missions, conns, progress=lambda v, t: progress.append((v.sysid, t)))
        assert [r.sysid for r in results] == [m.sysid for m in missions]
        assert all(r.ok and r.verified for r in results), [format_result(r) for r in results]
        for m in missions:
            assert holds(fleet.vehicle(m.sysid), m) is None
        assert {s for s, _ in progress} == set(conns)
        assert any("verified" in t for _, t in progress)


@pytest.mark.slow
def test_signing_end_to_end_and_refusals(vehicles, tmp_path):
    key = bytes(range(1, 33))
    v = vehicles(1, "px4", signing_key=key)
    m = mission_for(1, "px4")
    sink = Sink()
    (r,) = upload([m], v.connection_string, signing_key=key, recorder=sink)
    assert r.ok and r.verified, format_result(r)
    assert holds(v, m) is None
    # Without our key the vehicle ignores us; with a wrong key we ignore the vehicle.
    (r,) = upload([mission_for(1, "px4", yaw_deg=1.0)], v.connection_string,
                        heartbeat_timeout_s=1.5, settings=FAST)
    assert not r.ok and "sysid 1" in r.error
    assert holds(v, m) is None
    (r,) = upload([mission_for(1, "px4", yaw_deg=2.0)], v.connection_string,
                        signing_key=b"\x07" * 32, heartbeat_timeout_s=1.5, settings=FAST)
    assert not r.ok and r.error.startswith("no heartbeat from sysid 1")
    assert holds(v, m) is None
    # An unsigned vehicle is not trusted by a signing uploader.
    u = vehicles(2, "px4")
    (r,) = upload([mission_for(2, "px4")], u.connection_string, signing_key=key,
                        heartbeat_timeout_s=1.5)
    assert r.error == (f"no heartbeat from sysid 2 on {u.connection_string} within 1.5 s: its "
                       "heartbeats arrive unsigned and are refused (check --signing-key: both ends "
                       "need the same key)")


def test_download_clear_and_detect(vehicles):
    v = vehicles(4, "px4")
    m = mission_for(4, "px4")
    with ops.GroundStation(v.connection_string, vehicles=[m]) as gs:
        assert gs.detect_autopilots() == {"uav4": "px4"}
    (r,) = upload([m], v.connection_string)
    assert r.ok
    got = ops.download(v.connection_string, 4)
    assert got.autopilot == "px4" and compare_readback(m.items, list(got.items), "px4") is None
    ops.clear(v.connection_string, 4)
    assert ops.download(v.connection_string, 4).items == ()
    with pytest.raises(LinkError, match="no heartbeat from sysid 9"):
        ops.download(v.connection_string, 9, options=ops.LinkOptions(heartbeat_timeout_s=1))


def test_profile_mismatch_is_refused_before_upload(vehicles):
    v = vehicles(1, "px4")
    (r,) = upload([mission_for(1, "ardupilot")], v.connection_string)
    assert not r.ok and "reports a px4 autopilot but its mission was built for ardupilot" in r.error
    v = vehicles(2, "ardupilot")
    (r,) = upload([mission_for(2, "px4")], v.connection_string)
    assert not r.ok and "(sysid 2) reports an ardupilot autopilot but its mission was built for px4" in r.error


def test_result_lines_count_in_the_singular():
    from missionplan.types import UploadResult

    assert format_result(UploadResult("uav1", 1, True, 1, 1, 0.5, True)) == \
        "uav1 sysid 1: ok, 1 item, 1 retry, 0.50 s, verified"
    assert format_result(UploadResult("uav1", 1, True, 6, 2, 0.5, True)) == \
        "uav1 sysid 1: ok, 6 items, 2 retries, 0.50 s, verified"


def test_duplicate_sysids_and_missing_connection():
    with pytest.raises(TransferError, match="two missions for sysid 1"):
        upload([mission_for(1, "px4"), mission_for(1, "px4")], "udpout:127.0.0.1:9")
    (r,) = upload([mission_for(5, "px4")], {6: "udpout:127.0.0.1:9"})
    assert not r.ok and "no connection given for sysid 5" in r.error
    (r,) = upload([mission_for(5, "px4")], "bogus:/dev/null")
    assert not r.ok and "bad connection string" in r.error
