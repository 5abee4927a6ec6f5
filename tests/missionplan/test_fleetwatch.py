"""Watching the fleet: the separation monitor, the landing watch, the departure gate; and the
monitor on our simulated vehicles telling two that come too close to hold."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from missionplan import geo
from missionplan.types import Deployment, GeoOrigin, VehiclePose
from missionplan.vehicles.fleetwatch import DepartureGate, SeparationMonitor, Tracker, hold_command

ORIGIN = GeoOrigin(33.6590, -117.8495, 0.0)


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


class Sink:
    def __init__(self):
        self.events = []

    def event(self, kind, data):
        self.events.append((kind, data))


def _at(x: float, y: float) -> tuple[float, float]:
    lat, lon = geo.from_enu_ground(ORIGIN, np.array([[x, y]]))
    return float(lat[0]), float(lon[0])


def test_the_monitor_tells_both_vehicles_to_hold_and_says_why():
    clock, sink, said, holds = Clock(), Sink(), [], []
    mon = SeparationMonitor(5.0, 3.0, now=clock, sink=sink, progress=lambda k, t: said.append((k.name, t)))
    mon.hold.update(a=lambda: holds.append("a"), b=lambda: holds.append("b"))
    mon.update("a", *_at(0, 0), 20.0)
    mon.update("b", *_at(10, 0), 21.0)
    assert holds == [] and mon.min_seen[0] == pytest.approx(10.0, abs=0.01)
    clock.t += 0.5
    mon.update("b", *_at(3.0, 0), 21.0)                  # 3 m apart, 1 m vertically: too close
    assert sorted(holds) == ["a", "b"]
    kinds = [k for k, _ in sink.events]
    assert kinds.count("separation_hold") == 2
    assert any("told to hold" in t and "3.0 m from" in t for _, t in said)
    mon.update("b", *_at(2.0, 0), 21.0)                  # told once per vehicle
    assert sorted(holds) == ["a", "b"] and mon.min_seen[0] == pytest.approx(2.0, abs=0.01)
    clock.t += 2.0
    mon.update("a", *_at(0, 0), 20.0)
    assert any(k == "separation" for k, _ in sink.events)       # the periodic record
    assert mon.summary()["held"].keys() == {"a", "b"}


def test_vertically_apart_or_both_on_the_ground_is_separated():
    clock, holds = Clock(), []
    mon = SeparationMonitor(5.0, 3.0, now=clock)
    mon.hold.update(a=lambda: holds.append("a"), b=lambda: holds.append("b"))
    mon.update("a", *_at(0, 0), 20.0)
    mon.update("b", *_at(1, 0), 24.0)                    # 4 m above: separated
    mon.update("c", *_at(0, 1), 0.0, armed=False)
    mon.update("d", *_at(1, 1), 0.0, armed=False)        # two on the ground
    assert holds == []


def test_hold_commands_per_autopilot():
    ap, px4 = hold_command("ardupilot", 3), hold_command("px4", 3)
    assert ap["command"] == px4["command"] == 176 and ap["target_system"] == 3
    assert ap["param2"] == 5                             # ArduCopter LOITER
    assert (px4["param2"], px4["param3"]) == (4, 3)      # PX4 AUTO.LOITER


def _flyer(done=False, ok=True, prearm=True):
    return SimpleNamespace(done=done, result=SimpleNamespace(ok=ok) if done else None, autopilot="ardupilot",
                           t=SimpleNamespace(prearm_ok=prearm))


def test_the_tracker_watches_the_landing_on_the_pad():
    clock, sink, sent = Clock(), Sink(), []
    fl = _flyer()
    pad = _at(8, 0)
    tr = Tracker("a", 1, fl, True, pad, now=clock, send=lambda n, f: sent.append((n, f)), sink=sink)
    tr.handle("HEARTBEAT", {"base_mode": 128 | 1})
    lat, lon = _at(8.3, 0)
    tr.handle("GLOBAL_POSITION_INT", {"lat": round(lat * 1e7), "lon": round(lon * 1e7), "relative_alt": 25000})
    tr.tick()
    assert not tr.done                                   # still flying to its pose
    fl.done, fl.result = True, SimpleNamespace(ok=True)
    tr.tick()
    assert not tr.done                                   # arrived: now the return and landing
    tr.handle("GLOBAL_POSITION_INT", {"lat": round(lat * 1e7), "lon": round(lon * 1e7), "relative_alt": 0})
    tr.tick()
    assert not tr.done                                   # down, still armed
    tr.handle("HEARTBEAT", {"base_mode": 1})
    tr.tick()
    assert tr.done and tr.landing.ok and tr.landing.pad_distance_m == pytest.approx(0.3, abs=0.01)
    assert sink.events[-1][0] == "landing"
    tr2 = Tracker("b", 2, _flyer(done=True, ok=True), False, pad, now=clock, send=lambda n, f: None)
    tr2.tick()
    assert tr2.done and tr2.landing is None              # a mission that holds its pose: nothing to watch


def test_the_departure_gate_opens_when_every_live_vehicle_is_ready():
    a, b, c = _flyer(), _flyer(prearm=False), _flyer()
    gate = DepartureGate([a, b, c])
    assert not gate.may_go(a)
    assert not gate.may_go(b)                            # its checks fail: not ready
    c.done = True                                        # failed: no longer waited for
    b.t.prearm_ok = True
    assert gate.may_go(b) and gate.may_go(a)


def _pose(name, sysid, x, y, alt):
    lat, lon = _at(x, y)
    return VehiclePose(name=name, sysid=sysid, sensor_kind="camera", cluster=sysid - 1, x_enu_m=x, y_enu_m=y,
                       heading_enu_rad=0.0, lat_deg=lat, lon_deg=lon, alt_m=alt, yaw_deg=0.0,
                       gimbal_pitch_deg=None, cost=0.0)


def test_simulated_vehicles_too_close_are_both_told_to_hold():
    """Two poses 2 m apart at one altitude (a plan the separation stage would never make): on
    our simulated vehicles the monitor sees them closer than the minimum and holds both."""
    from missionplan.operations import FlightSettings, MissionPolicy, fly_simulated
    from missionplan.planning.transit import plan_transit

    dep = Deployment(origin=ORIGIN, home_lat_deg=ORIGIN.lat_deg, home_lon_deg=ORIGIN.lon_deg,
                     poses=(_pose("a", 1, 60, 1, 20.0), _pose("b", 2, 60, -1, 20.0)), idle=(),
                     coverage_fraction=1.0, expected_detections=0.0, total_cost=0.0)
    dep = replace(dep, transit=plan_transit(dep, pads_enu_m={"a": (-5.0, 0.0), "b": (5.0, 0.0)}))
    said = []
    report = fly_simulated(dep, policy=MissionPolicy(autopilot="ardupilot"), speedup=20.0,
                           settings=FlightSettings(timeout_s=8.0), recorder=None,
                           progress=lambda k, t: said.append((getattr(k, "name", k), t)))
    sep = report.separation
    assert set(sep["held"]) == {"a", "b"}, (sep, said[-5:])
    assert sep["min_seen_m"] < 5.0
    assert any(name == "separation" and "told to hold" in text for name, text in said)
    # the mode change went out to both (DO_SET_MODE to LOITER), on their own links
    assert set(sep["held"]) == {m.vehicle for m in report.missions}
