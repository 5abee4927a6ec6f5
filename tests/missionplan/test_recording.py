"""MCAP recorder and reader on real files: round trip, recovery, errors, validation, threads."""

from __future__ import annotations

import base64
import json
import struct
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from missionplan.errors import LogFormatError, RecordingError
from missionplan.log.reader import read_log
from missionplan.log.topics import LOG_SCHEMA_VERSION, SCHEMAS
from missionplan.log.writer import Recorder
from missionplan.run import VehicleKey
from missionplan.types import Mission, MissionItem, UploadResult

MAGIC = b"\x89MCAP0\r\n"


# --------------------------------------------------------------------------- helpers


def _mission(sysid: int = 1, n: int = 4) -> Mission:
    items = tuple(
        MissionItem(seq=i, frame=3 if i else 0, command=16 if i else 16, current=0, autocontinue=1,
                    param1=float(i), param2=0.0, param3=0.0, param4=0.0,
                    x=473977420 + 100 * i, y=85455940 - 37 * i, z=30.0 + i)
        for i in range(n))
    return Mission(vehicle=f"uav{sysid}", sysid=sysid, autopilot="ardupilot", items=items,
                   home_lat_deg=47.397742, home_lon_deg=8.545594, home_alt_m=488.0)


def _upload_frames(mission: Mission, t0_ns: int, step_ns: int = 2_000_000):
    """The frames of a clean upload, as (direction, sysid, raw, name, fields, time_ns)."""
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    veh = mavlink2.MAVLink(None, srcSystem=mission.sysid, srcComponent=1)
    t = t0_ns
    out = []

    def add(direction, mav, msg):
        nonlocal t
        raw = bytes(msg.pack(mav))
        fields = msg.to_dict()
        fields.pop("mavpackettype", None)
        out.append((direction, mission.sysid, raw, msg.get_type(), fields, t))
        t += step_ns

    add("tx", gcs, gcs.mission_count_encode(mission.sysid, 1, len(mission.items), 0))
    for it in mission.items:
        add("rx", veh, veh.mission_request_int_encode(255, 190, it.seq, 0))
        add("tx", gcs, gcs.mission_item_int_encode(
            mission.sysid, 1, it.seq, it.frame, it.command, it.current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, 0))
    add("rx", veh, veh.mission_ack_encode(255, 190, 0, 0))
    return out


def _full_recording(path: Path) -> dict:
    """Write one of everything; return what was written, for comparison."""
    mission = _mission()
    t0 = time.time_ns()
    frames = _upload_frames(mission, t0)
    geo = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [8.5456, 47.3977]},
         "properties": {"kind": "vehicle", "name": "uav1"}}]}
    plan = {"format": "missionplan.plan", "version": 1, "vehicles": [{"name": "uav1", "sysid": 1}],
            "total_cost": 12.5}
    inputs = {"targets_file": "geo.csv", "targets_sha256": "ab" * 32, "fleet": "fleet.toml",
              "seed": 7, "version": "0.1.0", "argv": ["plan", "--seed", "7"]}
    result = UploadResult("uav1", 1, True, len(mission.items), 0, 0.25, True)
    with Recorder(path, command_line=["missionplan", "plan", "--seed", "7"],
                  metadata={"seed": 7, "note": "test"}) as rec:
        rec.record_inputs(inputs)
        rec.record_plan(plan)
        rec.record_geo(geo)
        rec.record_pose(VehicleKey(1), 47.3977, 8.5456, 30.0, time_ns=t0)
        rec.record_mission(mission)
        for f in frames:
            rec.frame(*f)
        rec.event("mission_ack", {"sysid": 1, "type": 0, "result": "ACCEPTED"}, time_ns=t0 + 10)
        rec.event("upload_result", result)
        rec.event("telemetry", {"sysid": 1, "lat_deg": 47.39, "lon_deg": 8.54, "alt_m": 12.0})
        rec.record_telemetry(VehicleKey(1), 47.391, 8.541, 13.0)
        rec.event("link_rejected", {"reason": "bad crc"})
    return {"mission": mission, "frames": frames, "geo": geo, "plan": plan, "inputs": inputs,
            "result": result, "t0": t0}


# --------------------------------------------------------------------------- round trip


def test_every_channel_round_trips(tmp_path):
    path = tmp_path / "run.mcap"
    w = _full_recording(path)
    log = read_log(path)
    assert log.complete and not log.recovered
    assert log.recovered_bytes == log.file_bytes == path.stat().st_size
    assert log.schema_version == LOG_SCHEMA_VERSION
    assert log.command_line == ["missionplan", "plan", "--seed", "7"]
    assert set(log.versions) == {"missionplan", "python", "numpy", "pymavlink", "mcap"}
    assert log.metadata["run"] == {"seed": "7", "note": "test"}

    assert log.inputs == w["inputs"]
    assert log.plan == w["plan"]
    assert json.loads(log.last("/plan/geo")["geojson"]) == w["geo"]
    pose = log.last("/plan/poses")
    assert (pose["latitude"], pose["longitude"], pose["altitude"]) == (47.3977, 8.5456, 30.0)
    assert pose["frame_id"] == "vehicle/1"
    assert pose["timestamp"] == {"sec": w["t0"] // 10**9, "nsec": w["t0"] % 10**9}
    assert log.missions() == [w["mission"]]

    frames = log.frames()
    assert [(f.direction, f.sysid, f.raw, f.msg_name, f.fields, f.time_ns) for f in frames] == w["frames"]
    assert [f.msg_id for f in frames[:2]] == [44, 51]          # MISSION_COUNT, MISSION_REQUEST_INT
    assert len(log.frames(sysid=1, direction="tx")) == 1 + len(w["mission"].items)
    assert log.frames(sysid=2) == []

    acks = log.vehicle_events("mission_ack", 1)
    assert [a.data for a in acks] == [{"sysid": 1, "type": 0, "result": "ACCEPTED"}]
    assert acks[0].log_time_ns == w["t0"] + 10
    assert log.last("/vehicle/1/upload_result") == {
        "vehicle": "uav1", "sysid": 1, "ok": True, "items": 4, "retries": 0, "elapsed_s": 0.25,
        "verified": True, "error": None, "fence_items": None, "rally_items": None}
    positions = log.messages["/vehicle/1/position"]
    assert [(p.data["latitude"], p.data["altitude"]) for p in positions] == [(47.39, 12.0), (47.391, 13.0)]
    assert log.last("/run/link_rejected") == {"reason": "bad crc"}
    assert log.last("/run/end")["frames_recorded"] == len(w["frames"])
    assert log.sysids() == [1]
    # sequence numbers count per channel from 1
    assert [m.sequence for m in log.messages["/vehicle/1/mavlink/tx"]] == list(range(1, 6))


def test_messages_conform_to_their_json_schemas(tmp_path):
    jsonschema = pytest.importorskip("jsonschema", reason="jsonschema not installed")
    path = tmp_path / "run.mcap"
    _full_recording(path)
    log = read_log(path)
    checked = set()
    for topic, msgs in log.messages.items():
        schema = SCHEMAS[log.schemas_by_topic[topic]]
        for m in msgs:
            jsonschema.validate(m.data, schema)
        checked.add(log.schemas_by_topic[topic])
    assert {"foxglove.LocationFix", "foxglove.GeoJSON", "missionplan.MavlinkFrame",
            "missionplan.Mission", "missionplan.UploadResult"} <= checked


def test_foxglove_schemas_are_the_published_ones(tmp_path):
    """Foxglove recognises channels by schema name and reads the fields it knows."""
    from mcap.reader import make_reader

    path = tmp_path / "run.mcap"
    _full_recording(path)
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    by_name = {s.name: s for s in summary.schemas.values()}
    fix = json.loads(by_name["foxglove.LocationFix"].data)
    assert by_name["foxglove.LocationFix"].encoding == "jsonschema"
    assert set(fix["properties"]) == {"timestamp", "frame_id", "latitude", "longitude", "altitude",
                                      "position_covariance", "position_covariance_type"}
    assert json.loads(by_name["foxglove.GeoJSON"].data)["properties"] == {
        "geojson": {"type": "string", "description": "GeoJSON data encoded as a UTF-8 string"}}
    assert {c.message_encoding for c in summary.channels.values()} == {"json"}


def test_nan_numpy_and_bytes_values_are_recorded_as_strict_json(tmp_path):
    path = tmp_path / "odd.mcap"
    with Recorder(path, command_line=["x"]) as rec:
        rec.record_plan({"a": float("nan"), "b": np.float32(1.5), "c": np.arange(3),
                         "d": [float("inf"), 2.0], "e": np.int64(4)})
        rec.frame("rx", 3, b"\xfe\x01\x02\x03\x04\x05\x06", "X", {"blob": b"\x00\xff",
                                                                   "p": float("nan")}, 1)
    log = read_log(path)
    assert log.plan == {"a": None, "b": 1.5, "c": [0, 1, 2], "d": [None, 2.0], "e": 4}
    (f,) = log.frames()
    assert f.fields == {"blob": base64.b64encode(b"\x00\xff").decode(), "p": None}
    assert f.msg_id == 5                                     # MAVLink 1 frame: msgid at byte 5


def test_an_event_payload_changed_after_the_call_or_unencodable_is_recorded_as_given(tmp_path):
    path = tmp_path / "events.mcap"
    with Recorder(path, command_line=["x"]) as rec:
        payload = {"sysid": 2, "state": "before"}
        rec.event("transfer", payload)
        payload["state"] = "after"                           # the writer encodes later
        rec.event("odd", {"sysid": 2, "thing": object()})
        rec.frame("tx", 2, b"\xfd" + bytes(11), "X", {"thing": object()}, 1)
    log = read_log(path)
    assert log.last("/vehicle/2/transfer") == {"sysid": 2, "state": "before"}
    assert "unencodable" in log.last("/vehicle/2/odd")
    assert "unencodable" in log.frames()[0].fields


def test_monotonic_frame_times_are_placed_on_the_epoch_timeline(tmp_path):
    path = tmp_path / "mono.mcap"
    mono = time.monotonic_ns()
    before = time.time_ns()
    with Recorder(path, command_line=["x"]) as rec:
        rec.frame("tx", 1, b"\xfd" + bytes(11), "HEARTBEAT", {}, mono)
    (f,) = read_log(path).frames()
    assert f.time_ns == mono
    assert abs(f.log_time_ns - before) < 5 * 10**9


def test_default_path_is_utc_stamped_and_unique(tmp_path):
    a = Recorder.default_path(tmp_path / "logs", kind="plan")
    b = Recorder.default_path(tmp_path / "logs", kind="plan")
    assert a != b and a.exists() and b.exists()
    assert a.parent == tmp_path / "logs"
    stamp = a.name.split("-")[0]
    assert len(stamp) == 16 and stamp[8] == "T" and stamp.endswith("Z")
    assert time.strptime(stamp, "%Y%m%dT%H%M%SZ")
    assert a.name.endswith("-plan.mcap")
    with pytest.raises(RecordingError):
        Recorder.default_path(tmp_path, kind="../evil")


def test_recorder_errors_are_recording_errors(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(RecordingError, match="cannot create log"):
        Recorder(blocker / "run.mcap", command_line=["x"])
    rec = Recorder(tmp_path / "r.mcap", command_line=["x"])
    with pytest.raises(RecordingError, match="direction"):
        rec.frame("up", 1, b"", "X", {}, 1)
    rec.close()
    rec.close()                                              # idempotent
    with pytest.raises(RecordingError, match="closed"):
        rec.record_plan({})
    rec.frame("rx", 1, b"\xfd", "X", {}, 1)                  # a late link thread: dropped, counted
    rec.event("mission_ack", {"sysid": 1})
    assert rec.dropped_after_close == 2
    assert read_log(tmp_path / "r.mcap").complete


# --------------------------------------------------------------------------- independent validation


def test_file_passes_the_mcap_readers_summary_and_crc_checks(tmp_path):
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader
    from mcap.records import Message, DataEnd, Footer

    path = tmp_path / "run.mcap"
    w = _full_recording(path)
    log = read_log(path)
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == log.message_count
        assert summary.statistics.channel_count == len(log.messages)
        assert summary.chunk_indexes, "chunked file has chunk indexes"
        seen = [(c.topic, json.loads(m.data)) for _, c, m in reader.iter_messages(log_time_order=False)]
        assert len(seen) == log.message_count
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["missionplan"]["log_schema_version"] == str(LOG_SCHEMA_VERSION)
    tx = [d for t, d in seen if t == "/vehicle/1/mavlink/tx"]
    assert [base64.b64decode(d["raw_b64"]) for d in tx] == [f[2] for f in w["frames"] if f[0] == "tx"]
    # Sequential read with every CRC checked (chunks and data section), down to the footer.
    records = list(StreamReader(str(path), validate_crcs=True).records)
    assert isinstance(records[-1], Footer)
    data_end = next(r for r in records if isinstance(r, DataEnd))
    assert data_end.data_section_crc != 0
    assert sum(isinstance(r, Message) for r in records) == log.message_count
    # Summary CRC, computed as the spec says.
    data = path.read_bytes()
    footer = records[-1]
    footer_at = len(data) - 8 - 29
    assert zlib.crc32(data[footer.summary_start:footer_at + 25]) == footer.summary_crc


def test_file_passes_an_independent_mcap_doctor(tmp_path):
    doctor = pytest.importorskip("pymcap_cli.doctor",
                                 reason="pymcap-cli (an independent MCAP doctor) is not installed")
    path = tmp_path / "run.mcap"
    _full_recording(path)
    with open(path, "rb", buffering=0) as fh:
        report = doctor.examine_mcap(fh, path.stat().st_size, str(path), strict_message_order=False)
    problems = [(f.severity.value, f.code.value, f.message) for f in report.findings
                if f.severity.value != "info"]
    assert problems == []
    assert report.message_count == read_log(path).message_count
    # and the doctor does find faults: a flipped byte inside the first chunk
    data = path.read_bytes()
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_flip(data, _chunk_offsets(data)[0] + 9 + 50))
    with open(bad, "rb", buffering=0) as fh:
        report = doctor.examine_mcap(fh, len(data), str(bad), strict_message_order=False)
    assert report.error_count > 0


# --------------------------------------------------------------------------- truncation


def test_every_truncation_point_recovers_a_prefix(tmp_path):
    path = tmp_path / "run.mcap"
    with Recorder(path, command_line=["x"], flush_interval_s=None) as rec:
        for i in range(60):
            rec.frame("tx", 1 + i % 3, bytes([0xFD]) + i.to_bytes(2, "little") * 5, "X", {"i": i},
                      1_700_000_000_000_000_000 + i)
            if i % 5 == 4:
                rec.flush()                                  # 12 chunks
    data = path.read_bytes()
    full = [f.fields["i"] for f in read_log(path).frames()]
    assert full == list(range(60))
    header_end = 8 + 9 + int.from_bytes(data[9:17], "little")
    rng = np.random.default_rng(1234)
    cuts = sorted(set(rng.integers(8, len(data) - 1, size=250).tolist()) | {len(data) - 1, len(data) - 8})
    recovered_counts = []
    for cut in cuts:
        part = tmp_path / "cut.mcap"
        part.write_bytes(data[:cut])
        if cut < header_end:
            with pytest.raises(LogFormatError, match="header"):
                read_log(part)
            continue
        try:
            log = read_log(part)
        except LogFormatError as exc:
            assert "metadata" in str(exc), f"cut at {cut} (seed 1234): {exc}"
            continue
        got = [f.fields["i"] for f in log.frames()]
        assert got == full[:len(got)], f"cut at {cut} (seed 1234) is not a prefix"
        assert log.recovered and not log.complete
        assert log.recovered_bytes <= cut
        if cut >= len(data) - 8:
            assert got == full                               # only the closing magic is missing
        recovered_counts.append(len(got))
    assert recovered_counts == sorted(recovered_counts)
    assert 0 in recovered_counts and max(recovered_counts) == 60
    assert len(set(recovered_counts)) >= 10                  # recovery at chunk granularity


# --------------------------------------------------------------------------- bad files


def _one_line(exc: LogFormatError, path: Path) -> str:
    text = str(exc)
    assert "\n" not in text and str(path) in text
    assert exc.exit_code == 2
    return text


@pytest.mark.parametrize("content, expect", [
    (b"", "not an MCAP file"),
    (b"lat,lon\n47.1,8.2\n", "not an MCAP file"),
    (MAGIC, "truncated before the MCAP header"),
    (MAGIC + b"\x01\x10\x00\x00\x00\x00\x00\x00\x00abc", "truncated inside the MCAP header"),
    (MAGIC + b"\x05" + (4).to_bytes(8, "little") + b"abcd", "first record is not a header"),
])
def test_non_mcap_and_truncated_header_files_fail_in_one_line(tmp_path, content, expect):
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(LogFormatError) as info:
        read_log(path)
    assert expect in _one_line(info.value, path)


def test_missing_and_directory_paths(tmp_path):
    with pytest.raises(LogFormatError, match="no such file"):
        read_log(tmp_path / "nope.mcap")
    with pytest.raises(LogFormatError, match="directory"):
        read_log(tmp_path)


def _flip(data: bytes, at: int) -> bytes:
    b = bytearray(data)
    b[at] ^= 0x5A
    return bytes(b)


def _chunk_offsets(data: bytes) -> list[int]:
    out, pos = [], 8
    while pos + 9 <= len(data):
        op = data[pos]
        length = int.from_bytes(data[pos + 1:pos + 9], "little")
        if op == 0x06:
            out.append(pos)
        if op == 0x02:
            break
        pos += 9 + length
    return out


def test_corrupt_chunk_summary_and_length_fail_in_one_line(tmp_path):
    path = tmp_path / "run.mcap"
    _full_recording(path)
    data = path.read_bytes()
    chunks = _chunk_offsets(data)
    assert chunks
    cases = {       # (a damaged chunk's content is skipped: test_a_damaged_chunk_is_skipped_...)
        "summary": _flip(data, len(data) - 8 - 29 - 12),
        "record length": data[:chunks[0] + 1] + struct.pack("<Q", 1 << 40) + data[chunks[0] + 9:],
    }
    for what, bad in cases.items():
        bad_path = tmp_path / f"bad-{what.replace(' ', '_').replace(',', '')}.mcap"
        bad_path.write_bytes(bad)
        with pytest.raises(LogFormatError) as info:
            read_log(bad_path)
        assert "corrupt" in _one_line(info.value, bad_path), what


def _numbered_chunks(path: Path, n: int = 60) -> list[int]:
    with Recorder(path, command_line=["x"], flush_interval_s=None) as rec:
        for i in range(n):
            rec.frame("tx", 1 + i % 3, bytes([0xFD]) + i.to_bytes(2, "little") * 5, "X", {"i": i},
                      1_700_000_000_000_000_000 + i)
            if i % 5 == 4:
                rec.flush()                                  # 12 chunks of 5 frames
    return list(range(n))


@pytest.mark.parametrize("where", ["payload", "crc field"])
def test_a_damaged_chunk_is_skipped_and_the_chunks_around_it_are_read(tmp_path, where):
    from missionplan import replay

    path = tmp_path / "run.mcap"
    full = _numbered_chunks(path)
    data = path.read_bytes()
    chunks = _chunk_offsets(data)
    assert len(chunks) >= 10
    k = 4
    # start, end, uncompressed size (8 bytes each), then the CRC of the uncompressed records
    at = chunks[k] + 9 + (24 if where == "crc field" else 50)
    for bad, cut in ((_flip(data, at), None), (_flip(data, at)[:chunks[-1]], chunks[-1])):   # whole, and cut
        bad_path = tmp_path / "bad.mcap"
        bad_path.write_bytes(bad)
        log = read_log(bad_path)
        got = [f.fields["i"] for f in log.frames()]
        end = chunks[k] + 9 + int.from_bytes(data[chunks[k] + 1:chunks[k] + 9], "little")   # its message indexes follow
        assert log.skipped_chunks == ((chunks[k], end),), log.skipped_chunks
        assert got and got[0] == 0 and got[-1] > 40 and set(got) < set(full)
        lost = sorted(set(full) - set(got))
        assert 1 <= len(lost) <= 10 and lost == list(range(lost[0], lost[-1] + 1))   # one chunk's worth
        text = replay.summary(bad_path)
        assert f"damaged: skipped 1 chunk (bytes {chunks[k]}-{end}" in text, text
        if cut is not None:
            assert log.recovered


def test_a_record_shorter_than_its_fields_is_corrupt_even_in_a_truncated_log(tmp_path):
    """The metadata record's length made 4 bytes short: its fields run into the next record.
    A cut file has no data-section CRC to notice, so the reader must check each record."""
    path = tmp_path / "run.mcap"
    _full_recording(path)
    data = path.read_bytes()
    header_end = 8 + 9 + int.from_bytes(data[9:17], "little")
    assert data[header_end] == 0x0C                                    # Metadata
    length = int.from_bytes(data[header_end + 1:header_end + 9], "little")
    bad = bytearray(data[:_chunk_offsets(data)[-1]])                   # truncated: no footer
    bad[header_end + 1:header_end + 9] = (length - 4).to_bytes(8, "little")
    bad_path = tmp_path / "short-record.mcap"
    bad_path.write_bytes(bytes(bad))
    with pytest.raises(LogFormatError) as info:
        read_log(bad_path)
    assert f"malformed record at byte {header_end}" in _one_line(info.value, bad_path)


def _foreign(write, path: Path, *, version: str = str(LOG_SCHEMA_VERSION), schema: str = "acme.Telemetry",
             metadata: bool = True):
    write(path, metadata=("missionplan", {"log_schema_version": version}) if metadata else None, schema=schema)


def test_unknown_schema_newer_version_and_foreign_logs(tmp_path, one_message_mcap):
    cases = [
        ({}, "unknown schema 'acme.Telemetry'"),
        ({"version": str(LOG_SCHEMA_VERSION + 1)}, "newer missionplan"),
        ({"version": "two"}, "not an integer"),
        ({"metadata": False, "schema": "foxglove.GeoJSON"}, "not a missionplan log"),
    ]
    for kw, expect in cases:
        path = tmp_path / f"foreign-{len(kw)}-{expect.split()[0]}.mcap"
        _foreign(one_message_mcap, path, **kw)
        with pytest.raises(LogFormatError) as info:
            read_log(path)
        assert expect in _one_line(info.value, path), kw


def test_newer_version_wins_over_unknown_schema(tmp_path, one_message_mcap):
    path = tmp_path / "future.mcap"
    _foreign(one_message_mcap, path, version="99", schema="missionplan.Swarm")
    with pytest.raises(LogFormatError, match="log schema version 99"):
        read_log(path)


def test_bad_json_in_a_message_is_reported(tmp_path, one_message_mcap):
    path = one_message_mcap(tmp_path / "badjson.mcap", metadata=("missionplan", {"log_schema_version": "1"}),
                            schema="missionplan.Plan", schema_data=b"{}", topic="/plan", data=b"{not json")
    with pytest.raises(LogFormatError, match=r"/plan .*not valid JSON"):
        read_log(path)


# --------------------------------------------------------------------------- threads and flushing


@pytest.mark.timeout(60)
def test_concurrent_frames_from_many_threads_are_all_recorded_intact(tmp_path):
    path = tmp_path / "threads.mcap"
    n_threads, per_thread = 8, 400
    rec = Recorder(path, command_line=["x"], flush_interval_s=0.01, chunk_size=4096)
    start = threading.Barrier(n_threads)

    def worker(k: int) -> None:
        start.wait()
        for i in range(per_thread):
            raw = bytes([0xFD]) + k.to_bytes(1, "little") + i.to_bytes(2, "little") + bytes(k)
            rec.frame("rx" if i % 2 else "tx", k + 1, raw, "X", {"k": k, "i": i}, time.time_ns())
            if i % 97 == 0:
                rec.event("mission_ack", {"sysid": k + 1, "i": i})   # wakes the flusher
            if i % 131 == 0:
                rec.flush()                                          # flushes from this thread

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    rec.close()
    assert rec.frames_recorded == n_threads * per_thread
    assert rec.flushes > n_threads
    log = read_log(path)
    assert log.complete
    for k in range(n_threads):
        mine = log.frames(sysid=k + 1)
        assert len(mine) == per_thread
        assert sorted(f.fields["i"] for f in mine) == list(range(per_thread))
        for f in mine:
            i = f.fields["i"]
            assert f.raw == bytes([0xFD]) + k.to_bytes(1, "little") + i.to_bytes(2, "little") + bytes(k)
            assert f.direction == ("rx" if i % 2 else "tx")
        # per channel, file order is the order the thread recorded them in
        for d in ("tx", "rx"):
            order = [m.data["fields"]["i"] for m in log.messages[f"/vehicle/{k + 1}/mavlink/{d}"]]
            assert order == sorted(order)


@pytest.mark.timeout(30)
def test_background_flush_makes_data_readable_without_close(tmp_path):
    path = tmp_path / "open.mcap"
    rec = Recorder(path, command_line=["x"], flush_interval_s=0.05)
    try:
        rec.frame("tx", 1, b"\xfd" + bytes(11), "HEARTBEAT", {}, time.time_ns())
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            log = read_log(path)
            if log.frames():
                break
            time.sleep(0.02)
        assert log.recovered and len(log.frames()) == 1
    finally:
        rec.close()
    assert read_log(path).complete


@pytest.mark.timeout(30)
def test_an_ack_is_flushed_soon_without_waiting_for_the_periodic_flush(tmp_path):
    path = tmp_path / "ack.mcap"
    # The periodic flush is an hour away: whatever reaches the disk within the test's time was
    # flushed because of the ACK. (How soon: bench/bench_recording.py, not a timed assert.)
    rec = Recorder(path, command_line=["x"], flush_interval_s=3600.0)
    try:
        rec.frame("rx", 1, b"\xfd" + bytes(11), "MISSION_ACK", {"type": 0}, time.time_ns())
        time.sleep(0.3)
        assert read_log(path).frames() == []               # queued, not yet on disk
        assert rec.flushes == 0
        rec.event("mission_ack", {"sysid": 1, "type": 0})
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not read_log(path).vehicle_events("mission_ack", 1):
            time.sleep(0.01)
        log = read_log(path)
        assert len(log.frames()) == 1 and len(log.vehicle_events("mission_ack", 1)) == 1
    finally:
        rec.close()


def test_random_damage_gives_a_log_or_a_log_format_error_never_another_exception(tmp_path):
    path = tmp_path / "run.mcap"
    _full_recording(path)
    data = path.read_bytes()
    seed = 777
    rng = np.random.default_rng(seed)
    bad = tmp_path / "damaged.mcap"
    outcomes = {"read": 0, "error": 0}
    for trial in range(300):
        b = bytearray(data)
        for _ in range(int(rng.integers(1, 4))):
            at = int(rng.integers(0, len(b)))
            b[at] = int(rng.integers(0, 256))
        if rng.random() < 0.3:
            b = b[: int(rng.integers(0, len(b)))]
        bad.write_bytes(bytes(b))
        try:
            read_log(bad)
            outcomes["read"] += 1
        except LogFormatError as exc:
            assert "\n" not in str(exc) and str(bad) in str(exc), f"seed {seed} trial {trial}"
            outcomes["error"] += 1
        except Exception as exc:  # noqa: BLE001 - the point of the test
            pytest.fail(f"seed {seed} trial {trial}: {type(exc).__name__}: {exc}")
    assert outcomes["error"] > 100, outcomes
