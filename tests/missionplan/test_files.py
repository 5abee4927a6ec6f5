"""files.write_atomic: whole file or nothing, the usual permissions."""

from __future__ import annotations

import contextlib
import os
import stat

import pytest

from missionplan.files import write_atomic


@contextlib.contextmanager
def umask(value: int):
    old = os.umask(value)
    try:
        yield
    finally:
        os.umask(old)


def mode_of(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("mask, expected", [(0o022, 0o644), (0o027, 0o640), (0o077, 0o600), (0o002, 0o664)])
def test_new_files_get_0666_masked_by_the_umask(tmp_path, mask, expected):
    with umask(mask):
        write_atomic(tmp_path / "a.txt", "text\n")
        write_atomic(tmp_path / "b.bin", b"\x00\x01")
    assert mode_of(tmp_path / "a.txt") == expected and mode_of(tmp_path / "b.bin") == expected


def test_replacing_a_0600_file_gives_the_usual_mode_and_a_new_inode(tmp_path):
    p = tmp_path / "uav1.waypoints"
    p.write_text("old")
    os.chmod(p, 0o600)
    before = p.stat().st_ino
    with umask(0o022):
        assert write_atomic(p, "new\n") == p
    assert p.read_text() == "new\n" and mode_of(p) == 0o644 and p.stat().st_ino != before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["uav1.waypoints"]


def test_text_is_utf8_without_newline_translation(tmp_path):
    p = write_atomic(tmp_path / "t.csv", "a,ü\r\nb\n")
    assert p.read_bytes() == "a,ü\r\nb\n".encode("utf-8")


def test_a_failed_write_leaves_the_old_file_and_no_temporary_file(tmp_path):
    (tmp_path / "taken").mkdir()
    with pytest.raises(OSError):
        write_atomic(tmp_path / "taken", "x")           # cannot replace a folder with a file
    assert sorted(x.name for x in tmp_path.iterdir()) == ["taken"]
    with pytest.raises(FileNotFoundError):
        write_atomic(tmp_path / "no" / "such" / "f.txt", "x")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["taken"]


def test_an_interrupted_write_removes_its_temporary_file(tmp_path, monkeypatch):
    p = tmp_path / "plan.json"
    p.write_text("old")

    def boom(*_):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        write_atomic(p, "new")
    assert p.read_text() == "old" and sorted(x.name for x in tmp_path.iterdir()) == ["plan.json"]
