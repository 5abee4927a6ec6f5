"""Writing files: the one atomic writer, and the checks that an output path is writable.

``write_atomic`` writes a whole file or nothing: the data goes to a temporary file in the same
folder, is flushed to disk and then renamed over the target (``os.replace``), so a reader sees
the old file or the new one, never half of one. The file gets the mode any program gets from
``open()``: ``0o666`` masked by the process umask (0644 with the usual umask 022), unlike
``tempfile.mkstemp``'s 0600.

``input_file_problem`` says why a path cannot be read as an input file (not a regular file:
``/dev/zero``, a folder, a FIFO; or over ``MAX_INPUT_BYTES``) before it is opened, so a reader
never blocks on a FIFO nor reads a device without end.

``check_replaceable`` keeps files safe from our outputs: an output path is never one of the
run's inputs, and an existing file there is replaced only when it is what missionplan writes
under that name (``sniff`` reads its first bytes: a WPL mission, a QGC .plan, our plan.json,
GeoJSON, PNG, a targets CSV we wrote) or when the user says ``--force``.

``check_writable_dir`` and ``check_writable_file`` turn an unusable output path into a one-line
``InputError`` (exit 2) before any work is done. They probe by creating and removing a temporary
file in the nearest folder that exists, and leave nothing behind.

Light on purpose (no third-party imports): the CLI calls the checks before the first expensive
step.
"""

from __future__ import annotations

import errno
import os
import re
import stat
from pathlib import Path
from typing import Iterable

from .errors import InputError

_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)


MAX_INPUT_BYTES = 2 << 30        # 2 GiB: far past any targets CSV or fleet file we can plan


def input_file_problem(path: str | os.PathLike) -> str | None:
    """Why ``path`` is no input file we read, in words for a one-line error, or None: it does
    not exist, is not a regular file (a folder, a device such as /dev/zero, a FIFO, a socket)
    or is larger than ``MAX_INPUT_BYTES``. Looks at the file's status only (never opens it)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return "no such file"
    except OSError as exc:
        return f"cannot read: {exc.strerror or exc}"
    if stat.S_ISDIR(st.st_mode):
        return "is a directory, expected a file"
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode)
                or stat.S_ISBLK(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode) else "special")
        return f"is {kind}, not a regular file"
    if st.st_size > MAX_INPUT_BYTES:
        return f"is {st.st_size / 2**30:.1f} GiB, over the {MAX_INPUT_BYTES >> 30} GiB an input file may have"
    return None


def _temp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.urandom(4).hex()}.tmp")


def write_atomic(path: str | os.PathLike, data: str | bytes, *, mode: int = 0o666) -> Path:
    """Write ``data`` to ``path`` atomically; return the path.

    ``str`` is written as UTF-8 exactly as given (no newline translation), ``bytes`` as they are.
    The new file's permissions are ``mode & ~umask`` (the kernel applies the umask, as for
    ``open()``), also when it replaces an existing file. The folder must exist. Raises OSError
    (the temporary file is removed first).
    """
    target = Path(path)
    payload = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    for _ in range(100):
        tmp = _temp_name(target)
        try:
            fd = os.open(tmp, _FLAGS, mode)
            break
        except FileExistsError:
            continue
    else:  # pragma: no cover - 100 collisions of 32 random bits
        raise FileExistsError(errno.EEXIST, "no free temporary name", str(target))
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return target


# --------------------------------------------------------------------------- output path checks


def _probe(folder: Path, what: str, path: str | os.PathLike) -> None:
    """Create and remove a temporary file in ``folder``; InputError saying why that fails."""
    probe = folder / f".missionplan-probe-{os.urandom(4).hex()}"
    try:
        fd = os.open(probe, _FLAGS, 0o600)
    except OSError as exc:
        if exc.errno == errno.EROFS:
            why = f"{folder} is on a read-only file system"
        elif exc.errno in (errno.EACCES, errno.EPERM):
            why = f"no permission to create files in {folder}"
        elif exc.errno == errno.ENOENT:          # /proc and the like: the folder exists but takes no files
            why = f"cannot create files in {folder} (not a writable file system)"
        else:
            why = f"cannot create files in {folder} ({exc.strerror or exc})"
        raise InputError(f"{what} {path}: {why}") from exc
    os.close(fd)
    try:
        os.unlink(probe)
    except OSError as exc:  # pragma: no cover - we just created it
        raise InputError(f"{what} {path}: cannot remove the test file {probe} ({exc.strerror or exc})") from exc


def _nearest_existing(p: Path) -> Path:
    """``p`` or its closest ancestor that exists (as anything: a folder, or a file in the way)."""
    p = Path(os.path.abspath(p))
    while not os.path.lexists(p) and p.parent != p:
        p = p.parent
    return p


def check_writable_dir(path: str | os.PathLike, what: str = "--out") -> None:
    """InputError (one line naming ``what`` and ``path``) unless ``path`` is a folder we can
    write files in, or a folder we could create: it exists and is not a folder, a parent is a
    file, or the nearest existing folder is read-only, virtual (/proc) or not ours to write."""
    p = Path(path)
    if os.path.lexists(p) and not p.is_dir():
        raise InputError(f"{what} {path}: exists and is not a folder")
    anchor = _nearest_existing(p)
    if not anchor.is_dir():
        raise InputError(f"{what} {path}: {anchor} is a file, not a folder")
    _probe(anchor, what, path)


def check_writable_file(path: str | os.PathLike, what: str = "--out") -> None:
    """InputError (one line naming ``what`` and ``path``) unless a file can be written at ``path``
    (atomically, so its folder must take new files): it is a folder, its folder does not exist
    or is a file, or that folder is read-only, virtual (/proc) or not ours to write."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{what} {path}: is a directory, expected a file name")
    if os.path.lexists(p) and not p.is_file():
        raise InputError(f"{what} {path}: exists and is not a regular file")
    folder = Path(os.path.abspath(p)).parent
    if not folder.is_dir():
        anchor = _nearest_existing(folder)
        if anchor.is_dir():
            raise InputError(f"{what} {path}: folder {folder} does not exist")
        raise InputError(f"{what} {path}: {anchor} is a file, not a folder")
    _probe(folder, what, path)


# --------------------------------------------------------------------------- files kept safe

_SNIFF_BYTES = 512
_JSON_KINDS = (("plan-json", re.compile(rb'"format"\s*:\s*"missionplan\.plan"')),
               ("outputs", re.compile(rb'"format"\s*:\s*"missionplan\.outputs"')),
               ("qgc-plan", re.compile(rb'"fileType"\s*:\s*"Plan"')),
               ("geojson", re.compile(rb'"type"\s*:\s*"FeatureCollection"')))
_TARGETS_HEADER = re.compile(rb"id,lat,lon(,weight)?\r?\n")
WHAT_KIND = {"wpl": "a QGC WPL mission", "qgc-plan": "a QGC .plan mission", "plan-json": "a missionplan plan.json",
             "geojson": "a GeoJSON file", "png": "a PNG picture", "targets-csv": "a targets CSV missionplan wrote",
             "outputs": "a missionplan outputs list"}


def sniff(path: str | os.PathLike) -> str | None:
    """The kind of file missionplan writes that ``path`` holds, from its first bytes: 'wpl',
    'qgc-plan', 'plan-json', 'geojson', 'png', 'targets-csv', 'outputs'; None for anything
    else (or an unreadable file)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(_SNIFF_BYTES)
    except OSError:
        return None
    if head.startswith(b"QGC WPL "):
        return "wpl"
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return "png"
    if _TARGETS_HEADER.match(head):
        return "targets-csv"
    if head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"{"):
        for kind, pattern in _JSON_KINDS:
            if pattern.search(head):
                return kind
    return None


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def check_replaceable(path: str | os.PathLike, what: str, kinds: Iterable[str], *,
                      inputs: Iterable[str | os.PathLike | None] = (), force: bool = False) -> None:
    """InputError (one line naming ``what`` and ``path``, exit 2) unless this run may write
    ``path``: it is never one of ``inputs`` (the same file, by path or inode; not even with
    ``force``), and an existing non-empty file must be one of ``kinds`` (see ``sniff``), or
    ``force`` given. A missing or empty file may be written. Reads at most its first bytes."""
    p = Path(path)
    for inp in inputs:
        if inp is not None and str(inp) != "" and _same_file(p, Path(inp)):
            raise InputError(f"{what} {p}: is {inp}, an input of this run; an output never replaces an "
                             "input (choose another output path)")
    if force or not os.path.lexists(p) or p.is_dir():
        return
    try:
        if p.is_file() and os.path.getsize(p) == 0:
            return
    except OSError:
        pass
    kinds = tuple(kinds)
    got = sniff(p) if p.is_file() else None
    if got in kinds:
        return
    want = " or ".join(WHAT_KIND.get(k, k) for k in kinds)
    raise InputError(f"{what} {p}: exists and is not {want}; missionplan replaces only files it wrote "
                     "(give another path, remove the file, or --force)")
