"""Logs that hold a plan hold its map channels: a log written from a plan.json dict alone
(upload, fly) has /plan, /plan/geo and /plan/poses, matching those of a fresh plan."""

from __future__ import annotations

import json

import numpy as np
import pytest

from missionplan import geo
from missionplan.planning.fleet import default_fleet
from missionplan import operations as ops
from missionplan.log.reader import read_log
from missionplan.log.writer import Recorder
from missionplan.planning.planfile import plan_document_geojson
from missionplan.types import GeoOrigin, Targets


@pytest.fixture(scope="module")
def fresh_plan():
    """A real plan: two target clusters, the default fleet (seed 0)."""
    from missionplan.planning.pipeline import plan

    rng = np.random.default_rng(0)
    xy = np.vstack([rng.normal([0, 0], 20, (60, 2)), rng.normal([300, 0], 20, (60, 2)),
                    rng.normal([0, 300], 20, (60, 2)), rng.normal([300, 300], 20, (60, 2))])
    lat, lon = geo.from_enu_ground(GeoOrigin(47.0, 8.0), xy)
    targets = Targets(lat, lon, np.ones(len(lat)), tuple(map(str, range(len(lat)))), "geo.csv")
    return plan(targets, default_fleet(), seed=0, clusters=4, workers=1)


def _as_plan_json(plan: dict) -> dict:
    """The document as upload/fly read it back from plan.json."""
    return json.loads(json.dumps(plan))


def test_a_log_written_from_plan_json_has_the_plan_geo_and_poses(tmp_path, fresh_plan):
    from missionplan.planning.pipeline import plan_geojson

    doc = _as_plan_json(fresh_plan.plan)
    path = tmp_path / "upload.mcap"
    with ops.GroundStation(log=path, command_line=["missionplan", "upload", "plan.json"]) as gs:
        gs.record_plan_document(doc)
    log = read_log(path)
    assert log.plan == doc
    assert log.schemas_by_topic["/plan/geo"] == "foxglove.GeoJSON"
    layers = json.loads(log.last("/plan/geo")["geojson"])
    # the same layers as a fresh plan's log, less the targets (plan.json does not hold them)
    fresh = _as_plan_json(plan_geojson(fresh_plan))
    assert layers["type"] == "FeatureCollection"
    assert layers["features"] == [f for f in fresh["features"] if f["properties"]["kind"] != "targets"]
    kinds = [f["properties"]["kind"] for f in layers["features"]]
    n = len(fresh_plan.deployment.poses)
    assert kinds.count("vehicle") == kinds.count("footprint") == n and kinds.count("cluster_center") == 4
    # one LocationFix per planned vehicle, where GroundStation.record_plan puts it for a fresh plan
    fixes = {m.data["frame_id"]: m.data for m in log.messages["/plan/poses"]}
    assert log.schemas_by_topic["/plan/poses"] == "foxglove.LocationFix"
    assert set(fixes) == {f"vehicle/{p.sysid}" for p in fresh_plan.deployment.poses}
    for p in fresh_plan.deployment.poses:
        fix = fixes[f"vehicle/{p.sysid}"]
        assert (fix["latitude"], fix["longitude"], fix["altitude"]) == (p.lat_deg, p.lon_deg, p.alt_m)


def test_a_sparse_plan_document_still_gets_its_vehicles_on_the_map(tmp_path):
    doc = {"format": "missionplan.plan", "version": 1,
           "vehicles": [{"name": "uav1", "sysid": 1, "cluster": 0, "lat_deg": 47.1, "lon_deg": 8.2,
                         "alt_m": 30.0, "yaw_deg": 90.0, "gimbal_pitch_deg": -45.0},
                        {"name": "uav2", "sysid": 2, "lat_deg": None, "lon_deg": 8.3}]}
    layers = plan_document_geojson(doc)
    assert [(f["properties"]["kind"], f["geometry"]["coordinates"]) for f in layers["features"]] == [
        ("vehicle", [8.2, 47.1])]
    path = tmp_path / "sparse.mcap"
    with Recorder(path, command_line=["x"]) as rec, ops.GroundStation(recorder=rec) as gs:
        gs.record_plan_document(doc)
    log = read_log(path)
    assert json.loads(log.last("/plan/geo")["geojson"]) == layers
    assert [m.data["frame_id"] for m in log.messages["/plan/poses"]] == ["vehicle/1"]
