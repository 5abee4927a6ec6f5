"""Fleet upload against faulty mock vehicles (seeded loss, lost ACKs, NO_SPACE, NACKs, dead
and slow vehicles), on real loopback sockets."""

from __future__ import annotations

import time

import pytest

from missionplan.vehicles.mission import build_mission
from missionplan.vehicles.readback import compare_readback
from missionplan import operations as ops
from missionplan.types import NullSink, VehiclePose
from missionplan.vehicles.upload import TransferSettings, format_result
from sitl.faults import FaultConfig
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


@pytest.mark.slow
@pytest.mark.parametrize("seed", [11, 12, 13])
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_lossy_link_upload_still_verified(vehicles, seed, autopilot):
    faults = FaultConfig(seed=seed, drop_rx=0.2, drop_tx=0.2, duplicate=0.05, reorder=0.05,
                         delay_s=(0.0, 0.01))
    v = vehicles(1, autopilot, faults=faults)
    m = mission_for(1, autopilot)
    (r,) = upload([m], v.connection_string, settings=FAST)
    assert r.ok and r.verified, f"seed {seed}: {format_result(r)}"
    assert holds(v, m) is None, f"seed {seed}: {holds(v, m)}"


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_lost_final_ack_is_decided_by_read_back(vehicles, autopilot):
    v = vehicles(1, autopilot, faults=FaultConfig(seed=5, lose_final_ack=True))
    m = mission_for(1, autopilot)
    sink = Sink()
    (r,) = upload([m], v.connection_string, recorder=sink, settings=FAST)
    assert r.ok and r.verified and r.retries >= 1, format_result(r)
    assert holds(v, m) is None
    codes = [p["code"] for p in sink.of("transfer") if p["phase"] == "upload"]
    assert codes[0] in ("ACK_LOST", "SUCCESS"), codes


@pytest.mark.slow
def test_no_space_right_after_boot_is_retried(vehicles):
    v = vehicles(1, "ardupilot", boot_no_space_s=3.0)
    m = mission_for(1, "ardupilot")
    sink = Sink()
    (r,) = upload([m], v.connection_string, recorder=sink)
    assert r.ok and r.verified, format_result(r)
    assert "NO_SPACE" in [p["result"] for p in sink.of("mission_ack")]


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_nacked_upload_is_never_reported_as_success(vehicles, autopilot):
    v = vehicles(1, autopilot, faults=FaultConfig(seed=3, nack_item_prob=1.0))
    new = mission_for(1, autopilot, yaw_deg=200.0)
    (r,) = upload([new], v.connection_string, settings=FAST)
    assert not r.ok and not r.verified
    assert "uav1" in r.error and "sysid 1" in r.error and "ERROR" in r.error, r.error
    assert "\n" not in r.error
    assert holds(v, new) is not None


@pytest.mark.slow
def test_dead_vehicle_fails_with_exact_message_and_does_not_hold_others_up():
    fleet = MockFleet(2, shared_port=True, autopilot=["px4", "ardupilot"])
    with fleet:
        conn = fleet.connection_strings()[1]
        missions = [mission_for(1, "px4"), mission_for(2, "ardupilot"),
                    mission_for(3, "px4")]
        done_at = {}
        t0 = time.monotonic()
        results = upload(
            missions, conn, heartbeat_timeout_s=2.0,
            progress=lambda v, t: done_at.setdefault(v.sysid, time.monotonic() - t0)
            if t.startswith("uploaded") or "FAILED" in t else None)
        wall = time.monotonic() - t0
    ok, dead = results[:2], results[2]
    assert all(r.ok and r.verified for r in ok), [format_result(r) for r in ok]
    # The message word for word (a short timeout here; the default is checked below).
    assert not dead.ok and dead.error == f"no heartbeat from sysid 3 on {conn} within 2 s"
    assert ops.LinkOptions().heartbeat_timeout_s == 10.0
    # The live vehicles finished (and said so) before the dead one was given up, and that one
    # only after the whole timeout. Order and lower bounds only: an upper bound on wall time
    # fails on a busy machine.
    assert max(done_at[1], done_at[2]) < done_at[3] and done_at[3] >= 2.0, done_at
    assert max(r.elapsed_s for r in ok) < dead.elapsed_s and dead.elapsed_s >= 2.0
    assert wall >= done_at[3]


@pytest.mark.slow
def test_slow_vehicle_does_not_hold_up_a_fast_one(vehicles):
    fast_v = vehicles(1, "px4")
    slow_v = vehicles(2, "px4", faults=FaultConfig(seed=9, delay_s=(0.15, 0.2)))
    conns = {1: fast_v.connection_string, 2: slow_v.connection_string}
    fast, slow = upload([mission_for(1, "px4"), mission_for(2, "px4")], conns)
    assert fast.ok and slow.ok, (format_result(fast), format_result(slow))
    assert fast.elapsed_s < slow.elapsed_s
    assert holds(fast_v, mission_for(1, "px4")) is None
    assert holds(slow_v, mission_for(2, "px4")) is None


def test_truncate_on_count_with_nack_leaves_a_failure_not_a_success(vehicles):
    v = vehicles(1, "ardupilot", truncate_on_count=True,
                 faults=FaultConfig(seed=21, nack_item_prob=0.5))
    m = mission_for(1, "ardupilot")
    (r,) = upload([m], v.connection_string, settings=FAST)
    assert r.ok == (holds(v, m) is None), format_result(r)
