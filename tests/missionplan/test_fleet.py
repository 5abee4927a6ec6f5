import pytest

from missionplan.errors import FleetError
from missionplan.planning.fleet import default_fleet, read_fleet

GOOD = """
autopilot = "px4"
[home]
lat = 33.659
lon = -117.8495

[[vehicle]]
name = "cam1"
sysid = 3
altitude_m = 30
[vehicle.camera]
image_width_px = 4000
image_height_px = 3000
focal_length_mm = 4.5
sensor_width_mm = 6.17
sensor_height_mm = 4.55
pitch_deg = -45

[[vehicle]]
name = "cam2"
sysid = 4
altitude_m = 50
autopilot = "ardupilot"
[vehicle.camera]
image_width_px = 1920
image_height_px = 1080
fx_px = 1400
fy_px = 1400
pitch_deg = -60
target_size_m = 1.0

[[vehicle]]
name = "ear"
sysid = 5
altitude_m = 8
[vehicle.acoustic]
min_range_m = 5
max_range_m = 80
"""


def write(tmp_path, text):
    p = tmp_path / "fleet.toml"
    p.write_text(text)
    return p


def test_good_fleet(tmp_path):
    f = read_fleet(write(tmp_path, GOOD))
    assert [v.name for v in f.vehicles] == ["cam1", "cam2", "ear"]
    assert [v.sysid for v in f.vehicles] == [3, 4, 5]
    assert [v.autopilot for v in f.vehicles] == ["px4", "ardupilot", "px4"]
    assert f.home_lat_deg == pytest.approx(33.659)
    assert f.vehicles[0].sensor.kind == "camera" and f.vehicles[2].sensor.kind == "acoustic"
    assert f.vehicles[1].sensor.gimbal_pitch_deg == pytest.approx(-60)


def test_default_fleet_is_the_papers():
    f = default_fleet()
    assert [v.altitude_m for v in f.vehicles] == [15, 30, 45, 60]
    assert all(v.sensor.kind == "camera" for v in f.vehicles)
    areas = [v.sensor.describe().get("area_m2") or 0 for v in f.vehicles]
    assert areas == sorted(areas) and areas[0] > 0


@pytest.mark.parametrize("edit, key, text", [
    (("sysid = 3", "sysid = 3\ncolour = 'red'"), "vehicle[1].colour", "unknown key"),
    (("pitch_deg = -45", "pitch_deg = -45\nzoom = 2"), "vehicle[1].camera.zoom", "unknown key"),
    (("altitude_m = 30", "altitude_m = -30"), "vehicle[1].altitude_m", "> 0"),
    (("altitude_m = 8", "altitude_m = 0"), "vehicle[3].altitude_m", "> 0"),
    (("altitude_m = 30", "altitude_m = 1e9"), "vehicle[1].altitude_m", "must be at most 1000 (metres above home the drone flies at), got 1e+09"),
    (("altitude_m = 8", "altitude_m = 1000.5"), "vehicle[3].altitude_m", "at most 1000"),
    (("pitch_deg = -45", "pitch_deg = 0"), "vehicle[1].camera.pitch_deg", ""),
    (("pitch_deg = -45", "pitch_deg = 10"), "vehicle[1].camera.pitch_deg", ""),
    (("sysid = 4", "sysid = 3"), "vehicle[2].sysid", "already used"),
    (("name = \"cam2\"", "name = \"cam1\""), "vehicle[2].name", "already used"),
    (("focal_length_mm = 4.5\n", ""), "vehicle[1].camera.focal_length_mm", "missing"),
    (("fx_px = 1400", "fx_px = 'wide'"), "vehicle[2].camera.fx_px", "must be a number"),
    (("min_range_m = 5", "min_range_m = 500"), "vehicle[3].acoustic", ""),
    (("autopilot = \"px4\"", "autopilot = \"inav\""), "autopilot", "must be one of"),
    (("lat = 33.659", "lat = 133.659"), "home.lat", "outside"),
])
def test_errors_name_the_key(tmp_path, edit, key, text):
    with pytest.raises(FleetError) as info:
        read_fleet(write(tmp_path, GOOD.replace(*edit, 1)))
    msg = str(info.value)
    assert f"key '{key}" in msg, msg
    assert text in msg and "\n" not in msg
    assert info.value.exit_code == 2


def test_not_toml(tmp_path):
    with pytest.raises(FleetError, match="not valid TOML"):
        read_fleet(write(tmp_path, "[[vehicle]\nname="))


def test_no_vehicles(tmp_path):
    with pytest.raises(FleetError, match="no \\[\\[vehicle\\]\\] tables"):
        read_fleet(write(tmp_path, "autopilot = 'px4'\n"))


def test_readme_fleet_example_reads(tmp_path):
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    toml = readme.split("### Fleet: `fleet.toml`")[1].split("```toml")[1].split("```")[0]
    f = read_fleet(write(tmp_path, toml))
    assert [v.sensor.kind for v in f.vehicles] == ["camera", "acoustic"]
    assert f.vehicles[0].autopilot == "px4" and f.vehicles[1].autopilot == "ardupilot"


# --------------------------------------------------------------------------- links


def linked(entries):
    """A fleet of acoustic vehicles: (name, sysid, link or None) per vehicle."""
    from missionplan.planning.fleet import parse_fleet

    vehicles = []
    for name, sysid, link in entries:
        v = {"name": name, "sysid": sysid, "altitude_m": 10, "acoustic": {"min_range_m": 5, "max_range_m": 60}}
        if link is not None:
            v["link"] = link
        vehicles.append(v)
    return parse_fleet({"vehicle": vehicles}, "fleet.toml")


def test_sysids_are_unique_per_link_not_across_links():
    f = linked([("a1", 1, "north"), ("b1", 1, "south"), ("c1", 1, None), ("a2", 2, "north")])
    assert [(v.name, v.sysid, v.link) for v in f.vehicles] == [
        ("a1", 1, "north"), ("b1", 1, "south"), ("c1", 1, None), ("a2", 2, "north")]
    from missionplan.planning.fleet import fleet_to_dict

    rec = fleet_to_dict(f)["vehicle"]
    assert [r.get("link") for r in rec] == ["north", "south", None, "north"]
    assert "link" not in rec[2]            # unset links leave the record as before


def test_duplicate_sysid_on_one_link_names_the_link():
    with pytest.raises(FleetError, match=r"vehicle\[3\].sysid.*sysid 7 already used by vehicle\[1\] on link 'north'"):
        linked([("a", 7, "north"), ("b", 7, "south"), ("c", 7, "north")])
    with pytest.raises(FleetError, match=r"vehicle\[2\].sysid.*already used by vehicle\[1\]$"):
        linked([("a", 7, None), ("b", 7, None)])


@pytest.mark.parametrize("bad", ["", " n", "a=b", "a/b", "two words", 5])
def test_bad_link_names(bad):
    with pytest.raises(FleetError, match=r"vehicle\[1\].link"):
        linked([("a", 1, bad)])


def test_names_stay_unique_across_links_and_links_are_not_vehicle_names():
    with pytest.raises(FleetError, match=r"vehicle\[2\].name.*already used"):
        linked([("a", 1, "north"), ("a", 1, "south")])
    with pytest.raises(FleetError, match=r"vehicle\[2\].link.*link 'a' is also the name of vehicle\[1\]"):
        linked([("a", 1, None), ("b", 1, "a")])


def test_link_reaches_the_plan_and_back():
    import numpy as np

    from missionplan import geo
    from missionplan.demo import DEMO_ORIGIN
    from missionplan.planning.pipeline import plan
    from missionplan.planning.planfile import deployment_from_plan
    from missionplan.types import Targets

    f = linked([("a", 1, "north"), ("b", 1, "south")])
    xy = np.random.default_rng(0).normal(0, 20, (120, 2)) + np.repeat([[0, 0], [300, 0]], 60, axis=0)
    lat, lon = geo.from_enu_ground(DEMO_ORIGIN, xy)
    t = Targets(lat, lon, np.ones(len(lat)), tuple(map(str, range(len(lat)))), "t.csv")
    res = plan(t, f, seed=0, clusters=2, workers=1)
    assert {v["name"]: v["link"] for v in res.plan["vehicles"]} == {"a": "north", "b": "south"}
    assert [v["link"] for v in res.plan["inputs"]["fleet"]["vehicle"]] == ["north", "south"]
    back = deployment_from_plan(res.plan)
    assert {p.name: p.link for p in back.poses} == {"a": "north", "b": "south"}


def test_altitude_up_to_1000_m_is_planned(tmp_path):
    f = read_fleet(write(tmp_path, GOOD.replace("altitude_m = 30", "altitude_m = 1000", 1)))
    assert f.vehicles[0].altitude_m == 1000


@pytest.mark.parametrize("kind", ["device", "directory", "fifo"])
def test_a_fleet_path_that_is_no_regular_file_is_refused_before_reading(tmp_path, kind):
    import os

    path = {"device": "/dev/zero", "directory": str(tmp_path)}.get(kind)
    if kind == "fifo":
        path = str(tmp_path / "fleet.toml")
        os.mkfifo(path)              # opening it would block until a writer came
    with pytest.raises(FleetError, match="not a regular file|is a directory") as info:
        read_fleet(path)
    assert str(info.value).startswith(path) and info.value.exit_code == 2
