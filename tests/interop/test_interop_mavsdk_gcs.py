"""MAVSDK as the ground station (mission_raw) uploads to and downloads from our mock vehicle,
and agrees with our own downloader about what the vehicle holds."""

from __future__ import annotations

import pytest

from missionplan.vehicles.mission import build_mission
from missionplan.vehicles.readback import compare_readback
from missionplan import operations as ops
from missionplan.types import VehiclePose
from sitl import mock_vehicle as mock

pytestmark = [pytest.mark.interop, pytest.mark.slow, pytest.mark.timeout(120)]


def _mission(sysid: int, autopilot: str, yaw_deg: float):
    pose = VehiclePose(f"uav{sysid}", sysid, "camera", 0, 0.0, 0.0, 0.0, 47.3977, 8.5455, 35.0,
                       yaw_deg, -30.0, 1.0)
    return build_mission(pose, autopilot=autopilot, home_lat_deg=47.397, home_lon_deg=8.545)


def _to_mavsdk(items):
    from mavsdk.plugins.mission_raw import MissionItem as RawItem

    return [RawItem(seq=i.seq, frame=i.frame, command=i.command, current=i.current,
                    autocontinue=i.autocontinue, param1=i.param1, param2=i.param2,
                    param3=i.param3, param4=i.param4, x=i.x, y=i.y, z=i.z,
                    mission_type=i.mission_type) for i in items]


def _from_mavsdk(raw):
    from missionplan.types import MissionItem

    return [MissionItem(seq=r.seq, frame=r.frame, command=r.command, current=r.current,
                        autocontinue=r.autocontinue, param1=r.param1, param2=r.param2,
                        param3=r.param3, param4=r.param4, x=r.x, y=r.y, z=r.z,
                        mission_type=r.mission_type) for r in raw]


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_mavsdk_uploads_to_and_downloads_from_our_mock(mavsdk_gcs, item_equal, autopilot):
    from mavsdk.plugins.mission_raw import MissionRaw

    with mock.MockVehicle(7, autopilot=autopilot) as vehicle:
        url = vehicle.connection_string.replace("udpout:", "udpout://", 1)
        system = mavsdk_gcs(url, 7)
        raw = MissionRaw(system)
        sent = _mission(7, autopilot, 250.0)
        raw.upload_mission(_to_mavsdk(sent.items))          # raises MissionRawError on failure
        assert compare_readback(sent.items, vehicle.mission, autopilot) is None
        theirs = _from_mavsdk(raw.download_mission())
        assert compare_readback(sent.items, theirs, autopilot) is None
        # Our downloader reads the very same items MAVSDK read.
        ours = ops.download(vehicle.connection_string, 7).items
        assert len(ours) == len(theirs)
        assert all(item_equal(a, b) for a, b in zip(ours, theirs)), (ours, theirs)
        assert all(item_equal(a, b) for a, b in zip(ours, vehicle.mission_as_downloaded()))


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_mavsdk_downloads_what_our_uploader_put_there(mavsdk_gcs, item_equal, autopilot):
    from mavsdk.plugins.mission_raw import MissionRaw

    with mock.MockVehicle(8, autopilot=autopilot) as vehicle:
        sent = _mission(8, autopilot, 33.0)
        with ops.GroundStation(vehicle.connection_string) as gs:
            (r,) = gs.upload([sent])
        assert r.ok and r.verified, r
        url = vehicle.connection_string.replace("udpout:", "udpout://", 1)
        theirs = _from_mavsdk(MissionRaw(mavsdk_gcs(url, 8)).download_mission())
        assert compare_readback(sent.items, theirs, autopilot) is None
