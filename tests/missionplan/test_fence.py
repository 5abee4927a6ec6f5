"""Fence and rally items: how zones become items, the autopilots' rules checked before sending,
the read-back comparison, the QGroundControl .plan form, and the parameter step machine."""

import dataclasses
import json
import math
import struct

import pytest

from missionplan.demo import demo_airspace
from missionplan.errors import InputError
from missionplan.planning.airspace import parse_airspace
from missionplan.types import AirspaceSpec, MissionItem, RallyPoint, Zone
from missionplan.vehicles.fence import (CIRCLE_EXCLUSION, CIRCLE_INCLUSION, POLYGON_EXCLUSION, POLYGON_INCLUSION,
                                        RALLY_POINT, check_fence, compare_fence_readback, fence_items,
                                        fence_parameters, fence_structure_problem, qgc_geofence, qgc_rally_points,
                                        rally_items)
from missionplan.vehicles.params import ParamWrite, decode_param, encode_param

HOME = (33.6590, -117.8495)


@pytest.fixture(scope="module")
def spec():
    return parse_airspace(demo_airspace(), "zones.geojson")


def test_zones_become_items_polygons_first(spec):
    items = fence_items(spec)
    cmds = [it.command for it in items]
    # field (4 inclusion vertices), road and pond (4 exclusion each), then the mast circle
    assert cmds == [POLYGON_INCLUSION] * 4 + [POLYGON_EXCLUSION] * 8 + [CIRCLE_EXCLUSION]
    assert [it.param1 for it in items[:12]] == [4.0] * 12 and items[12].param1 == 40.0
    assert [it.seq for it in items] == list(range(13))
    assert all(it.mission_type == 1 and it.frame == 0 and it.current == 0 for it in items)
    field = next(z for z in spec.zones if z.name == "field")
    assert [(it.x, it.y) for it in items[:4]] == [(round(a * 1e7), round(b * 1e7)) for a, b in field.vertices_lat_lon_deg]
    assert fence_structure_problem(items) is None


def test_rally_items_and_altitudes_per_autopilot():
    spec = AirspaceSpec(rally=(RallyPoint("r", 33.66, -117.85, 20.6),))
    ap, px4 = rally_items(spec, "ardupilot"), rally_items(spec, "px4")
    assert ap[0].command == RALLY_POINT and ap[0].frame == 3 and ap[0].mission_type == 2
    assert ap[0].z == 21.0 and px4[0].z == 20.6                   # ArduPilot keeps whole metres


def _poly(cmd, n, count=None, seq0=0):
    return [MissionItem(seq0 + k, 0, cmd, 0, 1, float(count or n), 0, 0, 0, 336_590_000 + 1000 * k,
                        -1_178_495_000 + 1000 * (k % 2), 0.0, 1) for k in range(n)]


def _circle(cmd, r, seq=0, lat=HOME[0], lon=HOME[1]):
    return MissionItem(seq, 0, cmd, 0, 1, float(r), 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0.0, 1)


BROKEN = [
    (_poly(POLYGON_EXCLUSION, 2), "a polygon vertex with vertex count 2; a polygon needs at least 3"),
    (_poly(POLYGON_EXCLUSION, 3) + _poly(POLYGON_EXCLUSION, 1, count=4, seq0=3)[:1],
     "the last polygon has 1 of its 4 vertices"),
    (_poly(POLYGON_EXCLUSION, 2, count=3) + [_circle(CIRCLE_EXCLUSION, 10, 2)],
     "FENCE_CIRCLE_EXCLUSION inside a polygon run (1 of 3 vertices still due)"),
    (_poly(POLYGON_EXCLUSION, 2, count=3) + _poly(POLYGON_INCLUSION, 1, count=3, seq0=2),
     "FENCE_POLYGON_VERTEX_INCLUSION inside a run of 3 FENCE_POLYGON_VERTEX_EXCLUSION vertices"),
    (_poly(POLYGON_EXCLUSION, 2, count=3) + _poly(POLYGON_EXCLUSION, 1, count=4, seq0=2),
     "vertex count 4 disagrees with its polygon's 3"),
    ([_circle(CIRCLE_EXCLUSION, 0)], "circle radius 0 m must be > 0"),
    ([dataclasses.replace(_circle(5000, 0), seq=0), dataclasses.replace(_circle(5000, 0), seq=1)],
     "a second return point"),
]


@pytest.mark.parametrize("items, message", BROKEN, ids=[m for _, m in BROKEN])
def test_fence_rules_refuse_before_sending(items, message):
    assert message in fence_structure_problem(items)
    with pytest.raises(InputError) as exc:
        check_fence(items, (), "ardupilot", home_lat_deg=HOME[0], home_lon_deg=HOME[1], where="uav1 fence")
    assert str(exc.value).startswith("uav1 fence: ") and message in str(exc.value)
    assert exc.value.exit_code == 2


def test_px4_refuses_a_fence_that_does_not_contain_home():
    far = _circle(CIRCLE_INCLUSION, 50, lat=HOME[0] + 0.01)
    check_fence([far], (), "ardupilot", home_lat_deg=HOME[0], home_lon_deg=HOME[1])   # ArduPilot keeps it
    with pytest.raises(InputError, match="does not contain home; PX4 drops it"):
        check_fence([far], (), "px4", home_lat_deg=HOME[0], home_lon_deg=HOME[1])
    on_home = _circle(CIRCLE_EXCLUSION, 50)
    with pytest.raises(InputError, match="contains home"):
        check_fence([on_home], (), "px4", home_lat_deg=HOME[0], home_lon_deg=HOME[1])


def test_ardupilot_limits():
    big = _poly(POLYGON_INCLUSION, 256)
    with pytest.raises(InputError, match="at most 255"):
        check_fence(big, (), "ardupilot", home_lat_deg=HOME[0], home_lon_deg=HOME[1])
    small = [_circle(CIRCLE_INCLUSION, 2.0)]
    with pytest.raises(InputError, match="not larger than the margin 2 m"):
        check_fence(small, (), "ardupilot", home_lat_deg=HOME[0], home_lon_deg=HOME[1], margin_m=2.0)


def test_the_demo_fence_passes_both_autopilots(spec):
    for ap in ("ardupilot", "px4"):
        check_fence(fence_items(spec), rally_items(spec, ap), ap, home_lat_deg=HOME[0], home_lon_deg=HOME[1],
                    margin_m=spec.margin_m)


def test_readback_comparison(spec):
    sent = fence_items(spec)
    # ArduPilot's download: frame 0, z 0, autocontinue 0 -- equal
    back = [dataclasses.replace(it, frame=0, autocontinue=0, z=0.0) for it in sent]
    assert compare_fence_readback(sent, back) is None
    assert "sent 13 items, received 12" in compare_fence_readback(sent, back[:-1])
    moved = list(back)
    moved[3] = dataclasses.replace(moved[3], x=moved[3].x + 1)
    assert compare_fence_readback(sent, moved).startswith("seq 3 FENCE_POLYGON_VERTEX_INCLUSION position")
    radius = list(back)
    radius[12] = dataclasses.replace(radius[12], param1=39.0)
    assert "param1: sent 40, received 39" in compare_fence_readback(sent, radius)
    rally = rally_items(spec, "ardupilot")
    assert compare_fence_readback(rally, [dataclasses.replace(r, z=r.z + 1) for r in rally]).endswith(
        "altitude: sent 20 m, received 21 m")


def test_qgc_geofence_reads_back_through_the_airspace_reader(spec):
    fence, rally = fence_items(spec), rally_items(spec, "px4")
    plan = {"fileType": "Plan", "version": 1, "mission": {"items": [], "version": 2},
            "geoFence": qgc_geofence(fence), "rallyPoints": qgc_rally_points(rally)}
    again = parse_airspace(json.loads(json.dumps(plan)), "x.plan")
    assert fence_items(again) == fence
    assert rally_items(again, "px4") == rally


def test_fence_parameters():
    spec = AirspaceSpec(zones=(Zone("z", "exclusion", center_lat_lon_deg=HOME, radius_m=5.0),), max_alt_m=80.0,
                        margin_m=3.0)
    ap = fence_parameters(spec, "ardupilot")
    assert [p[0] for p in ap] == ["FENCE_TYPE", "FENCE_ALT_MAX", "FENCE_MARGIN", "FENCE_ACTION", "FENCE_ENABLE"]
    assert dict((n, v) for n, v, _ in ap) == {"FENCE_TYPE": 5.0, "FENCE_ALT_MAX": 80.0, "FENCE_MARGIN": 3.0,
                                              "FENCE_ACTION": 1.0, "FENCE_ENABLE": 1.0}
    no_ceiling = fence_parameters(dataclasses.replace(spec, max_alt_m=None), "ardupilot")
    assert dict((n, v) for n, v, _ in no_ceiling)["FENCE_TYPE"] == 4.0
    assert dict((n, v) for n, v, _ in fence_parameters(spec, "px4")) == {"GF_ACTION": 3.0, "GF_MAX_VER_DIST": 80.0}


# --------------------------------------------------------------------------- the parameter step machine


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _machine(params, encoding="cast", retries=2):
    clock, sent = Clock(), []
    w = ParamWrite(params, sysid=3, now=clock, send=lambda n, f: sent.append((n, f)), encoding=encoding,
                   timeout_s=1.0, retries=retries, name="uav3")
    w.start()
    return w, clock, sent


def _value(name, value, ptype=9):
    return {"param_id": name, "param_value": value, "param_type": ptype, "param_count": 10, "param_index": 0}


def test_params_are_set_one_by_one_and_read_back():
    w, clock, sent = _machine([("FENCE_MARGIN", 3.0, 9), ("FENCE_ENABLE", 1.0, 2)])
    assert [(n, f["param_id"], f["param_value"]) for n, f in sent] == [("PARAM_SET", b"FENCE_MARGIN", 3.0)]
    w.handle("PARAM_VALUE", _value("FENCE_TOTAL", 0.0))            # someone else's: ignored
    w.handle("PARAM_VALUE", _value("FENCE_MARGIN", 3.0))
    assert sent[-1][1]["param_id"] == b"FENCE_ENABLE" and sent[-1][1]["param_type"] == 2
    w.handle("PARAM_VALUE", _value("FENCE_ENABLE", 1.0, 2))
    assert w.done and w.result.ok and w.result.values == {"FENCE_MARGIN": 3.0, "FENCE_ENABLE": 1.0}


def test_a_vehicle_that_keeps_another_value_fails_the_step():
    w, _, _ = _machine([("FENCE_ENABLE", 1.0, 2)])
    w.handle("PARAM_VALUE", _value("FENCE_ENABLE", 0.0, 2))
    assert w.done and not w.result.ok
    assert w.result.message == "uav3: FENCE_ENABLE set to 1 but the vehicle reports 0"


def test_no_answer_is_asked_again_then_times_out():
    w, clock, sent = _machine([("NO_SUCH_PARAM", 1.0, 9)], retries=2)
    for _ in range(5):
        clock.t += 1.01
        w.tick()
    assert len(sent) == 3 and w.done and not w.result.ok
    assert "no PARAM_VALUE for NO_SUCH_PARAM after 3 PARAM_SET" in w.result.message


def test_px4_integer_parameters_travel_bytewise():
    raw = encode_param(3.0, 6, "bytewise")
    assert struct.pack("<f", raw) == struct.pack("<i", 3)
    assert decode_param(raw, 6, "bytewise") == 3.0
    assert encode_param(3.0, 6, "cast") == 3.0 and decode_param(80.0, 9, "bytewise") == 80.0
    w, _, sent = _machine([("GF_ACTION", 3.0, 6)], encoding="bytewise")
    assert sent[0][1]["param_value"] == raw
    w.handle("PARAM_VALUE", _value("GF_ACTION", raw, 6))
    assert w.result.ok and w.result.values == {"GF_ACTION": 3.0}
    assert not math.isnan(raw)
