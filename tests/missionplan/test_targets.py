import numpy as np
import pytest

from missionplan.errors import TargetsError
from missionplan.planning.targets import parse_targets, read_targets


def test_column_names_any_case_and_weight_id():
    t = parse_targets("ID,Latitude,LNG,Weight\na,33.1,-117.2,2\nb,33.2,-117.3,0.5\n", "x.csv")
    assert t.ids == ("a", "b")
    assert np.allclose(t.lat_deg, [33.1, 33.2]) and np.allclose(t.lon_deg, [-117.2, -117.3])
    assert np.allclose(t.weight, [2, 0.5])


def test_plain_number_forms_are_read():
    t = parse_targets("lat,lon,weight\n+1.5,-2.,1e1\n.5, 2E-1 ,3\n", "x.csv")
    assert t.lat_deg.tolist() == [1.5, 0.5] and t.lon_deg.tolist() == [-2.0, 0.2]
    assert t.weight.tolist() == [10.0, 3.0]


def test_defaults_and_blank_lines():
    t = parse_targets("lat,lon\n1,2\n\n3,4\n", "x.csv")
    assert t.ids == ("1", "2") and np.allclose(t.weight, 1.0)


def test_semicolon_and_bom(tmp_path):
    p = tmp_path / "g.csv"
    p.write_bytes("\ufefflat;lon\n1.5;2.5\n".encode("utf-8"))
    t = read_targets(p)
    assert t.lat_deg[0] == 1.5 and len(t.sha256) == 64


@pytest.mark.parametrize("text, expect", [
    ("", "file is empty"),
    ("lat,lon\n", "no target rows"),
    ("latitude,x\n1,2\n", "no longitude column"),
    ("lat,lon,lat\n1,2,3\n", "row 1, column 'lat': duplicate header"),
    ("lat,lon\n1,abc\n", "row 2, column 'lon': 'abc' is not a number"),
    ("lat,lon\n1,2\nnan,2\n", "row 3, column 'lat': 'nan' is not a finite number"),
    ("lat,lon\n1,inf\n", "row 2, column 'lon': 'inf' is not a finite"),
    # float() accepts these, a CSV number is plain: Python literal syntax, other scripts' digits
    ("lat,lon,weight\n1,2,1_0\n", "row 2, column 'weight': '1_0' is not a number"),
    ("lat,lon\n1_5.5,2\n", "row 2, column 'lat': '1_5.5' is not a number"),
    ("lat,lon\n1,\u0661\u0662\n", "row 2, column 'lon': '\u0661\u0662' is not a number"),
    ("lat,lon\n\uff11,2\n", "row 2, column 'lat': '\uff11' is not a number"),
    ("lat,lon,weight\n1,2,0x10\n", "row 2, column 'weight': '0x10' is not a number"),
    ("lat,lon,weight\n1,2,Infinity\n", "row 2, column 'weight': 'Infinity' is not a finite number"),
    ("lat,lon,weight\n1,2,-NaN\n", "row 2, column 'weight': '-NaN' is not a finite number"),
    ("lat,lon\n91,2\n", "row 2, column 'lat': 91 is outside [-90, 90]"),
    ("lat,lon\n1,-180.5\n", "row 2, column 'lon': -180.5 is outside [-180, 180]"),
    ("lat,lon,weight\n1,2,0\n", "row 2, column 'weight': weight must be > 0"),
    ("lat,lon,weight\n1,2,-3\n", "weight must be > 0"),
    ("lat,lon\n1,2,3\n", "row 2: has 3 fields, header has 2"),
    ("id,lat,lon\na,1,2\na,1,3\n", "row 3, column 'id': id 'a' already used on row 2"),
])
def test_errors_name_file_row_column(text, expect):
    with pytest.raises(TargetsError) as info:
        parse_targets(text, "geo.csv")
    msg = str(info.value)
    assert msg.startswith("geo.csv")
    assert expect in msg
    assert "\n" not in msg
    assert info.value.exit_code == 2


def test_missing_file(tmp_path):
    with pytest.raises(TargetsError, match="no such file"):
        read_targets(tmp_path / "nope.csv")


def test_not_utf8(tmp_path):
    p = tmp_path / "bin.csv"
    p.write_bytes(b"lat,lon\n\xff\xfe,1\n")
    with pytest.raises(TargetsError, match="not UTF-8"):
        read_targets(p)


def test_weights_up_to_1e6_and_no_more():
    t = parse_targets("lat,lon,weight\n1,2,1e6\n", "x.csv")
    assert t.weight.tolist() == [1e6]
    with pytest.raises(TargetsError) as info:
        parse_targets("lat,lon,weight\n1,2,1\n3,4,1e300\n", "x.csv")
    msg = str(info.value)
    assert msg == "x.csv, row 3, column 'weight': weight must be at most 1e+06, got 1e+300"


@pytest.mark.parametrize("kind", ["device", "directory", "fifo", "huge"])
def test_a_targets_path_that_is_no_regular_file_or_over_2_gib_is_refused_before_reading(tmp_path, kind):
    import os

    path = {"device": "/dev/zero", "directory": str(tmp_path)}.get(kind)
    if kind == "fifo":
        path = str(tmp_path / "geo.csv")
        os.mkfifo(path)              # opening it would block until a writer came
    elif kind == "huge":
        path = str(tmp_path / "geo.csv")
        with open(path, "wb") as fh:
            fh.write(b"lat,lon\n")
            fh.truncate((2 << 30) + 1)   # sparse: no disk used, never read
    with pytest.raises(TargetsError) as info:
        read_targets(path)
    msg = str(info.value)
    assert msg.startswith(path + ": ") and "\n" not in msg and info.value.exit_code == 2
    assert {"device": "is a device, not a regular file", "directory": "is a directory",
            "fifo": "is a FIFO, not a regular file", "huge": "over the 2 GiB"}[kind] in msg
