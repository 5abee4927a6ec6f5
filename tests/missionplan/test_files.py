"""files: write_atomic (whole file or nothing, the usual permissions) and the output path checks."""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from missionplan.errors import InputError
from missionplan.files import check_writable_dir, check_writable_file, write_atomic

REPO = Path(__file__).resolve().parents[2]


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


# --------------------------------------------------------------------------- output path checks


def listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def one_line_error(check, path, needle):
    with pytest.raises(InputError) as exc:
        check(path)
    msg = str(exc.value)
    assert msg.startswith(f"--out {path}: ") and needle in msg and "\n" not in msg, msg
    assert exc.value.exit_code == 2
    return msg


def test_usable_output_paths_pass_and_nothing_is_left_behind(tmp_path):
    (tmp_path / "plans").mkdir()
    (tmp_path / "old.csv").write_text("x")
    before = listing(tmp_path)
    check_writable_dir(tmp_path / "plans")                      # an existing folder
    check_writable_dir(tmp_path / "new" / "deeper")             # folders to be made
    check_writable_file(tmp_path / "geo.csv")                   # a new file
    check_writable_file(tmp_path / "old.csv")                   # a file to be replaced
    check_writable_file(tmp_path / "plans" / "uav1.waypoints")
    assert listing(tmp_path) == before


def test_an_output_folder_that_is_a_file_or_under_a_file(tmp_path):
    (tmp_path / "somefile").write_text("x")
    one_line_error(check_writable_dir, tmp_path / "somefile", "exists and is not a folder")
    msg = one_line_error(check_writable_dir, tmp_path / "somefile" / "sub", "is a file, not a folder")
    assert str(tmp_path / "somefile") in msg
    assert listing(tmp_path) == ["somefile"]


def test_an_output_file_that_is_a_folder_or_has_no_folder(tmp_path):
    (tmp_path / "somefile").write_text("x")
    one_line_error(check_writable_file, tmp_path, "is a directory, expected a file name")
    one_line_error(check_writable_file, tmp_path / "no" / "such" / "geo.csv", "does not exist")
    one_line_error(check_writable_file, tmp_path / "somefile" / "x.wp", "is a file, not a folder")
    one_line_error(check_writable_file, "/dev/null", "exists and is not a regular file")
    assert listing(tmp_path) == ["somefile"]


@pytest.mark.parametrize("check, path", [(check_writable_dir, "/proc/plans"), (check_writable_file, "/proc/x.wp"),
                                         (check_writable_file, "/proc/x.csv")])
def test_a_virtual_file_system_is_refused(check, path):
    one_line_error(check, path, "cannot create files in /proc")


def test_a_read_only_file_system_is_named(tmp_path, monkeypatch):
    # no read-only mount to hand here: the errno the kernel gives for one
    real_open = os.open

    def read_only(path, flags, mode=0o777):
        if ".missionplan-probe-" in str(path):
            raise OSError(errno.EROFS, "Read-only file system", str(path))
        return real_open(path, flags, mode)

    monkeypatch.setattr(os, "open", read_only)
    one_line_error(check_writable_dir, tmp_path / "plans", f"{tmp_path} is on a read-only file system")


def test_no_permission_is_named_and_leaves_nothing(tmp_path):
    """A folder the user may not write in: as root, checked in a child that drops to 'nobody'
    once it has imported what it needs (the interpreter itself lives where nobody may not read)."""
    folder = Path(tempfile.mkdtemp(prefix="missionplan-perm-", dir="/tmp"))
    try:
        os.chmod(folder, 0o755)
        target = folder / "plans"
        code = ("import os, sys; from missionplan.files import check_writable_dir, check_writable_file\n"
                "from missionplan.errors import InputError\n"
                "if os.geteuid() == 0:\n    os.setgroups([]); os.setgid(65534); os.setuid(65534)\n"
                "for check, p in ((check_writable_dir, sys.argv[1]), (check_writable_file, sys.argv[2])):\n"
                "    try:\n        check(p)\n    except InputError as e:\n        print(e)\n")
        if os.geteuid() != 0:
            os.chmod(folder, 0o555)
        r = subprocess.run([sys.executable, "-c", code, str(target), str(folder / "x.csv")], capture_output=True,
                           text=True, timeout=60, env=dict(os.environ, PYTHONPATH=str(REPO)), cwd="/")
        assert r.returncode == 0, r.stderr
        lines = r.stdout.splitlines()
        assert lines == [f"--out {target}: no permission to create files in {folder}",
                         f"--out {folder / 'x.csv'}: no permission to create files in {folder}"]
        assert list(folder.iterdir()) == []
    finally:
        os.chmod(folder, 0o755)
        for p in folder.iterdir():
            p.unlink()
        folder.rmdir()
