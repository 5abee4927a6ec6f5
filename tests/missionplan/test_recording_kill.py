"""A recording SIGKILLed mid-run is read back up to its last flush."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from missionplan.log.reader import read_log

REPO = Path(__file__).resolve().parents[2]

# The child records frames, reports each flush on stdout, then waits to be killed.
CHILD = textwrap.dedent("""
    import sys, time
    from missionplan.log.writer import Recorder
    path, mode, n_flushed, n_after = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    rec = Recorder(path, command_line=["child"], flush_interval_s=(0.02 if mode == "stream" else None))
    rec.record_plan({"format": "missionplan.plan", "vehicles": []})
    def frame(i):
        raw = bytes([0xFD]) + i.to_bytes(4, "little") * 3
        rec.frame("tx" if i % 2 else "rx", 1 + i % 4, raw, "X", {"i": i}, time.time_ns())
    if mode == "explicit":
        for i in range(n_flushed):
            frame(i)
        rec.event("mission_ack", {"sysid": 1, "type": 0})          # flushes
        print("flushed", n_flushed, flush=True)
        for i in range(n_flushed, n_flushed + n_after):
            frame(i)                                                 # buffered, never flushed
        print("buffered", n_after, flush=True)
    else:
        i = 0
        while True:
            frame(i)
            i += 1
            if i % 25 == 0:
                rec.event("mission_ack", {"sysid": 1, "i": i})     # wakes the flusher thread
                rec.flush()                                          # durable when it returns
                print("flushed", i, flush=True)
            if i % 5 == 0:
                time.sleep(0.001)
    time.sleep(60)
""")


def _spawn(path: Path, mode: str, n_flushed: int = 0, n_after: int = 0) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-c", CHILD, str(path), mode, str(n_flushed), str(n_after)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)


def _kill(proc: subprocess.Popen) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL


@pytest.mark.timeout(60)
def test_sigkill_after_a_flush_keeps_exactly_the_flushed_frames(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = _spawn(path, "explicit", n_flushed=120, n_after=40)
    try:
        assert proc.stdout.readline().split() == ["flushed", "120"], proc.stderr.read()
        assert proc.stdout.readline().split() == ["buffered", "40"]
    finally:
        _kill(proc)
    log = read_log(path)
    assert log.recovered and not log.complete
    assert log.recovered_bytes == log.file_bytes            # everything flushed is whole
    assert [f.fields["i"] for f in log.frames()] == list(range(120))
    assert len(log.vehicle_events("mission_ack", 1)) == 1
    assert log.plan == {"format": "missionplan.plan", "vehicles": []}
    assert log.command_line == ["child"]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("seed", [11, 12])
def test_sigkill_while_streaming_recovers_a_prefix_at_least_to_the_last_flush(tmp_path, seed):
    rng = np.random.default_rng(seed)
    wanted = int(rng.integers(3, 12)) * 25                  # kill after this many frames were flushed
    path = tmp_path / f"stream-{seed}.mcap"
    proc = _spawn(path, "stream")
    last_flushed = 0
    try:
        while last_flushed < wanted:
            line = proc.stdout.readline()
            assert line, f"child died early (seed {seed}): {proc.stderr.read()}"
            last_flushed = int(line.split()[1])
    finally:
        _kill(proc)
    log = read_log(path)
    got = [f.fields["i"] for f in log.frames()]
    assert log.recovered, f"seed {seed}"
    assert got == list(range(len(got))), f"seed {seed}: recovered frames are not a prefix"
    assert len(got) >= last_flushed, f"seed {seed}: lost flushed frames ({len(got)} < {last_flushed})"


def test_a_recorder_left_open_is_closed_at_interpreter_exit(tmp_path):
    path = tmp_path / "forgot.mcap"
    code = ("import sys, time\n"
            "from missionplan.log.writer import Recorder\n"
            "rec = Recorder(sys.argv[1], command_line=['child'], flush_interval_s=None)\n"
            "rec.frame('tx', 1, b'\\xfd' + bytes(11), 'HEARTBEAT', {}, time.time_ns())\n")
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    subprocess.run([sys.executable, "-c", code, str(path)], check=True, env=env, cwd=REPO, timeout=60)
    log = read_log(path)
    assert log.complete and len(log.frames()) == 1
