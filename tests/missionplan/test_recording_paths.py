"""A log never replaces an input of the same run, nor an existing file that is not a
missionplan log (issue: `plan --targets geo.csv --log geo.csv` turned geo.csv into MCAP)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from missionplan.errors import InputError
from missionplan.log.reader import read_log
from missionplan.log.writer import Recorder, check_log_path

REPO = Path(__file__).resolve().parents[2]
CSV = "id,lat,lon\n1,47.1,8.2\n2,47.2,8.3\n"


def _log(path: Path) -> Path:
    with Recorder(path, command_line=["missionplan", "plan"]) as rec:
        rec.record_plan({"format": "missionplan.plan", "vehicles": []})
    return path


def _refused(path, inputs=(), match: str = "") -> str:
    with pytest.raises(InputError) as info:
        check_log_path(path, inputs)
    text = str(info.value)
    assert "\n" not in text and str(path) in text and info.value.exit_code == 2
    assert match in text, text
    return text


def test_the_log_is_refused_when_it_is_an_input_by_any_name(tmp_path, monkeypatch):
    geo = tmp_path / "geo.csv"
    geo.write_text(CSV)
    monkeypatch.chdir(tmp_path)
    _refused(geo, [geo], "an input of this run")
    _refused("geo.csv", [str(geo)], "an input of this run")                 # relative vs absolute
    _refused(tmp_path / "sub" / ".." / "geo.csv", [geo], "an input")         # unresolved path
    (tmp_path / "link.csv").symlink_to(geo)
    _refused(tmp_path / "link.csv", [geo], "an input")                      # symlink
    os.link(geo, tmp_path / "hard.csv")
    _refused(tmp_path / "hard.csv", [geo], "an input")                      # same inode
    # an input that is itself a missionplan log (replay --reupload) is refused as well
    old = _log(tmp_path / "old.mcap")
    _refused(old, [None, old], "an input of this run")
    assert geo.read_text() == CSV


def test_existing_files_that_are_not_missionplan_logs_are_refused(tmp_path, one_message_mcap):
    geo = tmp_path / "geo.csv"
    geo.write_text(CSV)
    _refused(geo, (), "not an MCAP file")
    _refused(one_message_mcap(tmp_path / "other.mcap", metadata=("acme", {"version": "3"})), (), "MCAP file that missionplan did not write")
    _refused(tmp_path, (), "is a directory")
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    _refused(blocker / "run.mcap", (), "is a file, not a folder")
    assert geo.read_text() == CSV and blocker.read_text() == "x"


def test_missing_empty_and_missionplan_logs_may_be_written(tmp_path):
    check_log_path(tmp_path / "run.mcap", [tmp_path / "geo.csv"])
    empty = tmp_path / "empty.mcap"
    empty.touch()
    check_log_path(empty)
    ours = _log(tmp_path / "ours.mcap")
    check_log_path(ours, [tmp_path / "geo.csv"])
    data = ours.read_bytes()
    cut = tmp_path / "cut.mcap"                      # a log of ours cut short (killed run)
    cut.write_bytes(data[: len(data) // 2])
    assert read_log(cut).recovered
    check_log_path(cut)


def test_the_recorder_itself_never_replaces_a_file_that_is_not_a_log(tmp_path, one_message_mcap):
    geo = tmp_path / "geo.csv"
    geo.write_text(CSV)
    with pytest.raises(InputError, match="not a missionplan log"):
        Recorder(geo, command_line=["x"])
    assert geo.read_text() == CSV
    other = one_message_mcap(tmp_path / "other.mcap", metadata=("acme", {"version": "3"}))
    before = other.read_bytes()
    with pytest.raises(InputError, match="did not write"):
        Recorder(other, command_line=["x"])
    assert other.read_bytes() == before
    _log(_log(tmp_path / "again.mcap"))             # a log of ours is rewritten
    assert read_log(tmp_path / "again.mcap").complete


@pytest.mark.slow
def test_a_log_in_a_folder_that_does_not_exist_is_refused_and_no_folder_made(tmp_path):
    _refused(tmp_path / "new" / "deeper" / "run.mcap", (), f"folder {tmp_path / 'new' / 'deeper'} does not exist")
    assert not (tmp_path / "new").exists()
    from missionplan.demo import bundled_targets_path

    r = _cli("plan", "--targets", str(bundled_targets_path()), "--out", "p", "--no-picture", "--log",
             str(tmp_path / "nonexistent" / "dir" / "x.mcap"), cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith(f"missionplan: error: --log {tmp_path / 'nonexistent' / 'dir' / 'x.mcap'}: folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == []        # nothing made, not even p/
    r = _cli("plan", "--targets", str(bundled_targets_path()), "--out", "p", "--no-picture", cwd=tmp_path)
    assert r.returncode == 0 and len(list((tmp_path / "logs").glob("*-plan.mcap"))) == 1   # the default folder


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "missionplan.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_replay_reupload_never_truncates_the_log_it_reads(tmp_path):
    log = _log(tmp_path / "x.mcap")
    before = log.read_bytes()
    # udpout to the discard port: the check must refuse before any link is opened
    r = _cli("replay", str(log), "--reupload", "udpout:127.0.0.1:9", "--log", str(log), cwd=tmp_path)
    assert r.returncode == 2, r
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "an input of this run" in lines[0] and "Traceback" not in r.stderr
    assert log.read_bytes() == before
    geo = tmp_path / "geo.csv"
    geo.write_text(CSV)
    r = _cli("replay", str(log), "--reupload", "udpout:127.0.0.1:9", "--log", str(geo), cwd=tmp_path)
    assert r.returncode == 2 and "not a missionplan log" in r.stderr, r
    assert geo.read_text() == CSV
    assert not (tmp_path / "logs").exists()          # no log was started either
