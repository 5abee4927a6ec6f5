"""MAVLink result names, in one table each: ``MAV_MISSION_RESULT`` (with plain words) and
``MAV_RESULT``, by value as common.xml defines them.

The ground side's step machines (``transfer``, ``flight``) and the log reader (``replay``)
take their names from here; this module imports nothing, so none of them needs pymavlink to
name a result. ``tests/missionplan/test_constants.py`` checks every table against pymavlink's
generated dialect.
"""

from __future__ import annotations

__all__ = ["MAV_MISSION_RESULT", "MISSION_RESULT_TEXT", "MAV_RESULT"]

#: MAV_MISSION_RESULT by value, named without the ``MAV_MISSION_`` prefix.
MAV_MISSION_RESULT: dict[int, str] = {
    0: "ACCEPTED",
    1: "ERROR",
    2: "UNSUPPORTED_FRAME",
    3: "UNSUPPORTED",
    4: "NO_SPACE",
    5: "INVALID",
    6: "INVALID_PARAM1",
    7: "INVALID_PARAM2",
    8: "INVALID_PARAM3",
    9: "INVALID_PARAM4",
    10: "INVALID_PARAM5_X",
    11: "INVALID_PARAM6_Y",
    12: "INVALID_PARAM7",
    13: "INVALID_SEQUENCE",
    14: "DENIED",
    15: "OPERATION_CANCELLED",
}

#: Each MAV_MISSION_RESULT in plain words (what a one-line error says).
MISSION_RESULT_TEXT: dict[str, str] = {
    "ACCEPTED": "mission accepted",
    "ERROR": "the vehicle reported a generic mission error",
    "UNSUPPORTED_FRAME": "the vehicle does not support the coordinate frame of an item",
    "UNSUPPORTED": "the vehicle does not support a command or the mission type",
    "NO_SPACE": "the mission has more items than the vehicle can store",
    "INVALID": "one of an item's parameters is invalid",
    "INVALID_PARAM1": "param1 of an item is invalid",
    "INVALID_PARAM2": "param2 of an item is invalid",
    "INVALID_PARAM3": "param3 of an item is invalid",
    "INVALID_PARAM4": "param4 of an item is invalid",
    "INVALID_PARAM5_X": "x (latitude) of an item is invalid",
    "INVALID_PARAM6_Y": "y (longitude) of an item is invalid",
    "INVALID_PARAM7": "z (altitude) of an item is invalid",
    "INVALID_SEQUENCE": "an item arrived out of sequence",
    "DENIED": "the vehicle denied the transfer (armed, busy or not accepting missions)",
    "OPERATION_CANCELLED": "the vehicle cancelled the transfer",
}

#: MAV_RESULT (a COMMAND_ACK's result) by value, named without the ``MAV_RESULT_`` prefix.
MAV_RESULT: dict[int, str] = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    7: "COMMAND_LONG_ONLY",
    8: "COMMAND_INT_ONLY",
}
