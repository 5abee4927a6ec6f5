"""Vehicles of the same sysid on different links: recorded under their link's label, read back,
replayed, selected and shown as separate vehicles (a sysid is unique only within a link)."""

from __future__ import annotations

import io
import json
from dataclasses import replace

import pytest
from mcap.reader import make_reader

from missionplan import operations as ops
from missionplan import replay
from missionplan.console import VehicleProgress
from missionplan.errors import InputError, RecordingError
from missionplan.log.reader import read_log
from missionplan.log.topics import LOG_SCHEMA_VERSION
from missionplan.log.writer import Recorder
from missionplan.run import VehicleKey
from missionplan.types import Deployment, GeoOrigin, Mission, VehiclePose
from sitl.fleet import MockFleet


def _pose(name, sysid, link=None, lat=33.66):
    return VehiclePose(name=name, sysid=sysid, sensor_kind="camera", cluster=0, x_enu_m=0.0, y_enu_m=0.0,
                       heading_enu_rad=0.0, lat_deg=lat, lon_deg=-117.85, alt_m=20.0, yaw_deg=90.0,
                       gimbal_pitch_deg=-40.0, cost=1.0, link=link)


def _dep(*poses):
    return Deployment(origin=GeoOrigin(33.66, -117.85, 12.5), home_lat_deg=33.659, home_lon_deg=-117.849,
                      poses=tuple(poses), idle=(), coverage_fraction=1.0, expected_detections=1.0, total_cost=1.0)


def _plan_doc(dep):
    return {"format": "missionplan.plan", "version": 1, "idle": [],
            "vehicles": [{"name": p.name, "sysid": p.sysid, "cluster": p.cluster, "lat_deg": p.lat_deg,
                          "lon_deg": p.lon_deg, "alt_m": p.alt_m, "yaw_deg": p.yaw_deg,
                          **({"link": p.link} if p.link else {})} for p in dep.poses]}


# --------------------------------------------------------------------------- labels


def test_link_labels_only_where_sysids_repeat_and_by_the_documented_preference():
    a1, a2, b1 = _pose("a1", 1, "north"), _pose("a2", 2, "north"), _pose("b1", 1, "south")
    conns = {"a1": "udpin:0.0.0.0:1", "a2": "udpin:0.0.0.0:1", "b1": "udpin:0.0.0.0:2"}
    assert ops.link_labels([a1, a2, b1], conns) == {"a1": "north", "a2": "north", "b1": "south"}
    assert ops.link_labels([a1, a2, b1]) == {"a1": "north", "a2": "north", "b1": "south"}   # fleet links
    # unique sysids: no labels at all, whatever the links (runs keep /vehicle/<sysid>/)
    assert ops.link_labels([a1, a2], {"a1": "tcp:h:1", "a2": "tcp:h:2"}) == {}
    # one vehicle per link (NAME=CONN, several SITL instances that all are sysid 1): its name
    u1, u2 = _pose("uav1", 1), _pose("uav2", 1)
    assert ops.link_labels([u1, u2], {"uav1": "tcp:h:5760", "uav2": "tcp:h:5770"}) == {"uav1": "uav1",
                                                                                     "uav2": "uav2"}
    # a fleet link split over two connections, a name that cannot be a topic level, a crowd:
    # link<i>, i the link's place in the order of the vehicles
    x1, x2, y1 = _pose("x 1", 1), _pose("x2", 2), _pose("y1", 1)
    assert ops.link_labels([x1, x2, y1], {"x 1": "tcp:h:1", "x2": "tcp:h:1", "y1": "tcp:h:2"}) == \
        {"x 1": "link0", "x2": "link0", "y1": "y1"}
    assert ops.link_labels([_pose("s 1", 1), _pose("s 2", 1)], {"s 1": "tcp:h:1", "s 2": "tcp:h:2"}) == \
        {"s 1": "link0", "s 2": "link1"}
    n1, n2 = _pose("n1", 1, "north"), _pose("n2", 1, "north")
    assert ops.link_labels([n1, n2], {"n1": "tcp:h:1", "n2": "tcp:h:2"}) == {"n1": "n1", "n2": "n2"}
    # a preferred label another link would take as its fallback: no two links share a label
    assert ops.link_labels([_pose("link1", 1), _pose("q 1", 1), _pose("q 2", 2)],
                           {"link1": "tcp:h:1", "q 1": "tcp:h:2", "q 2": "tcp:h:2"}) == \
        {"link1": "link1", "q 1": "link1_1", "q 2": "link1_1"}
    # missions and (name, sysid) pairs name vehicles too; deterministic
    ms = [Mission("m1", 1, "px4", (), 0.0, 0.0), Mission("m2", 1, "px4", (), 0.0, 0.0)]
    assert ops.link_labels(ms, {"m1": "tcp:h:1", "m2": "tcp:h:2"}) == {"m1": "m1", "m2": "m2"}
    assert ops.link_labels([("m1", 1), ("m2", 1)], {"m1": "tcp:h:1", "m2": "tcp:h:2"}) == {"m1": "m1", "m2": "m2"}


# --------------------------------------------------------------------------- recorder and reader


def test_labelled_frames_events_and_missions_go_to_their_links_topics(tmp_path):
    path = tmp_path / "two.mcap"
    m = Mission("a1", 1, "px4", (), 33.0, -117.0)
    with Recorder(path, command_line=["t"]) as rec:
        north, south = rec.for_link("north"), rec.for_link("south")
        assert rec.for_link(None) is rec
        with pytest.raises(RecordingError, match="link label"):
            rec.for_link("a/b")
        north.frame("tx", 1, b"\xfd\x00", "HEARTBEAT", {"type": 6}, 1_700_000_000_000_000_000)
        south.frame("rx", 1, b"\xfd\x01", "HEARTBEAT", {"type": 2}, 1_700_000_000_000_000_001)
        rec.frame("rx", 1, b"\xfd\x02", "HEARTBEAT", {}, 1_700_000_000_000_000_002)    # an unlabelled link
        north.event("mission_ack", {"vehicle": "a1", "sysid": 1, "type": 0})
        south.event("upload_result", {"vehicle": "b1", "sysid": 1, "ok": True})
        south.event("link_rejected", {"reason": "bad crc"})
        rec.record_telemetry(VehicleKey(1, "north"), 33.0, -117.0, 20.0)
        rec.record_missions([(VehicleKey(1, "north"), m), (VehicleKey(1, "south"), replace(m, vehicle="b1"))])
        rec.record_pose(VehicleKey(1, "south"), 33.0, -117.0, 20.0)
    log = read_log(path)
    assert log.schema_version == LOG_SCHEMA_VERSION == 2
    assert {"/link/north/vehicle/1/mavlink/tx", "/link/south/vehicle/1/mavlink/rx", "/vehicle/1/mavlink/rx",
            "/link/north/vehicle/1/mission_ack", "/link/south/vehicle/1/upload_result",
            "/link/north/vehicle/1/position", "/link/north/vehicle/1/mission",
            "/link/south/vehicle/1/mission"} <= set(log.topics())
    assert log.last("/link/north/vehicle/1/mavlink/tx")["link"] == "north"
    assert "link" not in log.last("/vehicle/1/mavlink/rx")
    assert log.last("/link/south/vehicle/1/upload_result") == {"vehicle": "b1", "sysid": 1, "ok": True,
                                                               "link": "south"}
    assert log.last("/run/link_rejected")["link"] == "south"
    assert log.last("/link/south/vehicle/1/mission")["link"] == "south"
    assert log.last("/link/north/vehicle/1/position")["frame_id"] == "link/north/vehicle/1"
    assert log.last("/plan/poses")["frame_id"] == "link/south/vehicle/1"
    north_1, south_1 = VehicleKey(1, "north"), VehicleKey(1, "south")
    assert log.vehicles() == [VehicleKey(1), north_1, south_1] and log.sysids() == [1] and log.labelled
    assert [f.link for f in log.frames()] == ["north", "south", None]
    assert [f.fields for f in log.frames(vehicle=south_1)] == [{"type": 2}]
    assert len(log.frames(sysid=1)) == 3                        # a sysid alone: every link's
    assert list(log.vehicle_missions()) == [north_1, south_1]
    assert [x.vehicle for x in log.missions()] == ["a1", "b1"]
    assert log.vehicle_names() == {north_1: "a1", south_1: "b1"}
    assert len(log.vehicle_events("mission_ack", vehicle=north_1)) == 1
    assert log.vehicle_events("mission_ack", vehicle=south_1) == []
    # the mcap library's own reader reads every channel
    with open(path, "rb") as fh:
        seen = {ch.topic for _, ch, _ in make_reader(fh).iter_messages()}
    assert seen == set(log.topics())


# --------------------------------------------------------------------------- the whole way


@pytest.fixture(scope="module")
def two_link_log(tmp_path_factory):
    """A real upload to two simulated fleets that both are sysids 1 and 2 (links north and
    south), recorded, with the live progress display."""
    tmp = tmp_path_factory.mktemp("links")
    dep = _dep(_pose("a1", 1, "north", 33.661), _pose("a2", 2, "north", 33.662),
               _pose("b1", 1, "south", 33.663), _pose("b2", 2, "south", 33.664))
    north, south = MockFleet(2, autopilot="px4").start(), MockFleet(2, autopilot="px4").start()
    path = tmp / "upload.mcap"
    out = io.StringIO()
    try:
        n_conn, s_conn = north.connection_strings()[1], south.connection_strings()[1]
        run = ops.Run.connect([f"north={n_conn}", f"south={s_conn}"], dep,
                              policy=ops.MissionPolicy(autopilot="px4"))
        assert run.labels == {"a1": "north", "a2": "north", "b1": "south", "b2": "south"}
        progress = VehicleProgress(run.vehicles, stream=out, tty=False)
        with ops.GroundStation(run, progress=progress, log=path, command_line=["missionplan", "upload"]) as gs:
            gs.record_plan_document(_plan_doc(dep))
            missions, silent = gs.missions_for(dep)
            rep = ops.UploadReport(tuple(missions), tuple(gs.upload(missions, failed=silent)))
        assert rep.ok, rep.results
        held = {"a1": north.vehicle(1).mission, "b1": south.vehicle(1).mission}
    finally:
        north.stop()
        south.stop()
    return path, dep, rep, out.getvalue(), held, n_conn


def test_both_vehicles_of_one_sysid_are_recorded_apart(two_link_log):
    path, _, rep, _, held, _ = two_link_log
    log = read_log(path)
    keys = [VehicleKey(s, link) for link in ("north", "south") for s in (1, 2)]
    # sysid 0: the ground station's own broadcast HEARTBEATs, on each link
    assert log.vehicles() == [VehicleKey(s, link) for link in ("north", "south") for s in (0, 1, 2)]
    missions = log.vehicle_missions()
    assert list(missions) == keys
    by_name = {m.vehicle: m for m in rep.missions}
    assert [missions[k].vehicle for k in keys] == ["a1", "a2", "b1", "b2"]
    for k in keys:
        assert missions[k] == by_name[missions[k].vehicle]
    assert missions[keys[0]].items != missions[keys[2]].items         # same sysid, other pose
    # each vehicle's frames on its own topic: what went to north:1 is a1's mission, not b1's
    for key, name in ((VehicleKey(1, "north"), "a1"), (VehicleKey(1, "south"), "b1")):
        sent = [f for f in log.frames(vehicle=key, direction="tx") if f.msg_name == "MISSION_ITEM_INT"]
        want = {(it.seq, it.x, it.y) for it in by_name[name].items}
        assert sent and {(f.fields["seq"], f.fields["x"], f.fields["y"]) for f in sent} == want
        assert all(f.link == key.link for f in sent)
        assert len(held[name]) == len(by_name[name].items)
        rx = log.frames(vehicle=key, direction="rx")
        assert rx and all(f.sysid == 1 for f in rx)
        (result,) = log.vehicle_events("upload_result", vehicle=key)
        assert result.data["vehicle"] == name and result.data["link"] == key.link and result.data["ok"]
        acks = log.vehicle_events("mission_ack", vehicle=key)
        assert acks and all(a.data["vehicle"] == name for a in acks)
    assert {p.data["frame_id"] for p in log.messages["/plan/poses"]} == {f"link/{k.link}/vehicle/{k.sysid}"
                                                                        for k in keys}


def test_the_progress_shows_one_line_per_vehicle_not_per_sysid(two_link_log):
    _, _, _, shown, _, _ = two_link_log
    for who in ("a1 north:1", "a2 north:2", "b1 south:1", "b2 south:2"):
        assert f"  {who}: uploaded and verified" in shown.splitlines(), shown


def test_replay_summary_messages_and_export_keep_them_apart(two_link_log, tmp_path, capsys):
    path, _, rep, _, _, _ = two_link_log
    from missionplan.cli import main

    assert main(["replay", str(path)]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.startswith(("north:", "south:"))]
    assert [r[:2] for r in rows] == [["north:0", "(broadcast)"], ["north:1", "a1"], ["north:2", "a2"],
                                     ["south:0", "(broadcast)"], ["south:1", "b1"], ["south:2", "b2"]]
    rows = [r for r in rows if r[1] != "(broadcast)"]
    assert all("ok," in " ".join(r) for r in rows)
    assert main(["replay", str(path), "--vehicle", "south:1"]) == 0
    out = capsys.readouterr().out
    assert [line.split()[1] for line in out.splitlines() if line.startswith(("north:", "south:"))] == ["b1"]
    assert "  b1 (sysid 1)" in out and "a1 (sysid 1)" not in out
    assert main(["replay", str(path), "--vehicle", "a1", "--messages"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines and all(" north:1 " in line for line in lines)
    assert main(["replay", str(path), "--export", str(tmp_path / "all")]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in (tmp_path / "all").iterdir()) == sorted(
        [f"{n}.{ext}" for n in ("a1", "a2", "b1", "b2") for ext in ("plan", "waypoints")] + ["plan.json"])
    assert main(["replay", str(path), "--export", str(tmp_path / "b1"), "--vehicle", "south:1"]) == 0
    assert "south:1 only" in capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "b1").iterdir()) == ["b1.plan", "b1.waypoints"]
    back = json.loads((tmp_path / "b1" / "b1.plan").read_text())
    want = {m.vehicle: m for m in rep.missions}["b1"]
    assert len(back["mission"]["items"]) >= len(want.items) - 1


def test_an_ambiguous_or_unknown_vehicle_is_one_line_naming_what_exists(two_link_log, tmp_path, capsys):
    path, _, _, _, _, n_conn = two_link_log
    from missionplan.cli import main

    for spec, why in (("1", "sysid 1 is on several links in this log (north:1 (a1), south:1 (b1))"),
                      ("east:1", "no vehicle east:1 in this log"),
                      ("north:7", "no vehicle north:7"),
                      ("uav9", "no vehicle 'uav9'"),
                      ("9", "no vehicle with sysid 9")):
        for mode in ([], ["--messages"], ["--export", str(tmp_path / "x")], ["--to", "udpout:127.0.0.1:9"]):
            assert main(["replay", str(path), "--vehicle", spec, *mode]) == 2
            out, err = capsys.readouterr()
            lines = err.strip().splitlines()
            assert out == "" and len(lines) == 1 and why in lines[0], (spec, mode, err)
            if spec != "1":
                assert "vehicles recorded: north:1 (a1), north:2 (a2), south:1 (b1), south:2 (b2)" in lines[0]
    assert not (tmp_path / "x").exists()
    with pytest.raises(InputError, match="several links"):
        replay.summary(path, sysid=2)
    assert replay.select_vehicle(read_log(path), "b2") == VehicleKey(2, "south")
    # two vehicles of sysid 1 over one --reupload link: refused before anything is sent or logged
    assert main(["replay", str(path), "--reupload", n_conn, "--log", str(tmp_path / "re.mcap")]) == 2
    err = capsys.readouterr().err
    assert "north:1 (a1) and south:1 (b1) both have sysid 1" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "re.mcap").exists()


def test_reupload_by_vehicle_name_keeps_the_links_apart_in_the_new_log(two_link_log, tmp_path):
    path, _, _, _, _, _ = two_link_log
    north, south = MockFleet(2, autopilot="px4").start(), MockFleet(2, autopilot="px4").start()
    try:
        conns = {"a1": north.connection_strings()[1], "a2": north.connection_strings()[2],
                 "b1": south.connection_strings()[1], "b2": south.connection_strings()[2]}
        with Recorder(tmp_path / "re.mcap", command_line=["t"]) as rec:
            results = replay.reupload(path, conns, recorder=rec, sysids=["north:1", "b1"])
        assert [r.vehicle for r in results] == ["a1", "b1"] and all(r.ok for r in results), results
    finally:
        north.stop()
        south.stop()
    log = read_log(tmp_path / "re.mcap")
    # one uploaded vehicle per link in this run: labelled by vehicle name (each link also hears
    # the other vehicle of its fleet, recorded under the same label)
    a1, b1 = VehicleKey(1, "a1"), VehicleKey(1, "b1")
    assert list(log.vehicle_missions()) == [a1, b1]
    assert [m.vehicle for m in log.missions()] == ["a1", "b1"]
    for key in (a1, b1):
        assert any(f.msg_name == "MISSION_COUNT" for f in log.frames(vehicle=key, direction="tx"))
        assert log.vehicle_events("upload_result", vehicle=key)[-1].data["ok"]


@pytest.mark.timeout(180)
def test_fly_two_vehicles_of_one_sysid_each_on_its_own_topic(tmp_path):
    dep = _dep(_pose("uav1", 1, lat=33.6592), _pose("uav2", 1, lat=33.6588))
    path = tmp_path / "fly.mcap"
    out = io.StringIO()
    run = ops.Run.one_link_each(dep)             # the simulated fleet: a link per vehicle
    assert run.labels == {"uav1": "uav1", "uav2": "uav2"}
    progress = VehicleProgress(run.vehicles, stream=out, tty=False)
    with Recorder(path, command_line=["t"]) as rec:
        report = ops.fly_simulated(dep, speedup=40.0, recorder=rec, progress=progress,
                                   settings=ops.FlightSettings(timeout_s=60))
    assert report.ok, report
    log = read_log(path)
    for p in dep.poses:
        key = VehicleKey(1, p.name)
        fixes = log.messages[f"/link/{p.name}/vehicle/1/position"]
        assert fixes[-1].data["frame_id"] == f"link/{p.name}/vehicle/1"
        assert abs(fixes[-1].data["latitude"] - p.lat_deg) < 2e-5
        (result,) = log.vehicle_events("flight_result", vehicle=key)
        assert result.data["vehicle"] == p.name and result.data["ok"]
    text = replay.summary(path)
    assert text.count("holding pose after") == 2 and "uav1:1 uav1" in text and "uav2:1 uav2" in text
    lines = out.getvalue().splitlines()
    assert any(line.startswith("  uav1 uav1:1: ") for line in lines)
    assert any(line.startswith("  uav2 uav2:1: ") for line in lines)
    from missionplan.vehicles.flightreport import arrival_table
    table = arrival_table(report.missions, report.uploads, report.flights)
    assert table.count("holding pose") == 2


@pytest.fixture(scope="module")
def two_link_plan(tmp_path_factory, demo_plan_dir):
    """The default plan, its four vehicles as sysids 1 and 2 on links north and south."""
    doc = json.loads((demo_plan_dir / "plan.json").read_text())
    path = tmp_path_factory.mktemp("plan2") / "plan.json"
    for i, v in enumerate(doc["vehicles"]):
        v["sysid"], v["link"] = 1 + i % 2, ("north", "south")[i // 2]
    path.write_text(json.dumps(doc))
    return path, [(v["name"], v["link"], v["sysid"]) for v in doc["vehicles"]]


def test_cli_upload_over_two_links_records_and_shows_each_vehicle(two_link_plan, tmp_path, capsys):
    from missionplan.cli import main

    path, vehicles = two_link_plan
    north, south = MockFleet(2).start(), MockFleet(2).start()
    log = tmp_path / "up.mcap"
    try:
        code = main(["-v", "upload", str(path), "--connect", f"north={north.connection_strings()[1]}",
                     "--connect", f"south={south.connection_strings()[1]}", "--log", str(log)])
        out = capsys.readouterr().out
        assert code == 0, out
    finally:
        north.stop()
        south.stop()
    for name, link, sysid in vehicles:
        assert f"  {name} {link}:{sysid}: uploaded and verified" in out.splitlines(), out
    rec = read_log(log)
    assert [str(k) for k in rec.vehicle_missions()] == ["north:1", "north:2", "south:1", "south:2"]
    assert {p.data["frame_id"] for p in rec.messages["/plan/poses"]} == \
        {f"link/{link}/vehicle/{sysid}" for _, link, sysid in vehicles}
    assert main(["replay", str(log)]) == 0
    shown = capsys.readouterr().out
    for name, link, sysid in vehicles:
        (row,) = [line for line in shown.splitlines() if line.startswith(f"{link}:{sysid} ")]
        assert row.split()[1] == name and "verified" in row


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_cli_fly_sim_with_repeated_sysids_flies_and_shows_every_vehicle(two_link_plan, tmp_path, capsys):
    from missionplan.cli import main

    path, vehicles = two_link_plan
    log = tmp_path / "fly.mcap"
    code = main(["fly", str(path), "--sim", "--speedup", "40", "--timeout-s", "120", "--log", str(log),
                 "--watch-s", "0"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert out.count("holding pose") >= 4          # the arrival table: one row per vehicle
    rec = read_log(log)
    # the simulated fleet gives every vehicle its own link: labelled by the vehicle's name
    assert [str(k) for k in rec.vehicle_missions()] == sorted(f"{n}:{s}" for n, _, s in vehicles)
    assert main(["replay", str(log)]) == 0
    assert capsys.readouterr().out.count("holding pose after") == 4


def test_cli_reupload_over_the_recorded_links_by_label(two_link_log, tmp_path, capsys):
    path, _, _, _, _, n_conn = two_link_log
    from missionplan.cli import main

    # every vehicle needs a link; an unknown label or name is named with what the log has
    for args, why in ((["--reupload", f"north={n_conn}", "--reupload", f"mars={n_conn}"],
                       "no vehicle, link or sysid 'mars'"),
                      (["--reupload", f"north={n_conn}"], "no connection given for vehicle(s) b1, b2"),
                      (["--reupload", f"north={n_conn}", "--reupload", f"a1={n_conn}"],
                       "vehicle a1 (sysid 1) already has a connection")):
        assert main(["replay", str(path), *args, "--log", str(tmp_path / "bad.mcap")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and why in err[0], (args, err)
    assert not (tmp_path / "bad.mcap").exists()
    north, south = MockFleet(2, autopilot="px4").start(), MockFleet(2, autopilot="px4").start()
    try:
        new = tmp_path / "re.mcap"
        assert main(["replay", str(path), "--reupload", f"north={north.connection_strings()[1]}",
                     "--reupload", f"south={south.connection_strings()[1]}", "--log", str(new)]) == 0
        held = {("north", s): north.vehicle(s).mission for s in (1, 2)}
        held.update({("south", s): south.vehicle(s).mission for s in (1, 2)})
    finally:
        north.stop()
        south.stop()
    old = read_log(path).vehicle_missions()
    for (link, sysid), items in held.items():
        assert [(i.x, i.y, i.command) for i in items] == [
            (i.x, i.y, i.command) for i in old[VehicleKey(sysid, link)].items]
    log = read_log(new)
    assert sorted(m.vehicle for m in log.missions()) == ["a1", "a2", "b1", "b2"]
    assert len(log.vehicle_missions()) == 4            # four vehicles, two sysids: kept apart
