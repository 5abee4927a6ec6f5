"""Mission files: golden exports, round trips, malformed input.

Regenerate the goldens after an intended change with
``MISSIONPLAN_REGEN_GOLDEN=1 python3 -m pytest tests/missionplan/test_mission_files.py``
and review the diff.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import stat
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from missionplan import codec as C
from missionplan.vehicles import mission as M
from missionplan.vehicles import missionfiles as F
from missionplan.errors import InputError, PlanFileError
from missionplan.types import Mission, MissionItem, VehiclePose

GOLDEN = Path(__file__).parent / "golden"
REGEN = os.environ.get("MISSIONPLAN_REGEN_GOLDEN") == "1"
HOME = dict(home_lat_deg=33.6400000, home_lon_deg=-117.8450000, home_alt_m=12.5)


def pose(**kw) -> VehiclePose:
    base = dict(name="uav1", sysid=1, sensor_kind="camera", cluster=0, x_enu_m=48.2, y_enu_m=56.9,
                heading_enu_rad=math.radians(90 - 72.8112), lat_deg=33.6405123, lon_deg=-117.8443456,
                alt_m=30.0, yaw_deg=72.8112, gimbal_pitch_deg=-45.3, cost=1.5)
    base.update(kw)
    return VehiclePose(**base)


CASES = {
    "cam-ardupilot": dict(autopilot="ardupilot"),
    "cam-px4": dict(autopilot="px4"),
    "mic-ardupilot-hold": dict(autopilot="ardupilot", hold_s=45.0, acoustic=True),
    "mic-px4-hold": dict(autopilot="px4", hold_s=45.0, acoustic=True),
}


def case_mission(name: str):
    c = dict(CASES[name])
    acoustic = c.pop("acoustic", False)
    p = pose(name=name, sysid=2 if acoustic else 1, sensor_kind="acoustic" if acoustic else "camera",
             gimbal_pitch_deg=None if acoustic else -45.3, lat_deg=33.6398765 if acoustic else 33.6405123,
             lon_deg=-117.8451234 if acoustic else -117.8443456, yaw_deg=301.5 if acoustic else 72.8112,
             alt_m=25.0 if acoustic else 30.0)
    return M.build_mission(p, **c, **HOME)


def key(item: MissionItem) -> tuple:
    """An item as a comparable tuple (NaN != NaN, so NaN becomes a marker)."""
    return tuple("NaN" if isinstance(v, float) and math.isnan(v) else v
                 for v in (getattr(item, f) for f in MissionItem.__dataclass_fields__))


def keys(items) -> list[tuple]:
    return [key(it) for it in items]


def f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


def assert_same_items(got, want):
    """Field for field equal; a value that is a float32 may come back as another float64 of the
    same float32 (the files write float32 values in their short form: same on the wire)."""
    assert len(got) == len(want)
    for g, w in zip(got, want):
        for name in MissionItem.__dataclass_fields__:
            a, b = getattr(g, name), getattr(w, name)
            if a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b)):
                continue
            assert isinstance(b, float) and f32(b) == b and f32(a) == b, (w.seq, name, a, b)


def wpl_structure(text: str) -> list:
    """WPL as parsed rows: header, then per row 12 numbers (ints where the format has ints)."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    rows = [lines[0]]
    for ln in lines[1:]:
        f = ln.split("\t")
        assert len(f) == 12, ln
        rows.append([int(f[0]), int(f[1]), int(f[2]), int(f[3])] + [f[k] if f[k] == "nan" else float(f[k])
                                                                    for k in range(4, 11)] + [int(f[11])])
    return rows


# --------------------------------------------------------------------------- goldens


@pytest.mark.parametrize("name", sorted(CASES))
def test_exports_match_goldens(name, tmp_path):
    mission = case_mission(name)
    written = F.write_exports([mission], tmp_path)
    assert [p.name for p in written] == [f"{name}.waypoints", f"{name}.plan"]
    produced = {
        ".waypoints": wpl_structure(written[0].read_text()),
        ".plan": json.loads(written[1].read_text()),
        ".json": json.loads(json.dumps(C.mission_to_dict(mission), allow_nan=False)),
    }
    texts = {".waypoints": written[0].read_text(), ".plan": written[1].read_text(),
             ".json": json.dumps(C.mission_to_dict(mission), indent=2, allow_nan=False) + "\n"}
    for ext, value in produced.items():
        golden = GOLDEN / f"{name}{ext}"
        if REGEN:
            GOLDEN.mkdir(exist_ok=True)
            golden.write_text(texts[ext])
            continue
        assert golden.exists(), f"{golden} missing; run with MISSIONPLAN_REGEN_GOLDEN=1"
        text = golden.read_text()
        expected = wpl_structure(text) if ext == ".waypoints" else json.loads(text)
        assert value == expected, f"{name}{ext} differs from {golden}"
    if REGEN:
        pytest.skip(f"goldens for {name} regenerated")


@pytest.mark.parametrize("name", sorted(CASES))
def test_goldens_read_back_to_the_mission(name):
    mission = case_mission(name)
    ap = mission.autopilot
    assert keys(F.read_wpl((GOLDEN / f"{name}.waypoints").read_text(), autopilot=ap)) == keys(mission.items)
    assert keys(F.read_qgc_plan((GOLDEN / f"{name}.plan").read_text())) == keys(mission.items)
    assert keys(C.mission_from_dict(json.loads((GOLDEN / f"{name}.json").read_text())).items) == keys(mission.items)


def test_wpl_layout():
    text = F.to_wpl(case_mission("cam-ardupilot"))
    lines = text.split("\n")
    assert lines[0] == "QGC WPL 110" and text.endswith("\n") and "\r" not in text
    row0 = lines[1].split("\t")
    assert row0[:4] == ["0", "1", "0", "16"]                       # home row 0, current, frame GLOBAL
    for ln in lines[1:-1]:
        f = ln.split("\t")
        assert len(f) == 12
        for v in f[4:11]:
            assert "e" not in v.lower().replace("nan", "") and len(v.split(".")[1]) >= 8, v
    wp = lines[3].split("\t")
    assert wp[8:10] == ["33.640512325", "-117.844345625"]         # degE7 + a quarter unit, 9 decimals


def test_px4_wpl_has_a_home_row_before_the_items():
    mission = case_mission("cam-px4")
    rows = F.read_wpl(F.to_wpl(mission))
    assert len(rows) == len(mission.items) + 1
    assert (rows[0].command, rows[0].frame, rows[0].x, rows[0].y, rows[0].z, rows[0].current) == (
        16, 0, 336400000, -1178450000, 12.5, 1)
    assert [r.command for r in rows[1:]] == [it.command for it in mission.items]
    assert [r.current for r in rows[1:]] == [0] * len(mission.items)


def test_qgc_plan_layout():
    for name, firmware in (("cam-ardupilot", 3), ("cam-px4", 12)):
        mission = case_mission(name)
        plan = F.to_qgc_plan(mission)
        json.dumps(plan, allow_nan=False)                           # NaN written as null
        assert (plan["fileType"], plan["version"]) == ("Plan", 1)
        assert plan["mission"]["firmwareType"] == firmware and plan["mission"]["vehicleType"] == 2
        assert plan["mission"]["plannedHomePosition"] == [33.64, -117.845, 12.5]
        items = plan["mission"]["items"]
        assert all(i["type"] == "SimpleItem" and len(i["params"]) == 7 for i in items)
        assert [i["doJumpId"] for i in items] == list(range(1, len(items) + 1))
        # ArduPilot: the seq-0 home placeholder is the planned home, not an item
        expected = mission.items[1:] if firmware == 3 else mission.items
        assert [i["command"] for i in items] == [it.command for it in expected]
    px4 = F.to_qgc_plan(case_mission("cam-px4"))["mission"]["items"]
    assert px4[0]["params"][3] is None and px4[3]["params"][2:4] == [None, None]
    assert px4[3]["params"][4] == 12                                # gimbal flags, not degrees
    assert px4[2]["command"] == 1001 and px4[2]["params"][:4] == [-2.0, -2.0, -1.0, -1.0]


# --------------------------------------------------------------------------- round trips

poses = st.builds(
    lambda lat, lon, alt, yaw, pitch: pose(lat_deg=lat, lon_deg=lon, alt_m=alt, yaw_deg=yaw, gimbal_pitch_deg=pitch),
    st.floats(-89.9, 89.9), st.floats(-180.0, 180.0), st.floats(0.5, 500.0),
    st.floats(-720.0, 720.0), st.none() | st.floats(-90.0, 0.0))
holds = st.none() | st.floats(1.0, 3600.0)


@given(p=poses, hold=holds, autopilot=st.sampled_from(M.AUTOPILOTS),
       home=st.tuples(st.floats(-89.9, 89.9), st.floats(-180.0, 180.0), st.floats(-100.0, 4000.0)))
@settings(max_examples=150, deadline=None)
def test_round_trips_are_exact(p, hold, autopilot, home):
    m = M.build_mission(p, autopilot=autopilot, hold_s=hold, home_lat_deg=home[0], home_lon_deg=home[1],
                        home_alt_m=home[2])
    assert_same_items(F.read_wpl(F.to_wpl(m), autopilot=autopilot), m.items)
    plan_text = json.dumps(F.to_qgc_plan(m), allow_nan=False)
    assert_same_items(F.read_qgc_plan(json.loads(plan_text)), m.items)
    assert_same_items(F.read_qgc_plan(plan_text), m.items)
    back = C.mission_from_dict(json.loads(json.dumps(C.mission_to_dict(m), allow_nan=False)))
    assert keys(back.items) == keys(m.items)
    assert (back.vehicle, back.sysid, back.autopilot, back.home_lat_deg, back.home_lon_deg, back.home_alt_m) == (
        m.vehicle, m.sysid, m.autopilot, m.home_lat_deg, m.home_lon_deg, m.home_alt_m)


@given(st.integers(-1_800_000_000, 1_800_000_000))
@settings(max_examples=500, deadline=None)
def test_written_coordinates_survive_rounding_and_truncating_readers(x):
    text = F._fmt_deg_e7(x)
    assert round(float(text) * 1e7) == x
    assert int(float(text) * 1e7) == x                # MAVProxy, C casts
    assert abs(float(text) - x / 1e7) <= 2.5e-8 + 1e-12


def test_write_exports_replaces_files_atomically_and_leaves_no_temp_files(tmp_path):
    missions = [case_mission("cam-ardupilot"), case_mission("cam-px4")]
    (tmp_path / "cam-px4.plan").write_text("old")
    before = (tmp_path / "cam-px4.plan").stat().st_ino
    written = F.write_exports(missions, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in written)
    assert len(written) == 4
    assert (tmp_path / "cam-px4.plan").stat().st_ino != before      # a new file moved in
    assert json.loads((tmp_path / "cam-px4.plan").read_text())["fileType"] == "Plan"


def test_exported_files_get_the_usual_mode(tmp_path):
    old = os.umask(0o022)
    try:
        written = F.write_exports([case_mission("cam-px4")], tmp_path)
    finally:
        os.umask(old)
    assert [stat.S_IMODE(p.stat().st_mode) for p in written] == [0o644, 0o644]


def test_write_exports_rejects_bad_names_and_unwritable_dirs(tmp_path):
    m = case_mission("cam-px4")
    with pytest.raises(InputError, match="two missions"):
        F.write_exports([m, m], tmp_path)
    bad = Mission(vehicle="../evil", sysid=1, autopilot="px4", items=m.items, home_lat_deg=0, home_lon_deg=0)
    with pytest.raises(InputError, match="file name"):
        F.write_exports([bad], tmp_path)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(InputError, match="cannot write"):
        F.write_exports([m], blocker / "sub")
    assert list(tmp_path.iterdir()) == [blocker]


# --------------------------------------------------------------------------- float32 values


def as_downloaded(mission):
    """The mission as MISSION_ITEM_INT brings it back: params and z rounded to float32."""
    items = tuple(dataclasses.replace(it, **{k: f32(getattr(it, k)) for k in
                                             ("param1", "param2", "param3", "param4", "z")})
                  for it in mission.items)
    return dataclasses.replace(mission, items=items)


def test_a_float32_yaw_is_written_as_its_short_decimal():
    m = case_mission("cam-ardupilot")
    yaw = next(it for it in m.items if it.command == M.MAV_CMD_CONDITION_YAW)
    noisy = f32(38.544)
    assert noisy == 38.54399871826172
    m = dataclasses.replace(m, items=tuple(dataclasses.replace(it, param1=noisy) if it is yaw else it
                                           for it in m.items))
    text = F.to_wpl(m)
    row = text.splitlines()[1 + yaw.seq].split("\t")
    assert row[4] == "38.54400000" and "38.543998" not in text
    plan = F.to_qgc_plan(m)
    assert plan["mission"]["items"][yaw.seq - 1]["params"][0] == 38.544        # seq 0 is plannedHome
    assert '38.544,' in json.dumps(plan) and "38.543998" not in json.dumps(plan)
    back = F.read_wpl(text)[yaw.seq].param1
    assert back == 38.544 and f32(back) == noisy                                 # the same float32


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_downloaded_mission_writes_the_same_files_as_the_planned_one(name):
    planned = case_mission(name)
    downloaded = as_downloaded(planned)
    if name.startswith("cam"):                   # yaw 72.8112 and pitch -45.3 carry float32 noise
        assert keys(downloaded.items) != keys(planned.items)
    assert F.to_wpl(downloaded) == F.to_wpl(planned)
    assert F.to_qgc_plan(downloaded) == F.to_qgc_plan(planned)


@given(st.floats(width=32, allow_nan=False, allow_infinity=False))
@settings(max_examples=500, deadline=None)
def test_every_float32_is_written_in_at_most_9_digits_that_read_back_to_it(v):
    text = F._fmt_float(v)
    assert f32(float(text)) == v
    digits = text.lstrip("-").replace(".", "").lstrip("0").rstrip("0")
    assert len(digits) <= 9, text


# --------------------------------------------------------------------------- malformed input

GOOD_ROW = "1\t0\t3\t16\t0\t0\t0\t0\t33.6405123\t-117.8443456\t30\t1"


@pytest.mark.parametrize("text, needle", [
    ("", "line 1: expected header 'QGC WPL 110'"),
    ("QGC WPL 100\n", "line 1: expected header"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\n", "line 2: expected 12 tab-separated fields, got 11"),
    ("QGC WPL 110\n0\t1\t0\t16\tabc\t0\t0\t0\t1\t2\t3\t1\n", "line 2, field 'param1': not a number"),
    ("QGC WPL 110\n0\t1\t0\t16.5\t0\t0\t0\t0\t1\t2\t3\t1\n", "line 2, field 'command': expected an integer"),
    ("QGC WPL 110\n# comment\n\n" + GOOD_ROW + "\n", "line 4: seq 1 out of order, expected 0"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t95.0\t2\t3\t1\n", "line 2, field 'x (lat)': 95.0 outside"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\tnan\t3\t1\n", "line 2, field 'y (lon)'"),
    ("QGC WPL 110\n0\t1\t2\t1000\t0\t0\t0\t0\t12.5\t0\t0\t1\n", "line 2, field 'x (lat)': 12.5 is not an int32"),
    ("QGC WPL 110\n0\t2\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n", "line 2, field 'current': 2 outside 0..1"),
])
def test_bad_wpl_names_file_and_line(text, needle):
    with pytest.raises(PlanFileError) as exc:
        F.read_wpl(text, "plans/uav1.waypoints")
    msg = str(exc.value)
    assert msg.startswith("plans/uav1.waypoints, line ") and needle in msg, msg
    assert "\n" not in msg


def test_wpl_reader_accepts_comments_blank_lines_and_spaces():
    text = "QGC WPL 110\r\n# home\r\n0 1 0 16 0 0 0 0 33.64 -117.845 12.5 1\r\n\r\n" + GOOD_ROW + "\n"
    items = F.read_wpl(text)
    assert [(i.seq, i.x, i.y) for i in items] == [(0, 336400000, -1178450000), (1, 336405123, -1178443456)]


def _plan(**mission_over):
    plan = F.to_qgc_plan(case_mission("cam-px4"))
    plan["mission"].update(mission_over)
    return plan


@pytest.mark.parametrize("mutate, needle", [
    (lambda p: p.update(fileType="Mission"), "fileType 'Mission' is not 'Plan'"),
    (lambda p: p.pop("mission"), "missing key 'mission'"),
    (lambda p: p["mission"].pop("items"), "mission: missing key 'items'"),
    (lambda p: p["mission"]["items"][1].pop("params"), "mission.items[1]: missing key 'params'"),
    (lambda p: p["mission"]["items"][1]["params"].pop(), "mission.items[1].params: expected 7 values, got 6"),
    (lambda p: p["mission"]["items"][1]["params"].__setitem__(4, None), "mission.items[1].params[4]"),
    (lambda p: p["mission"]["items"][2]["params"].__setitem__(0, "x"), "mission.items[2].params[0]: expected a number"),
    (lambda p: p["mission"]["items"][0].update(type="ComplexItem", complexItemType="survey"),
     "mission.items[0]: 'survey' items are not supported"),
    (lambda p: p["mission"]["items"][0].update(command=16.5), "mission.items[0].command: expected an integer"),
    (lambda p: p["mission"].update(firmwareType=3, plannedHomePosition=[1, 2]), "plannedHomePosition"),
])
def test_bad_plan_names_file_and_key(mutate, needle):
    plan = _plan()
    mutate(plan)
    with pytest.raises(PlanFileError) as exc:
        F.read_qgc_plan(plan, "plans/uav1.plan")
    assert str(exc.value).startswith("plans/uav1.plan") and needle in str(exc.value), str(exc.value)


def test_bad_plan_text_names_the_line():
    text = json.dumps(_plan(), indent=2)
    broken = text.replace('"frame": 3,', '"frame": 3', 1)
    line = text[: text.index('"frame": 3,')].count("\n") + 2
    with pytest.raises(PlanFileError, match=rf"plans/x.plan, line {line}: not JSON"):
        F.read_qgc_plan(broken, "plans/x.plan")


def test_bad_mission_dict_names_the_field():
    d = C.mission_to_dict(case_mission("cam-px4"))
    d["items"][2]["param1"] = "steep"
    with pytest.raises(PlanFileError, match=r"mission 'cam-px4'.items\[2\].param1: expected a number"):
        C.mission_from_dict(d)
    d = C.mission_to_dict(case_mission("cam-px4"))
    del d["items"][1]["x"]
    with pytest.raises(PlanFileError, match=r"items\[1\]: missing key 'x'"):
        C.mission_from_dict(d)
    d = C.mission_to_dict(case_mission("cam-px4"))
    d["autopilot"] = "inav"
    with pytest.raises(PlanFileError, match="unknown autopilot 'inav'"):
        C.mission_from_dict(d)
