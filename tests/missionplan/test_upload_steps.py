"""The upload job and the heartbeat wait as step machines on a fake clock (no sockets)."""

from missionplan.vehicles.mission import build_mission
from missionplan.types import VehiclePose
from missionplan.vehicles.upload import HeartbeatStep, HeartbeatWait, TransferSettings, UploadJob, UploadStep

POSE = VehiclePose(name="uav1", sysid=3, sensor_kind="camera", cluster=0, x_enu_m=0.0, y_enu_m=0.0,
                   heading_enu_rad=0.0, lat_deg=33.66, lon_deg=-117.85, alt_m=30.0, yaw_deg=90.0,
                   gimbal_pitch_deg=-40.0, cost=1.0)
HB_ARDUPILOT = {"autopilot": 3, "type": 2, "base_mode": 0, "custom_mode": 0}
HB_PX4 = {"autopilot": 12, "type": 2, "base_mode": 0, "custom_mode": 0}
HB_GCS = {"autopilot": 8, "type": 6, "base_mode": 0, "custom_mode": 0}


class Clock:
    t = 50.0

    def __call__(self):
        return self.t


def _job(autopilot="ardupilot", **kw):
    clock, sent = Clock(), []
    m = build_mission(POSE, autopilot=autopilot, home_lat_deg=33.659, home_lon_deg=-117.849)
    job = UploadJob(m, now=clock, send=lambda n, f: sent.append((n, f)), connection="udpout:127.0.0.1:1",
                    settings=TransferSettings(), **kw)
    return job, clock, sent, m


def test_heartbeat_timeout_on_the_fake_clock_names_the_vehicle_and_the_signing_problem():
    job, clock, sent, _ = _job(heartbeat_timeout_s=10.0,
                               why_silent=lambda s: "its heartbeats arrive unsigned and are refused")
    clock.t += 9.9
    job.tick()
    assert not job.done
    job.handle("HEARTBEAT", HB_GCS)          # another ground station: not the vehicle
    clock.t += 0.2
    job.tick()
    assert job.done and not job.result.ok and not sent
    assert job.result.error == ("no heartbeat from sysid 3 on udpout:127.0.0.1:1 within 10 s: its "
                                "heartbeats arrive unsigned and are refused")


def test_profile_mismatch_is_refused_before_anything_is_sent():
    job, clock, sent, _ = _job(autopilot="ardupilot")
    job.handle("HEARTBEAT", HB_PX4)
    assert job.done and not job.result.ok and "use --autopilot px4" in job.result.error and not sent


def test_full_upload_and_verify_on_the_fake_clock():
    events = []

    class Sink:
        def event(self, kind, payload):
            events.append((kind, payload))

    job, clock, sent, m = _job(sink=Sink())
    assert job.phase is UploadStep.HEARTBEAT
    job.handle("HEARTBEAT", HB_ARDUPILOT)
    assert job.phase is UploadStep.UPLOAD
    assert sent[-1][0] == "MISSION_COUNT" and sent[-1][1]["count"] == len(m.items)
    for it in m.items:
        job.handle("MISSION_REQUEST", {"seq": it.seq, "target_system": 255, "target_component": 190,
                                       "mission_type": 0})
        assert sent[-1][0] == "MISSION_ITEM_INT" and sent[-1][1]["seq"] == it.seq
    job.handle("MISSION_ACK", {"type": 0, "target_system": 255, "target_component": 190, "mission_type": 0})
    assert sent[-1][0] == "MISSION_REQUEST_LIST"                 # read-back
    assert job.phase is UploadStep.VERIFY
    job.handle("MISSION_COUNT", {"count": len(m.items), "target_system": 255, "target_component": 190,
                                 "mission_type": 0})
    # ArduPilot's read-back keeps READBACK_WINDOW requests in flight: each item in hand asks
    # for the next one not yet requested
    from missionplan.vehicles.upload import READBACK_WINDOW
    window = READBACK_WINDOW["ardupilot"]
    requested = lambda: [f["seq"] for n, f in sent if n == "MISSION_REQUEST_INT"]  # noqa: E731
    assert requested() == list(range(min(window, len(m.items))))
    for it in m.items:
        assert it.seq in requested()
        f = {k: getattr(it, k) for k in ("seq", "frame", "command", "current", "autocontinue", "param1",
                                         "param2", "param3", "param4", "x", "y", "z", "mission_type")}
        job.handle("MISSION_ITEM_INT", {**f, "target_system": 255, "target_component": 190})
    assert requested() == list(range(len(m.items)))              # each asked once
    assert job.done and job.result.ok and job.result.verified, job.result
    assert job.phase is UploadStep.DONE
    # events name the phase by its plain word, as the log has always recorded it
    assert [p["phase"] for k, p in events if k == "mission_ack"] == ["upload"]
    assert [p["phase"] for k, p in events if k == "transfer"] == ["upload", "verify"]
    assert all(type(p["phase"]) is str for k, p in events if "phase" in p)


def test_timeouts_and_retries_run_on_the_fake_clock():
    job, clock, sent, _ = _job()
    job.handle("HEARTBEAT", HB_ARDUPILOT)
    n_counts = 0
    for _ in range(200):                     # the vehicle never answers
        clock.t += 0.5
        job.tick()
        n_counts = sum(1 for n, _ in sent if n == "MISSION_COUNT")
        if job.done:
            break
    assert job.done and not job.result.ok
    s = TransferSettings()
    assert n_counts == s.attempts * (s.retries + 1)              # every resend, every attempt
    assert job.result.elapsed_s < 3 * 6 * 1.5 + 2


def _px4_drops_the_transfer(job, sent, at_seq: int) -> None:
    """PX4 after 5 s of its clock without an item: "Operation timeout", idle; the next item is
    refused with "IGN MISSION_ITEM: No transfer" and MISSION_ACK ERROR."""
    to_us = {"target_system": 255, "target_component": 190, "mission_type": 0}
    job.handle("MISSION_REQUEST", {"seq": 0, **to_us})
    for seq in range(1, at_seq + 1):
        job.handle("MISSION_REQUEST_INT", {"seq": seq, **to_us})
    job.handle("STATUSTEXT", {"severity": 2, "text": "Operation timeout"})
    job.handle("STATUSTEXT", {"severity": 2, "text": "IGN MISSION_ITEM: No transfer"})
    job.handle("MISSION_ACK", {"type": 1, **to_us})


def test_a_transfer_px4_dropped_is_sent_again_from_the_start_and_its_words_are_kept():
    progress = []
    job, clock, sent, m = _job(autopilot="px4", progress=lambda key, text: progress.append(text))
    job.handle("HEARTBEAT", HB_PX4)
    _px4_drops_the_transfer(job, sent, 2)
    assert not job.done
    assert [n for n, _ in sent].count("MISSION_COUNT") == 2              # from the start again
    names = [n for n, _ in sent]
    again = len(names) - 1 - names[::-1].index("MISSION_COUNT")
    assert sent[again - 1][0] == "MISSION_ACK" and sent[again - 1][1]["type"] == 15   # cancel first
    assert any("(attempt 2 after ERROR; the vehicle said: \"Operation timeout\"; \"IGN MISSION_ITEM: "
               "No transfer\")" in t for t in progress), progress
    for _ in range(2):
        _px4_drops_the_transfer(job, sent, 1)
    assert job.done and not job.result.ok
    assert [n for n, _ in sent].count("MISSION_COUNT") == TransferSettings().attempts
    assert job.result.error.endswith('(the vehicle said: "Operation timeout"; "IGN MISSION_ITEM: No '
                                     'transfer")'), job.result.error
    assert "MISSION_ACK ERROR" in job.result.error


def test_readiness_texts_are_not_quoted_as_the_reason_an_upload_failed():
    job, clock, sent, m = _job(autopilot="px4")
    job.handle("HEARTBEAT", HB_PX4)
    job.handle("STATUSTEXT", {"severity": 2, "text": "Preflight Fail: ekf2 missing data"})
    for _ in range(3):
        _px4_drops_the_transfer(job, sent, 1)
    assert job.done and "Preflight" not in job.result.error, job.result.error


def test_interrupt_says_what_the_vehicle_is_left_with():
    job, clock, sent, _ = _job()
    job.interrupt()
    assert "mission is unchanged" in job.result.error

    job, clock, sent, m = _job()
    job.handle("HEARTBEAT", HB_ARDUPILOT)
    job.handle("MISSION_REQUEST", {"seq": 0, "target_system": 255, "target_component": 190, "mission_type": 0})
    job.interrupt()
    assert "may now be partial" in job.result.error and not job.result.ok


def test_heartbeat_waits_are_independent():
    clock = Clock()
    a = HeartbeatWait(1, now=clock, timeout_s=2.0, connection="c")
    b = HeartbeatWait(2, now=clock, timeout_s=2.0, connection="c")
    b.handle("HEARTBEAT", HB_GCS)            # another ground station: still waiting
    assert b.step is HeartbeatStep.WAITING and not b.done
    a.handle("HEARTBEAT", HB_PX4)
    assert a.done and a.step is HeartbeatStep.HEARD and a.autopilot == "px4" and not b.done
    clock.t += 2.5
    b.tick()
    assert b.done and b.step is HeartbeatStep.FAILED and b.autopilot is None
    assert b.error == "no heartbeat from sysid 2 on c within 2 s"
    b.handle("HEARTBEAT", HB_PX4)            # too late: the wait has ended
    assert b.step is HeartbeatStep.FAILED and b.autopilot is None
