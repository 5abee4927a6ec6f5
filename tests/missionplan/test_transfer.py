"""The mission protocol state machines, driven by a fake clock and scripted messages."""

from __future__ import annotations

import math

import pytest

from missionplan.vehicles.transfer import (MAV_MISSION_RESULT, ClearTransfer, Code, DownloadTransfer,
                                  Step, UploadTransfer, ack_message, validate_items)
from missionplan.types import MissionItem


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


class Wire:
    def __init__(self) -> None:
        self.sent: list[tuple[str, dict]] = []

    def __call__(self, name: str, fields: dict) -> None:
        self.sent.append((name, dict(fields)))

    def names(self) -> list[str]:
        return [n for n, _ in self.sent]

    def take(self) -> list[tuple[str, dict]]:
        out, self.sent = self.sent, []
        return out


def make_items(n: int, *, mission_type: int = 0) -> tuple[MissionItem, ...]:
    return tuple(MissionItem(seq=i, frame=3, command=16, current=int(i == 0), autocontinue=1,
                             param1=float(i), param2=0.0, param3=0.0, param4=float("nan"),
                             x=473_977_000 + 10 * i, y=85_455_000 - 10 * i, z=20.0 + i,
                             mission_type=mission_type) for i in range(n))


def req(seq: int, *, legacy: bool = False, mission_type: int = 0, target: int = 255):
    return ("MISSION_REQUEST" if legacy else "MISSION_REQUEST_INT",
            {"target_system": target, "target_component": 190, "seq": seq,
             "mission_type": mission_type})


def ack(t: int, *, mission_type: int = 0, target: int = 255):
    return ("MISSION_ACK", {"target_system": target, "target_component": 190, "type": t,
                            "mission_type": mission_type})


def upload(n: int = 3, **kw):
    clock, wire = Clock(), Wire()
    items = kw.pop("items", None) or make_items(n)
    t = UploadTransfer(items, target_sysid=7, now=clock, send=wire, **kw)
    return t, clock, wire, items


# ---------------------------------------------------------------------- upload


def test_upload_happy_path_answers_each_request_with_item_int():
    t, clock, wire, items = upload(3)
    t.start()
    assert wire.take() == [("MISSION_COUNT", {"target_system": 7, "target_component": 1,
                                              "count": 3, "mission_type": 0})]
    for i in range(3):
        t.handle(*req(i))
        (name, f), = wire.take()
        assert name == "MISSION_ITEM_INT"
        assert f["seq"] == i and f["x"] == items[i].x and f["y"] == items[i].y
        assert f["z"] == items[i].z and f["target_system"] == 7 and f["current"] == items[i].current
        assert math.isnan(f["param4"])
    assert t.step is Step.WAIT_FINAL_ACK and not t.done
    t.handle(*ack(0))
    assert t.done and t.result.ok and t.result.code == "SUCCESS" and t.result.retries == 0
    assert t.result.acks == ("ACCEPTED",) and "sysid 7" in t.result.message
    assert t.progress == 1.0


def test_legacy_mission_request_is_answered_with_mission_item_int():
    t, clock, wire, _ = upload(2)
    t.start()
    wire.take()
    t.handle(*req(0, legacy=True))
    t.handle(*req(1, legacy=True))
    assert wire.names() == ["MISSION_ITEM_INT", "MISSION_ITEM_INT"]
    t.handle(*ack(0))
    assert t.result.ok


def test_count_resent_on_timeout_then_gives_up_after_retries():
    t, clock, wire, _ = upload(2, retries=5)
    t.start()
    clock.advance(1.49)
    t.tick()
    assert wire.names() == ["MISSION_COUNT"]
    clock.advance(0.02)
    t.tick()
    assert wire.names() == ["MISSION_COUNT"] * 2 and t.retries == 1
    for _ in range(10):
        clock.advance(1.5)
        t.tick()
    assert wire.names() == ["MISSION_COUNT"] * 6
    assert t.done and not t.result.ok and t.result.code == "TIMEOUT"
    assert "sysid 7" in t.result.message and "6 tries" in t.result.message
    assert t.result.retries == 5


def test_item_resent_after_item_timeout_and_budget_resets_on_progress():
    t, clock, wire, _ = upload(3, retries=2)
    t.start()
    t.handle(*req(0))
    wire.take()
    clock.advance(0.26)
    t.tick()
    clock.advance(0.26)
    t.tick()
    assert [f["seq"] for _, f in wire.take()] == [0, 0]
    t.handle(*req(1))                  # progress: the budget starts again
    clock.advance(0.26)
    t.tick()
    clock.advance(0.26)
    t.tick()
    assert [f["seq"] for _, f in wire.take()] == [1, 1, 1]
    assert not t.done
    clock.advance(0.26)
    t.tick()
    assert t.done and t.result.code == "TIMEOUT" and "item 1" in t.result.message


def test_early_accepted_ack_is_a_protocol_error():
    t, clock, wire, _ = upload(3)
    t.start()
    t.handle(*req(0))
    t.handle(*ack(0))
    assert t.done and not t.result.ok and t.result.code == "PROTOCOL_ERROR"
    assert "1 of 3" in t.result.message


def test_accepted_before_any_request_is_a_stale_echo_and_ignored():
    t, clock, wire, _ = upload(1)
    t.start()
    t.handle(*ack(0))
    assert not t.done and t.ignored == 1
    t.handle(*req(0))
    t.handle(*ack(0))
    assert t.result.ok


def test_stray_messages_are_ignored_and_send_nothing():
    t, clock, wire, _ = upload(2)
    t.start()
    wire.take()
    t.handle("HEARTBEAT", {"type": 2, "autopilot": 3})
    t.handle("MISSION_COUNT", {"target_system": 255, "count": 9, "mission_type": 0})
    t.handle("MISSION_ITEM_INT", {"seq": 0, "mission_type": 0})
    t.handle("STATUSTEXT", {"text": "hello"})
    t.handle(*req(5))                  # out of range
    t.handle(*req(-1))
    assert wire.sent == [] and not t.done and t.ignored == 6


def test_only_the_newest_request_is_answered():
    t, clock, wire, _ = upload(4)
    t.start()
    wire.take()
    t.handle(*req(0))
    t.handle(*req(1))
    t.handle(*req(2))
    t.handle(*req(1))                  # reordered, older than the newest: stale
    t.handle(*req(0))
    assert [f["seq"] for _, f in wire.take()] == [0, 1, 2]
    assert t.ignored == 2


def test_duplicate_request_is_answered_once_but_a_later_rerequest_again():
    t, clock, wire, _ = upload(3)
    t.start()
    wire.take()
    t.handle(*req(0))
    t.handle(*req(0))                  # duplicated by the network, same instant
    assert [f["seq"] for _, f in wire.take()] == [0]
    clock.advance(0.2)                 # the vehicle's own re-request after its timeout
    t.handle(*req(0))
    assert [f["seq"] for _, f in wire.take()] == [0]
    assert t.retries == 1


def test_mission_type_mismatch_messages_are_ignored():
    t, clock, wire, _ = upload(2)
    t.start()
    wire.take()
    t.handle(*req(0, mission_type=1))  # a fence request is not ours
    assert wire.sent == []
    t.handle(*req(0))
    t.handle(*req(1))
    t.handle(*ack(0, mission_type=2))  # a rally ACK is not ours
    assert not t.done
    t.handle(*ack(0))
    assert t.result.ok


def test_messages_addressed_to_another_ground_station_are_ignored():
    t, clock, wire, _ = upload(1, own_sysid=255)
    t.start()
    wire.take()
    t.handle(*req(0, target=254))
    assert wire.sent == []
    t.handle(*req(0, target=255))
    assert wire.names() == ["MISSION_ITEM_INT"]


def test_fence_mission_type_is_carried_on_every_message():
    items = make_items(2, mission_type=1)
    t, clock, wire, _ = upload(items=items, mission_type=1)
    t.start()
    t.handle(*req(0, mission_type=1))
    assert all(f["mission_type"] == 1 for _, f in wire.sent)


def _bad(**change):
    items = list(make_items(3))
    seq = change.pop("at", 1)
    items[seq] = MissionItem(**{**items[seq].__dict__, **change})
    return tuple(items)


@pytest.mark.parametrize("items, code, words", [
    ((), "EMPTY_MISSION", "no items"),
    (tuple(MissionItem(**{**it.__dict__, "seq": s}) for it, s in zip(make_items(3), [0, 2, 3])),
     "SEQUENCE_GAP", "seq 2"),
    (_bad(at=0, current=0), "CURRENT_INVALID", "found 0"),
    (_bad(current=1), "CURRENT_INVALID", "found 2"),
    (_bad(mission_type=2), "MISSION_TYPE_MISMATCH", "mission_type 2"),
    (_bad(frame=42), "FRAME_INVALID", "MAV_FRAME 42"),
    (_bad(x=950_000_000), "ITEM_INVALID", "latitude"),
    (_bad(y=-1_850_000_000), "ITEM_INVALID", "longitude"),
    (_bad(param2=float("inf")), "ITEM_INVALID", "param2"),
    (_bad(z=float("nan")), "ITEM_INVALID", "z"),
    (_bad(command=70000), "ITEM_INVALID", "command"),
    (_bad(autocontinue=2), "ITEM_INVALID", "autocontinue"),
])
def test_validation_happens_before_anything_is_sent(items, code, words):
    clock, wire = Clock(), Wire()
    t = UploadTransfer(items, target_sysid=3, now=clock, send=wire)
    t.start()
    assert wire.sent == []
    assert t.done and not t.result.ok and t.result.code == code
    assert words in t.result.message and "sysid 3" in t.result.message
    assert code in Code.__members__


def test_validate_items_accepts_a_good_mission():
    assert validate_items(make_items(5)) is None


def test_no_space_right_after_boot_is_retried_after_a_delay():
    t, clock, wire, _ = upload(2, no_space_retry_s=0.5, no_space_patience_s=4.0)
    t.start()
    wire.take()
    t.handle(*ack(4))                  # NO_SPACE, as ArduPilot answers for ~2 s after boot
    assert not t.done and t.step is Step.NO_SPACE_WAIT and wire.sent == []
    clock.advance(0.4)
    t.tick()
    assert wire.sent == []
    clock.advance(0.11)
    t.tick()
    assert wire.names() == ["MISSION_COUNT"]
    for _ in range(3):                 # still booting
        t.handle(*ack(4))
        clock.advance(0.5)
        t.tick()
    wire.take()
    t.handle(*req(0))
    t.handle(*req(1))
    t.handle(*ack(0))
    assert t.result.ok and t.result.retries >= 4


def test_no_space_that_persists_fails_with_no_space():
    t, clock, wire, _ = upload(2, no_space_retry_s=0.5, no_space_patience_s=2.0)
    t.start()
    for _ in range(10):
        if t.done:
            break
        t.handle(*ack(4))
        clock.advance(0.5)
        t.tick()
    assert t.done and t.result.code == "NO_SPACE" and "more items than" in t.result.message
    assert "2 items" in t.result.message


_FATAL = [v for v, n in MAV_MISSION_RESULT.items() if n not in ("ACCEPTED", "INVALID_SEQUENCE")]


@pytest.mark.parametrize("value", _FATAL)
def test_every_refusal_in_answer_to_an_item_is_mapped_to_its_name_and_words(value):
    t, clock, wire, _ = upload(3)
    t.start()
    t.handle(*req(0))
    t.handle(*req(1))
    t.handle(*ack(value))
    name, text = ack_message(value)
    assert t.done and not t.result.ok and t.result.code == name == MAV_MISSION_RESULT[value]
    assert text in t.result.message and "item 1 of 3" in t.result.message
    assert "sysid 7" in t.result.message and "\n" not in t.result.message


def test_refusal_of_count_names_the_count():
    t, clock, wire, _ = upload(3)
    t.start()
    t.handle(*ack(14))                 # DENIED
    assert t.result.code == "DENIED" and "MISSION_COUNT (3 items)" in t.result.message


def test_unknown_ack_value_is_an_error_naming_the_value():
    t, clock, wire, _ = upload(2)
    t.start()
    t.handle(*req(0))
    t.handle(*ack(99))
    assert t.result.code == "ERROR" and "99" in t.result.message


def test_invalid_sequence_mid_upload_is_not_fatal():
    t, clock, wire, _ = upload(3)
    t.start()
    t.handle(*req(0))
    t.handle(*req(1))
    t.handle(*ack(13))                 # ArduPilot NACKs a duplicated item and carries on
    assert not t.done
    t.handle(*req(2))
    t.handle(*ack(0))
    assert t.result.ok and t.result.acks == ("INVALID_SEQUENCE", "ACCEPTED")


def test_lost_final_ack_resends_last_item_and_invalid_sequence_means_verify():
    t, clock, wire, _ = upload(3)
    t.start()
    for i in range(3):
        t.handle(*req(i))
    wire.take()
    clock.advance(1.5)
    t.tick()
    assert [(n, f["seq"]) for n, f in wire.take()] == [("MISSION_ITEM_INT", 2)]
    t.handle(*ack(13))
    assert t.done and not t.result.ok and t.result.code == "ACK_LOST"
    assert t.result.needs_verification and "read-back" in t.result.message


def test_lost_final_ack_resend_answered_with_error_also_means_verify():
    t, clock, wire, _ = upload(2)
    t.start()
    t.handle(*req(0))
    t.handle(*req(1))
    clock.advance(1.5)
    t.tick()
    t.handle(*ack(1))                  # ERROR: no upload in progress any more
    assert t.result.code == "ACK_LOST" and t.result.needs_verification


def test_error_for_the_last_item_sent_once_is_a_refusal():
    t, clock, wire, _ = upload(2)
    t.start()
    t.handle(*req(0))
    t.handle(*req(1))
    t.handle(*ack(1))
    assert t.result.code == "ERROR" and not t.result.needs_verification


def test_lost_final_ack_then_accepted_after_resend_is_success():
    t, clock, wire, _ = upload(2)
    t.start()
    t.handle(*req(0))
    t.handle(*req(1))
    clock.advance(1.6)
    t.tick()
    t.handle(*ack(0))
    assert t.result.ok and t.result.retries == 1


def test_final_ack_never_comes_ends_in_ack_lost_needing_verification():
    t, clock, wire, _ = upload(2, retries=3)
    t.start()
    t.handle(*req(0))
    t.handle(*req(1))
    wire.take()
    for _ in range(10):
        clock.advance(1.5)
        t.tick()
    assert [f["seq"] for _, f in wire.sent] == [1, 1, 1]
    assert t.result.code == "ACK_LOST" and t.result.needs_verification and not t.result.ok


def test_invalid_sequence_before_resending_last_item_is_not_taken_as_done():
    t, clock, wire, _ = upload(2)
    t.start()
    t.handle(*req(0))
    t.handle(*req(1))
    t.handle(*ack(13))                 # a NACK of a duplicate of item 0, arriving late
    assert not t.done
    t.handle(*ack(0))
    assert t.result.ok


def test_rerequest_flood_is_a_protocol_error():
    t, clock, wire, _ = upload(2, retries=1)
    t.start()
    t.handle(*req(0))
    for _ in range(20):
        clock.advance(0.2)
        t.handle(*req(0))
        if t.done:
            break
    assert t.result.code == "PROTOCOL_ERROR" and "item 0 requested" in t.result.message


def test_cancel_sends_operation_cancelled():
    t, clock, wire, _ = upload(2)
    t.start()
    wire.take()
    t.cancel()
    assert wire.sent == [("MISSION_ACK", {"target_system": 7, "target_component": 1,
                                          "type": 15, "mission_type": 0})]
    assert t.result.code == "CANCELLED"


def test_nothing_happens_after_done():
    t, clock, wire, _ = upload(1)
    t.start()
    t.handle(*req(0))
    t.handle(*ack(0))
    wire.take()
    result = t.result
    t.handle(*req(0))
    clock.advance(10)
    t.tick()
    t.handle(*ack(3))
    assert wire.sent == [] and t.result is result and t.deadline is None


def test_messages_before_start_are_ignored():
    t, clock, wire, _ = upload(1)
    t.handle(*req(0))
    t.tick()
    assert wire.sent == [] and t.step is Step.IDLE


def test_bad_settings_are_refused():
    with pytest.raises(ValueError):
        UploadTransfer(make_items(1), target_sysid=1, now=Clock(), send=Wire(), timeout_s=0)
    with pytest.raises(ValueError):
        UploadTransfer(make_items(1), target_sysid=1, now=Clock(), send=Wire(), retries=-1)


# ---------------------------------------------------------------------- download


def item_msg(it: MissionItem, **change):
    f = {"target_system": 255, "target_component": 190, **it.__dict__, **change}
    return ("MISSION_ITEM_INT", f)


def count_msg(n: int, mission_type: int = 0):
    return ("MISSION_COUNT", {"target_system": 255, "target_component": 190, "count": n,
                              "mission_type": mission_type})


def download(**kw):
    clock, wire = Clock(), Wire()
    t = DownloadTransfer(target_sysid=4, now=clock, send=wire, **kw)
    return t, clock, wire


def test_download_happy_path():
    items = make_items(3)
    t, clock, wire = download()
    t.start()
    assert wire.take() == [("MISSION_REQUEST_LIST", {"target_system": 4, "target_component": 1,
                                                     "mission_type": 0})]
    t.handle(*count_msg(3))
    for i in range(3):
        (name, f), = wire.take()
        assert name == "MISSION_REQUEST_INT" and f["seq"] == i
        t.handle(*item_msg(items[i]))
    (name, f), = wire.take()
    assert name == "MISSION_ACK" and f["type"] == 0
    assert t.result.ok and len(t.items) == 3
    assert [(a.seq, a.x, a.y, a.z, a.command) for a in t.items] == \
        [(b.seq, b.x, b.y, b.z, b.command) for b in items]


def test_download_of_empty_mission_acks_and_returns_nothing():
    t, clock, wire = download()
    t.start()
    wire.take()
    t.handle(*count_msg(0))
    assert wire.names() == ["MISSION_ACK"] and t.result.ok and t.items == []


def test_download_resends_list_then_times_out():
    t, clock, wire = download(retries=2)
    t.start()
    for _ in range(5):
        clock.advance(1.5)
        t.tick()
    assert wire.names() == ["MISSION_REQUEST_LIST"] * 3
    assert t.result.code == "TIMEOUT" and "sysid 4" in t.result.message


def test_download_rerequests_a_lost_item_and_ignores_duplicates_and_strays():
    items = make_items(3)
    t, clock, wire = download()
    t.start()
    t.handle(*count_msg(3))
    t.handle(*count_msg(3))            # duplicated COUNT: ignored
    t.handle(*item_msg(items[0]))
    t.handle(*item_msg(items[0]))      # duplicate
    t.handle(*item_msg(items[2]))      # out of order
    wire.take()
    clock.advance(0.3)
    t.tick()
    assert wire.take() == [("MISSION_REQUEST_INT", {"target_system": 4, "target_component": 1,
                                                    "seq": 1, "mission_type": 0})]
    t.handle(*item_msg(items[1], mission_type=1))   # a fence item: not ours
    t.handle(*item_msg(items[1]))
    t.handle(*item_msg(items[2]))
    assert t.result.ok and [i.seq for i in t.items] == [0, 1, 2]
    assert t.ignored == 4 and t.result.retries == 1


def test_download_accepts_legacy_float_mission_item():
    t, clock, wire = download()
    t.start()
    t.handle(*count_msg(1))
    t.handle("MISSION_ITEM", {"seq": 0, "frame": 3, "command": 16, "current": 0,
                              "autocontinue": 1, "param1": 0, "param2": 0, "param3": 0,
                              "param4": 0, "x": 47.3977123, "y": 8.5455456, "z": 12.5,
                              "mission_type": 0})
    assert t.items[0].x == 473977123 and t.items[0].y == 85455456


def test_download_refusal_fails_with_words():
    t, clock, wire = download()
    t.start()
    t.handle(*ack(14))
    assert t.result.code == "DENIED" and "MISSION_REQUEST_LIST" in t.result.message


def test_download_ignores_accepted_and_invalid_sequence_echoes():
    t, clock, wire = download()
    t.start()
    t.handle(*ack(0))
    t.handle(*ack(13))
    assert not t.done


def test_download_count_change_is_a_protocol_error():
    t, clock, wire = download()
    t.start()
    t.handle(*count_msg(3))
    t.handle(*count_msg(4))
    assert t.result.code == "PROTOCOL_ERROR" and "3 to 4" in t.result.message


def test_download_ignores_count_of_another_mission_type():
    t, clock, wire = download()
    t.start()
    t.handle(*count_msg(5, mission_type=2))
    assert t.count is None and not t.done


# ---------------------------------------------------------------------- clear


def test_clear_happy_resend_and_refusal():
    clock, wire = Clock(), Wire()
    c = ClearTransfer(target_sysid=2, now=clock, send=wire)
    c.start()
    clock.advance(1.6)
    c.tick()
    assert wire.names() == ["MISSION_CLEAR_ALL"] * 2
    c.handle(*ack(0))
    assert c.result.ok and c.result.retries == 1
    c2 = ClearTransfer(target_sysid=2, now=clock, send=wire)
    c2.start()
    c2.handle(*ack(14))
    assert c2.result.code == "DENIED" and "MISSION_CLEAR_ALL" in c2.result.message
