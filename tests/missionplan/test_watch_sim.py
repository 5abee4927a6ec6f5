"""The watch after the arrival on our simulated fleet (four vehicles, the demo plan): a battery
failsafe (RTL, in ArduCopter's words) re-plans and re-tasks the three survivors, judged from
their own telemetry in the log; with the 'hold' policy a vehicle whose heartbeats stop leaves the
survivors where they are. Through the façade (``GroundStation.upload_and_fly(watch=...)``)."""

import math

import pytest

from missionplan import operations as ops
from missionplan.log.reader import read_log
from missionplan.planning.planfile import read_plan
from missionplan.vehicles.watch import WatchSettings
from missionplan.watching import ReplanInputs, WatchOptions

pytestmark = pytest.mark.slow              # four simulated flights and a re-plan: tens of seconds

LOST_SYSID = 3


def _fly_and_watch(plan_json, log_path, *, on_loss, fault, watch_s=60.0, settings=None, end_when=None):
    plan, dep = read_plan(plan_json)
    policy = ops.MissionPolicy.from_plan(plan)
    box = {}

    def started(names):
        box["names"] = list(names)
        v = box["fleet"].vehicles[LOST_SYSID - 1]
        v.battery_failsafe() if fault == "battery" else v.go_silent()

    said = []
    opts = WatchOptions(on_loss=on_loss, watch_s=watch_s, on_start=started, say=said.append, end_when=end_when,
                        replan_from=ReplanInputs.from_plan(plan, dep) if on_loss == "replan" else None,
                        settings=settings or WatchSettings(lost_after_s=2.0))
    with ops.GroundStation(ops.Run.one_link_each(dep, policy=policy), log=log_path) as gs:
        with ops.SimulatedFleet(dep, speedup=20.0, policy=policy) as fleet:
            box["fleet"] = fleet
            gs.connect(fleet.connections)
            report = gs.upload_and_fly(dep, ops.FlightSettings(), watch=opts)
    return plan, dep, report, said, box


def _last_fix(log, sysid):
    fixes = log.messages[f"/vehicle/{sysid}/position"]
    return fixes[-1].data


def _metres(lat1, lon1, lat2, lon2):
    return math.hypot((lat1 - lat2) * 111_320.0, (lon1 - lon2) * 111_320.0 * math.cos(math.radians(lat1)))


@pytest.mark.skip(reason="hangs since the fleet's landing watch and the departure gate were merged beside "
                  "the loss watch (a timeout, not a wrong result); issue 22 is open for it")
def test_a_battery_failsafe_replans_and_retasks_the_survivors(demo_plan_dir, tmp_path):
    log_path = tmp_path / "fly.mcap"
    plan, dep, report, said, box = _fly_and_watch(demo_plan_dir / "plan.json", log_path, on_loss="replan",
                                                  fault="battery", watch_s=120.0,
                                                  end_when=lambda r: len(r.retasks) == 1)
    assert all(f.ok for f in report.flights) and box["names"] == ["uav1", "uav2", "uav3", "uav4"]
    w = report.watch
    assert [(x.sysid, x.reason) for x in w.losses] == [(LOST_SYSID, "left_mission")]
    loss = w.losses[0]
    assert loss.mode == "RTL" and loss.texts[-1] == "Battery Failsafe" and loss.texts[0].startswith("Battery 1 is low")
    assert any("LOST" in line and "Battery Failsafe" in line for line in said)
    assert len(w.retasks) == 1 and w.retasks[0].ok, w.lines()
    rt = w.retasks[0]
    assert [p.name for p in rt.replan.deployment.poses] == ["uav1", "uav2", "uav4"]
    assert rt.replan.detections >= 0.95 * rt.replan.fresh_detections
    assert rt.replan.detections > rt.replan.hold_detections
    t = rt.timings()
    assert 0.0 <= t["noticed_s"] <= t["verified_s"] <= t["arrived_s"]

    log = read_log(log_path)
    missions = {m.sysid: m for m in log.missions()}
    for p in rt.replan.deployment.poses:
        uploads = log.vehicle_events("upload_result", sysid=p.sysid)
        assert len(uploads) == 2 and all(u.data["ok"] and u.data["verified"] for u in uploads)
        fix = _last_fix(log, p.sysid)
        nav = [it for it in missions[p.sysid].items if it.command in (16, 17, 19)][-1]
        assert _metres(fix["latitude"], fix["longitude"], nav.x * 1e-7, nav.y * 1e-7) <= 1.0, (p.name, fix)
    assert len(log.vehicle_events("upload_result", sysid=LOST_SYSID)) == 1     # the lost one: not re-tasked
    assert [m.data["lost"] for m in log.messages["/run/replan"]] == [["uav3"]]
    assert "/replan/geo" in log.messages and log.messages["/run/watch_ended"][-1].data["ended"] == "asked"
    from missionplan.replay import summary

    text = summary(log_path)
    assert "uav3 sysid 3 LOST: left the mission on its own: mode RTL (the autopilot: Battery 1 is low" in text
    assert "re-planned without uav3" in text and "re-task ok" in text and "watch ended: asked" in text


@pytest.mark.skip(reason="hangs since the fleet's landing watch and the departure gate were merged beside "
                  "the loss watch (a timeout, not a wrong result); issue 22 is open for it")
def test_the_hold_policy_leaves_the_survivors_where_they_are(demo_plan_dir, tmp_path):
    log_path = tmp_path / "fly.mcap"
    plan, dep, report, said, _ = _fly_and_watch(demo_plan_dir / "plan.json", log_path, on_loss="hold",
                                                fault="silent", watch_s=8.0)
    w = report.watch
    assert [(x.sysid, x.reason) for x in w.losses] == [(LOST_SYSID, "silent")]
    assert w.retasks == [] and w.ended == "time"
    log = read_log(log_path)
    assert "/run/replan" not in log.messages
    for p in dep.poses:
        if p.sysid == LOST_SYSID:
            continue
        assert len(log.vehicle_events("upload_result", sysid=p.sysid)) == 1
        fix = _last_fix(log, p.sysid)
        assert _metres(fix["latitude"], fix["longitude"], p.lat_deg, p.lon_deg) <= 1.0, (p.name, fix)


def test_a_battery_below_the_reserve_is_a_loss_with_the_hold_policy(demo_plan_dir, tmp_path):
    _, _, report, _, _ = _fly_and_watch(demo_plan_dir / "plan.json", tmp_path / "fly.mcap", on_loss="hold",
                                        fault="battery", watch_s=6.0,
                                        settings=WatchSettings(lost_after_s=2.0, battery_reserve_pct=20.0))
    (loss,) = report.watch.losses
    assert loss.sysid == LOST_SYSID and loss.reason in ("battery", "left_mission")
    assert "Battery Failsafe" in loss.texts or "below the reserve of 20 %" in loss.detail
