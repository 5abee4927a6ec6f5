"""Replay of recorded logs: summary, messages, export, re-sending frames over real sockets."""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from missionplan import replay
from missionplan.errors import InputError, LinkError, LogFormatError
from missionplan.log.reader import read_log
from missionplan.log.writer import Recorder
from missionplan.types import Mission, MissionItem, UploadResult


def _mission(sysid: int, n: int = 5, autopilot: str = "ardupilot") -> Mission:
    items = [MissionItem(0, 0, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, 473977420, 85455940, 0.0)]
    items += [MissionItem(i, 3, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, 473977420 + 150 * i * sysid,
                          85455940 + 90 * i, 20.0 + i) for i in range(1, n)]
    return Mission(vehicle=f"uav{sysid}", sysid=sysid, autopilot=autopilot, items=tuple(items),
                   home_lat_deg=47.397742, home_lon_deg=8.545594, home_alt_m=488.0)


def _record_upload(rec: Recorder, mission: Mission, t_ns: int, gaps_ns) -> int:
    """Record the frames of one clean upload with the given gaps; returns the end time."""
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    veh = mavlink2.MAVLink(None, srcSystem=mission.sysid, srcComponent=1)
    gaps = iter(gaps_ns)

    def put(direction, mav, msg):
        nonlocal t_ns
        fields = msg.to_dict()
        fields.pop("mavpackettype", None)
        rec.frame(direction, mission.sysid, bytes(msg.pack(mav)), msg.get_type(), fields, t_ns)
        t_ns += next(gaps)

    rec.record_mission(mission)
    put("rx", veh, veh.heartbeat_encode(2, 3, 0, 0, 4))
    put("tx", gcs, gcs.mission_count_encode(mission.sysid, 1, len(mission.items), 0))
    for it in mission.items:
        put("rx", veh, veh.mission_request_int_encode(255, 190, it.seq, 0))
        put("tx", gcs, gcs.mission_item_int_encode(
            mission.sysid, 1, it.seq, it.frame, it.command, it.current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, 0))
    put("rx", veh, veh.mission_ack_encode(255, 190, 0, 0))
    rec.event("mission_ack", {"vehicle": mission.vehicle, "sysid": mission.sysid, "type": 0,
                              "result": "ACCEPTED"}, time_ns=t_ns)
    rec.event("upload_result", UploadResult(mission.vehicle, mission.sysid, True, len(mission.items),
                                            1, 0.42, True))
    return t_ns


@pytest.fixture()
def fleet_log(tmp_path) -> tuple[Path, list[Mission], dict]:
    path = tmp_path / "fleet.mcap"
    missions = [_mission(1), _mission(2, n=3)]
    plan = {"format": "missionplan.plan", "version": 1, "idle": ["spare"],
            "clusters": {"k": 2}, "coverage": {"fraction_inside": 0.875},
            "vehicles": [{"name": m.vehicle, "sysid": m.sysid, "cluster": i, "lat_deg": 47.39,
                          "lon_deg": 8.54, "alt_m": 20.0, "yaw_deg": 90.0}
                         for i, m in enumerate(missions)]}
    with Recorder(path, command_line=["missionplan", "plan", "--targets", "geo.csv"]) as rec:
        rec.record_inputs({"targets_file": "geo.csv", "targets_sha256": "0f" * 32, "seed": 3})
        rec.record_plan(plan)
        t = time.time_ns()
        for m in missions:
            t = _record_upload(rec, m, t, [3_000_000] * 100)
    return path, missions, plan


# --------------------------------------------------------------------------- summary, messages


def test_summary_shows_timeline_and_each_vehicle(fleet_log):
    path, missions, _ = fleet_log
    text = replay.summary(path)
    assert "complete" in text and "recovered" not in text
    assert "command: missionplan plan --targets geo.csv" in text
    assert "targets geo.csv (sha256 0f0f0f0f0f0f…)" in text and "seed 3" in text
    assert "plan: 2 vehicle(s) deployed, 1 idle (spare), 2 cluster(s), 87.5 % of targets" in text
    rows = {int(line.split()[0]): line.split() for line in text.splitlines()
            if line.strip() and line.split()[0].isdigit()}
    assert set(rows) == {1, 2}
    for m in missions:
        row = rows[m.sysid]
        n = len(m.items)
        assert row[1:5] == [m.vehicle, str(n), str(1 + n), str(2 + n)], row   # items, tx, rx
        line = " ".join(row)
        assert "1, last ACCEPTED" in line
        assert f"ok, {n} items, 1 retry, 0.42 s, verified" in line


def test_summary_reads_the_plan_json_inputs_layout(tmp_path):
    path = tmp_path / "inputs.mcap"
    with Recorder(path, command_line=["x"]) as rec:
        rec.record_inputs({"targets": {"file": "geo.csv", "sha256": "ab" * 32, "count": 40},
                           "fleet": {"source": "fleet.toml", "vehicle": [{}, {}, {}]}, "seed": 0})
    assert "inputs: targets geo.csv (40 targets, sha256 abababababab…), fleet fleet.toml " \
           "(3 vehicles), seed 0" in replay.summary(path)


def test_summary_of_a_truncated_log_says_what_was_recovered(fleet_log, tmp_path):
    path, _, _ = fleet_log
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    log = read_log(cut)
    text = replay.summary(cut)
    assert "truncated" in text
    assert f"recovered: {log.message_count} messages from the first {log.recovered_bytes} of " \
           f"{len(data) * 2 // 3} bytes" in text


def test_messages_lists_the_conversation_of_one_vehicle(fleet_log):
    path, missions, _ = fleet_log
    lines = list(replay.messages(path, sysid=2))
    n = len(missions[1].items)
    assert len(lines) == 2 + 2 * n + 1
    assert all(" sysid 2 " in line for line in lines)
    assert "tx -> sysid 2   MISSION_COUNT" in lines[1] and "count=3" in lines[1]
    items = [line for line in lines if "MISSION_ITEM_INT" in line]
    assert [int(line.split("seq=")[1].split()[0]) for line in items] == list(range(n))
    assert "type=ACCEPTED" in lines[-1]
    times = [float(line.split("s")[0]) for line in lines]
    assert times == sorted(times)
    assert len(list(replay.messages(path))) == sum(2 + 2 * len(m.items) + 1 for m in missions)


# --------------------------------------------------------------------------- export


def test_export_writes_the_recorded_missions_and_plan(fleet_log, tmp_path):
    from missionplan.vehicles.missionfiles import write_exports

    path, missions, plan = fleet_log
    out = tmp_path / "again"
    written = replay.export(path, out)
    names = sorted(p.name for p in written)
    assert names == sorted(["plan.json", "uav1.waypoints", "uav1.plan", "uav2.waypoints", "uav2.plan"])
    assert json.loads((out / "plan.json").read_text()) == plan
    # byte for byte what the exporter writes for the original missions
    ref = tmp_path / "ref"
    for p in write_exports(missions, ref):
        assert (out / p.name).read_bytes() == p.read_bytes(), p.name


def test_export_replaces_its_own_files_but_never_the_log_or_a_foreign_file(fleet_log, tmp_path):
    path, _, _ = fleet_log
    out = tmp_path / "again"
    replay.export(path, out)
    assert len(replay.export(path, out)) == 5              # its own files: replaced
    notes = out / "uav2.plan"
    notes.write_text("my notes\n")
    with pytest.raises(InputError, match=r"--export .*uav2.plan: exists and is not a QGC .plan mission"):
        replay.export(path, out)
    assert notes.read_text() == "my notes\n"
    notes.unlink()
    log_in_out = out / "plan.json"
    log_in_out.unlink()
    path.rename(log_in_out)                                 # the log read, under an output's name
    with pytest.raises(InputError, match="an input of this run"):
        replay.export(log_in_out, out)
    assert log_in_out.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_export_of_a_log_without_missions_fails(tmp_path):
    path = tmp_path / "empty.mcap"
    with Recorder(path, command_line=["x"]):
        pass
    with pytest.raises(LogFormatError, match="no missions recorded"):
        replay.export(path, tmp_path / "out")
    with pytest.raises(LogFormatError, match="no missions recorded"):
        replay.reupload(path, "udpout:127.0.0.1:9")


def test_nan_params_of_a_mission_survive_the_log(tmp_path):
    path = tmp_path / "px4.mcap"
    m = _mission(4, autopilot="px4")
    items = list(m.items)
    items[1] = MissionItem(**{**items[1].__dict__, "param4": math.nan})
    m = Mission(**{**m.__dict__, "items": tuple(items)})
    with Recorder(path, command_line=["x"]) as rec:
        rec.record_mission(m)
    (back,) = read_log(path).missions()
    assert math.isnan(back.items[1].param4)
    assert back.items[2:] == m.items[2:] and back.items[0] == m.items[0]


# --------------------------------------------------------------------------- send_to


class _UdpSink:
    """A UDP socket on an ephemeral loopback port that timestamps every datagram."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.got: list[tuple[float, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            except OSError:
                return
            self.got.append((time.perf_counter(), data))

    def wait_for(self, n: int, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while len(self.got) < n and time.monotonic() < deadline:
            time.sleep(0.01)

    def close(self):
        self._stop.set()
        self._thread.join()
        self.sock.close()


def _spaced_log(path: Path, seed: int) -> tuple[list[bytes], list[int]]:
    """rx frames at seeded irregular gaps (20..120 ms); returns (raw frames, gaps in ns)."""
    rng = np.random.default_rng(seed)
    veh = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gaps = [int(g) for g in rng.integers(20_000_000, 120_000_000, size=11)]
    raws = []
    t = 1_800_000_000_000_000_000
    with Recorder(path, command_line=["x"]) as rec:
        for i in range(12):
            msg = veh.mission_request_int_encode(255, 190, i, 0)
            raw = bytes(msg.pack(veh))
            raws.append(raw)
            rec.frame("rx", 1, raw, msg.get_type(), {"seq": i}, t)
            # a ground-station frame in between that an rx replay must not send
            rec.frame("tx", 1, b"\xfd\x00GCS" + bytes([i]), "X", {}, t + 1_000_000)
            if i < 11:
                t += gaps[i]
    return raws, gaps


class _FakeTime:
    """A clock that only moves when send_to sleeps; records the clock at every send."""

    def __init__(self):
        self.t = 100.0
        self.sleeps: list[float] = []

    def clock(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        assert s > 0
        self.sleeps.append(s)
        self.t += s


@pytest.mark.parametrize("speed", [1.0, 4.0, math.inf])
def test_send_to_schedules_each_frame_at_its_recorded_time_over_speed(tmp_path, speed, monkeypatch):
    """The schedule on a fake clock: frame k is sent when (t_k - t_0) / speed has passed."""
    seed = 20261213
    raws, gaps = _spaced_log(tmp_path / "spaced.mcap", seed)
    fake = _FakeTime()
    sent_at: list[tuple[float, bytes]] = []

    class Endpoint:
        def __init__(self, connection, **kw):
            pass

        def send(self, raw):
            sent_at.append((fake.t, raw))

        def close(self):
            pass

    monkeypatch.setattr(replay, "_Endpoint", Endpoint)
    n = replay.send_to(tmp_path / "spaced.mcap", "udpout:127.0.0.1:9", speed=speed,
                       sleep=fake.sleep, clock=fake.clock)
    assert n == len(raws) and [r for _, r in sent_at] == raws, f"seed {seed}"
    due = 100.0 + np.concatenate([[0.0], np.cumsum(gaps)]) / 1e9 / speed
    assert np.allclose([t for t, _ in sent_at], due, rtol=0, atol=1e-9), f"seed {seed}"
    if math.isinf(speed):
        assert fake.sleeps == []                              # back to back, never waits


@pytest.mark.timeout(60)
@pytest.mark.parametrize("speed", [4.0, math.inf])
def test_send_to_delivers_frames_in_order_over_udp_and_never_early(tmp_path, speed):
    """Real sockets: every frame arrives, in order, byte for byte; and since sleeps never return
    early, the run takes at least the recorded span / speed (no upper bound: the machine may be
    busy; the schedule itself is checked on a fake clock above)."""
    seed = 20261213
    raws, gaps = _spaced_log(tmp_path / "spaced.mcap", seed)
    sink = _UdpSink()
    try:
        t0 = time.perf_counter()
        sent = replay.send_to(tmp_path / "spaced.mcap", f"udpout:127.0.0.1:{sink.port}", speed=speed)
        took_s = time.perf_counter() - t0
        sink.wait_for(len(raws))
    finally:
        sink.close()
    assert sent == len(raws)
    assert [d for _, d in sink.got] == raws, f"seed {seed}: order or content differs"
    assert took_s >= sum(gaps) / 1e9 / speed - 1e-3, f"seed {seed}: {took_s:.3f} s"


@pytest.mark.timeout(30)
def test_send_to_filters_direction_and_vehicle(fleet_log):
    path, missions, _ = fleet_log
    log = read_log(path)
    sink = _UdpSink()
    try:
        n = replay.send_to(path, f"udpout:127.0.0.1:{sink.port}", speed=math.inf, sysid=2, direction="tx")
        sink.wait_for(n)
    finally:
        sink.close()
    want = [f.raw for f in log.frames(sysid=2, direction="tx")]
    assert n == len(want) == 1 + len(missions[1].items)
    assert [d for _, d in sink.got] == want
    # the replayed bytes are real MAVLink: pymavlink parses every one back
    parser = mavlink2.MAVLink(None)
    names = [parser.parse_char(d).get_type() for _, d in sink.got]
    assert names == ["MISSION_COUNT"] + ["MISSION_ITEM_INT"] * len(missions[1].items)


@pytest.mark.timeout(30)
def test_send_to_udpin_answers_the_first_peer_and_tcp_connects(fleet_log):
    path, _, _ = fleet_log
    want = [f.raw for f in read_log(path).frames(direction="rx")]
    # udpin: replay listens and sends to whoever spoke first
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(5)
    result = {}
    th = threading.Thread(target=lambda: result.setdefault(
        "n", replay.send_to(path, f"udpin:127.0.0.1:{port}", speed=math.inf, peer_timeout_s=10)))
    th.start()
    got = []
    deadline = time.monotonic() + 10
    while not got and time.monotonic() < deadline:
        peer.sendto(b"hello", ("127.0.0.1", port))
        peer.settimeout(0.2)
        try:
            got.append(peer.recvfrom(65535)[0])
        except socket.timeout:
            pass
    peer.settimeout(5)
    while len(got) < len(want):
        got.append(peer.recvfrom(65535)[0])
    th.join()
    peer.close()
    assert result["n"] == len(want) and got == want
    # tcp: a byte stream of the same frames
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    th = threading.Thread(target=lambda: replay.send_to(
        path, f"tcp:127.0.0.1:{server.getsockname()[1]}", speed=math.inf))
    th.start()
    conn, _ = server.accept()
    conn.settimeout(5)
    stream = b""
    while len(stream) < sum(map(len, want)):
        chunk = conn.recv(65535)
        if not chunk:
            break
        stream += chunk
    th.join()
    conn.close()
    server.close()
    assert stream == b"".join(want)


def test_send_to_rejects_bad_arguments(fleet_log):
    path, _, _ = fleet_log
    for conn in ("serial:/dev/ttyUSB0:57600", "udpout:127.0.0.1", "udpout:host:99999", "nonsense"):
        with pytest.raises(LinkError, match="connection"):
            replay.send_to(path, conn)
    for speed in (0, -1, float("nan"), "fast"):
        with pytest.raises(InputError, match="speed"):
            replay.send_to(path, "udpout:127.0.0.1:9", speed=speed)
    with pytest.raises(InputError, match="direction"):
        replay.send_to(path, "udpout:127.0.0.1:9", direction="sideways")
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    with pytest.raises(LinkError, match="no peer"):
        replay.send_to(path, f"udpin:127.0.0.1:{port}", peer_timeout_s=0.2)


# --------------------------------------------------------------------------- CLI options


def _replay_cli(capsys, *args) -> tuple[int, str, str]:
    from missionplan.cli import main

    code = main(["replay", *map(str, args)])
    out, err = capsys.readouterr()
    return code, out, err


def _one_error_line(err: str, *expect: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("missionplan: error: "), err
    for text in expect:
        assert text in lines[0], lines[0]
    return lines[0]


def test_an_unknown_vehicle_is_reported_in_every_mode(fleet_log, tmp_path, capsys):
    path, _, _ = fleet_log
    for mode in ([], ["--messages"], ["--export", tmp_path / "out"], ["--to", "udpout:127.0.0.1:9"],
                 ["--reupload", "udpout:127.0.0.1:9", "--no-log"]):
        code, out, err = _replay_cli(capsys, path, "--vehicle", 9, *mode)
        assert code == 2, (mode, out, err)
        _one_error_line(err, str(path), "no vehicle with sysid 9", "vehicles recorded: 1, 2")
        assert out == ""
    assert not (tmp_path / "out").exists()


def test_vehicle_narrows_the_summary(fleet_log, capsys):
    path, _, _ = fleet_log
    code, out, _ = _replay_cli(capsys, path, "--vehicle", 2)
    assert code == 0
    rows = [line.split()[0] for line in out.splitlines() if line.strip() and line.split()[0].isdigit()]
    assert rows == ["2"]
    assert "  uav2 (sysid 2)" in out and "uav1" not in out
    code, out, _ = _replay_cli(capsys, path)
    rows = [line.split()[0] for line in out.splitlines() if line.strip() and line.split()[0].isdigit()]
    assert rows == ["1", "2"]


def test_vehicle_narrows_the_export_and_leaves_out_the_fleet_plan(fleet_log, tmp_path, capsys):
    path, missions, _ = fleet_log
    code, out, _ = _replay_cli(capsys, path, "--export", tmp_path / "one", "--vehicle", 2)
    assert code == 0 and "sysid 2 only" in out
    assert sorted(p.name for p in (tmp_path / "one").iterdir()) == ["uav2.plan", "uav2.waypoints"]
    written = replay.export(path, tmp_path / "all")
    assert (tmp_path / "one" / "uav2.waypoints").read_bytes() == (tmp_path / "all" / "uav2.waypoints").read_bytes()
    assert len(written) == 5


def test_options_of_another_mode_are_refused_before_any_work(fleet_log, tmp_path, capsys):
    path, _, _ = fleet_log
    cases = [
        ([path, "--speed", 4], "--speed applies only to --to"),
        ([path, "--export", tmp_path / "out", "--speed", 2], "--speed applies only to --to"),
        ([path, "--messages", "--speed", 2], "--speed applies only to --to"),
        ([path, "--log", tmp_path / "new.mcap"], "--log and --no-log apply only to --reupload"),
        ([path, "--export", tmp_path / "out", "--no-log"], "apply only to --reupload"),
    ]
    for args, expect in cases:
        code, out, err = _replay_cli(capsys, *args)
        assert code == 2, (args, out, err)
        _one_error_line(err, expect)
    assert not (tmp_path / "out").exists() and not (tmp_path / "new.mcap").exists()


def test_summary_shows_the_columns_fly_showed_and_each_vehicles_last_state(tmp_path):
    from missionplan.vehicles.flight import FlightResult

    path = tmp_path / "fly.mcap"
    with Recorder(path, command_line=["missionplan", "fly"]) as rec:
        rec.event("flight_status", {"vehicle": "uav1", "sysid": 1, "state": "flying", "text": "mission started"})
        rec.event("flight_result", FlightResult("uav1", 1, True, "arrived", 0.42, -0.31, 1.2, -40.5, -0.5,
                                                elapsed_s=12.0).to_dict())
        rec.event("flight_status", {"vehicle": "uav2", "sysid": 2, "state": "ready_wait",
                                    "text": "waiting to be ready (5 s): PreArm: Need Position Estimate"})
        rec.event("flight_result", FlightResult("uav2", 2, False, "ready_wait", error="uav2 sysid 2: not ready "
                                                "to arm after 5 s").to_dict())
        rec.event("flight_status", {"vehicle": "uav3", "sysid": 3, "state": "flying",
                                    "text": "flying: item 3, 40.2 m from the pose, alt 30.0 m"})
    text = replay.summary(path)
    flight = text.split("flight:\n", 1)[1].splitlines()
    uav1 = next(ln for ln in flight if "uav1" in ln)
    assert "altitude error -0.31 m" in uav1 and "gimbal error -0.50 deg" in uav1 and "position error 0.42 m" in uav1
    uav2 = next(ln for ln in flight if "uav2" in ln)
    assert "FAILED (ready_wait)" in uav2 and "position error \u2013 m" in uav2
    uav3 = next(ln for ln in flight if "uav3" in ln)
    assert "no flight result recorded" in uav3 and "last state flying: flying: item 3, 40.2 m" in uav3
