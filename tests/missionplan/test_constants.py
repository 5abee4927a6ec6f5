"""The pure state machines (transfer; flight has its own check) and the log reader take the few
MAVLink numbers and names they need from ``vehicles.mavlink_names`` (or keep them) so they run
without pymavlink; these must be the dialect's."""

import pytest
from pymavlink.dialects.v20 import ardupilotmega as m

from missionplan.vehicles import mavlink_names, transfer


def _dialect(enum_name: str, prefix: str) -> dict[int, str]:
    return {v: e.name.removeprefix(prefix) for v, e in m.enums[enum_name].items()
            if not e.name.endswith("_ENUM_END")}


@pytest.mark.parametrize("table, enum_name, prefix", [
    (mavlink_names.MAV_MISSION_RESULT, "MAV_MISSION_RESULT", "MAV_MISSION_"),
    (mavlink_names.MAV_RESULT, "MAV_RESULT", "MAV_RESULT_"),
])
def test_result_tables_are_the_dialects(table, enum_name, prefix):
    assert table == _dialect(enum_name, prefix)


def test_every_mission_result_has_its_words_and_a_transfer_code():
    assert set(mavlink_names.MISSION_RESULT_TEXT) == set(mavlink_names.MAV_MISSION_RESULT.values())
    refusals = {n for n in mavlink_names.MAV_MISSION_RESULT.values() if n != "ACCEPTED"}
    assert refusals <= set(transfer.Code.__members__)
    assert transfer.MAV_MISSION_RESULT is mavlink_names.MAV_MISSION_RESULT


def test_the_log_reader_names_results_from_the_one_table():
    from missionplan import replay

    for value, name in mavlink_names.MAV_MISSION_RESULT.items():
        assert replay._result_name(value) == name
    assert replay._result_name(99) == "99"


def test_frames_and_autopilot_numbers_are_the_dialects():
    assert transfer._MISSION_FRAME == m.MAV_FRAME_MISSION
    assert m.MAV_FRAME_GLOBAL_RELATIVE_ALT in transfer._GLOBAL_FRAMES
    assert m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT in transfer._GLOBAL_FRAMES
    assert m.MAV_FRAME_LOCAL_NED in transfer._LOCAL_FRAMES
