"""Targets CSV -> ``Targets``.

The file has a header row; latitude and longitude columns (``lat``/``latitude`` and
``lon``/``lng``/``long``/``longitude``, any case), optional ``weight`` (> 0, at most 1e6) and ``id``.
Other columns are ignored. Values are WGS84 degrees. Every problem is a ``TargetsError``
naming the file, the 1-based row (the header is row 1) and the column.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
from pathlib import Path

import numpy as np

from ..errors import TargetsError
from ..files import input_file_problem
from ..types import Targets

LAT_NAMES = ("lat", "latitude", "lat_deg")
LON_NAMES = ("lon", "lng", "long", "longitude", "lon_deg")
WEIGHT_NAMES = ("weight", "w")
ID_NAMES = ("id", "name", "target_id")
MAX_WEIGHT = 1e6                 # a weight is a relative importance: 1e6 : 1 is past any use


def _find(header: list[str], names: tuple[str, ...]) -> int | None:
    for idx, col in enumerate(header):
        if col.strip().lower() in names:
            return idx
    return None


def parse_targets(text: str, source: str = "<targets>", sha256: str = "") -> Targets:
    if not text.strip():
        raise TargetsError(source, "file is empty (expected a header row with lat and lon columns)")
    try:
        dialect = csv.Sniffer().sniff(text[:4096], delimiters=",;\t")
    except csv.Error:
        dialect = csv.excel
    rows = list(csv.reader(io.StringIO(text), dialect))
    header = [h.strip() for h in rows[0]]
    seen: dict[str, int] = {}
    for idx, col in enumerate(header):
        key = col.lower()
        if not key:
            raise TargetsError(source, f"header column {idx + 1} is empty", row=1)
        if key in seen:
            raise TargetsError(source, f"duplicate header column '{col}'", row=1, column=col)
        seen[key] = idx
    for names, what in ((LAT_NAMES, "latitude"), (LON_NAMES, "longitude"), (WEIGHT_NAMES, "weight"),
                        (ID_NAMES, "id")):
        found = [h for h in header if h.lower() in names]
        if len(found) > 1:
            raise TargetsError(source, f"two {what} columns ('{found[0]}' and '{found[1]}'): keep one",
                               row=1, column=found[1])
    lat_i, lon_i = _find(header, LAT_NAMES), _find(header, LON_NAMES)
    if lat_i is None:
        raise TargetsError(source, "no latitude column (expected one of: " + ", ".join(LAT_NAMES) + ")", row=1)
    if lon_i is None:
        raise TargetsError(source, "no longitude column (expected one of: " + ", ".join(LON_NAMES) + ")", row=1)
    w_i, id_i = _find(header, WEIGHT_NAMES), _find(header, ID_NAMES)

    lats, lons, weights, ids = [], [], [], []
    used_ids: dict[str, int] = {}
    for rownum, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue  # blank lines are not targets
        if len(row) != len(header):
            raise TargetsError(source, f"has {len(row)} fields, header has {len(header)}", row=rownum)

        def number(idx: int, lo: float | None = None, hi: float | None = None) -> float:
            col = header[idx]
            raw = row[idx].strip()
            try:
                # float() also takes Python literal syntax ('1_0' is 10) and non-ASCII digits
                # ('١٢'); a CSV number is plain ASCII (nan and inf are refused below)
                if not raw.isascii() or "_" in raw:
                    raise ValueError(raw)
                value = float(raw)
            except ValueError:
                raise TargetsError(source, f"'{raw}' is not a number", row=rownum, column=col) from None
            if not math.isfinite(value):
                raise TargetsError(source, f"'{raw}' is not a finite number", row=rownum, column=col)
            if lo is not None and not (lo <= value <= hi):
                raise TargetsError(source, f"{value:g} is outside [{lo:g}, {hi:g}]", row=rownum, column=col)
            return value

        lats.append(number(lat_i, -90.0, 90.0))
        lons.append(number(lon_i, -180.0, 180.0))
        if w_i is not None:
            w = number(w_i)
            if w <= 0:
                raise TargetsError(source, f"weight must be > 0, got {w:g}", row=rownum, column=header[w_i])
            if w > MAX_WEIGHT:
                raise TargetsError(source, f"weight must be at most {MAX_WEIGHT:g}, got {w:g}", row=rownum,
                                   column=header[w_i])
            weights.append(w)
        else:
            weights.append(1.0)
        tid = row[id_i].strip() if id_i is not None else str(len(ids) + 1)
        if not tid:
            raise TargetsError(source, "id is empty", row=rownum, column=header[id_i])
        if tid in used_ids:
            raise TargetsError(source, f"id '{tid}' already used on row {used_ids[tid]}", row=rownum,
                               column=header[id_i])
        used_ids[tid] = rownum
        ids.append(tid)
    if not lats:
        raise TargetsError(source, "no target rows after the header")
    return Targets(lat_deg=np.array(lats), lon_deg=np.array(lons), weight=np.array(weights),
                   ids=tuple(ids), source=source, sha256=sha256)


def read_targets(path: str | Path) -> Targets:
    p = Path(path)
    why = input_file_problem(p)       # before opening: never block on a FIFO nor read /dev/zero
    if why is not None:
        raise TargetsError(str(p), why)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise TargetsError(str(p), "no such file") from None
    except IsADirectoryError:
        raise TargetsError(str(p), "is a directory, expected a CSV file") from None
    except OSError as exc:
        raise TargetsError(str(p), f"cannot read: {exc.strerror or exc}") from exc
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise TargetsError(str(p), f"is not UTF-8 text (byte {exc.start})") from exc
    return parse_targets(text, str(p), hashlib.sha256(data).hexdigest())


def write_targets_csv(path: str | Path, lat_deg, lon_deg, weight=None, ids=None) -> None:
    """Write a targets CSV (8 decimals, ~1 mm) atomically, with the usual file mode."""
    from ..files import write_atomic

    p = Path(path)
    lines = ["id,lat,lon" + (",weight" if weight is not None else "")]
    for k, (la, lo) in enumerate(zip(lat_deg, lon_deg)):
        tid = ids[k] if ids is not None else str(k + 1)
        line = f"{tid},{la:.8f},{lo:.8f}"
        if weight is not None:
            line += f",{weight[k]:g}"
        lines.append(line)
    p.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(p, "\n".join(lines) + "\n")
