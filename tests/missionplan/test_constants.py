"""The pure state machines (transfer; flight has its own check) keep the few MAVLink numbers they need
so they run without pymavlink; these must be the dialect's."""

from pymavlink.dialects.v20 import ardupilotmega as m

from missionplan.vehicles import transfer


def test_mission_results_are_the_dialects():
    enum = {v: e.name.removeprefix("MAV_MISSION_") for v, e in m.enums["MAV_MISSION_RESULT"].items()
            if not e.name.endswith("_ENUM_END")}
    assert transfer.MAV_MISSION_RESULT == enum


def test_frames_and_autopilot_numbers_are_the_dialects():
    assert transfer._MISSION_FRAME == m.MAV_FRAME_MISSION
    assert m.MAV_FRAME_GLOBAL_RELATIVE_ALT in transfer._GLOBAL_FRAMES
    assert m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT in transfer._GLOBAL_FRAMES
    assert m.MAV_FRAME_LOCAL_NED in transfer._LOCAL_FRAMES
