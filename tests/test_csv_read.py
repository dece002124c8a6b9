"""tcp.core.numcsv.read_csv (numeric files in one numpy call) against tcp.core.io.read_csv (the csv module), the
reader it stands in for, on tcp's own logs and on random files built to break it."""

from __future__ import annotations

import random

import numpy as np
import pytest

from tcp.core import io, numcsv
from tcp.core.errors import InputError
from tcp.core.io import write_csv
from tcp.core.numcsv import read_csv


def _outcome(fn, *args):
    try:
        return "ok", fn(*args)
    except InputError as e:
        return "error", str(e)
    except ValueError as e:  # read_csv re-raises numpy's error for a value that neither parses nor is reported
        return "ValueError", str(e)


def _same_columns(a: dict, b: dict) -> bool:
    if list(a) != list(b):
        return False
    for k in a:
        x, y = a[k], b[k]
        if x.dtype != y.dtype or x.shape != y.shape:
            return False
        if x.dtype == np.float64 and not np.array_equal(x.view(np.uint64), y.view(np.uint64)):  # to the bit
            return False
        if x.dtype != np.float64 and not np.array_equal(x, y):
            return False
    return True


NUMBERS = ["0", "-0", "1", "+2", ".5", "5.", "1e3", "-2.5E-7", "1e400", "1e-400", "123456789012345678901234567890"]
NOISE = ["", " 1", "1 ", "nan", "inf", "x", '"1"', "1_0", "1.2.3", "e5", "1e", "--1", "0x10", "\r", "\t1", "é"]


def _number(rng: random.Random) -> str:
    r = rng.random()
    if r < 0.4:
        return repr(rng.uniform(-1e3, 1e3) * 10 ** rng.randint(-12, 12))
    if r < 0.7:
        return "%.9g" % rng.gauss(0, 10)  # write_csv's format
    if r < 0.8:
        return str(rng.randint(-(10**6), 10**6))
    return rng.choice(NUMBERS)


def _random_file(rng: random.Random) -> tuple[str, list[str]]:
    """A CSV text with a header of 1-4 of ``t, az, b, c`` (sometimes a spaced or quoted name), numeric rows,
    and now and then a flaw: a noisy value, an empty or comma-only row, one or two ragged rows, ``\\r\\n`` or a
    lone ``\\r``."""
    names = rng.sample(["t", "az", "b", "c"], rng.randint(1, 4))
    header = list(names)
    if rng.random() < 0.1:
        header[0] = rng.choice([f" {names[0]}", f'"{names[0]}"', f"{names[0]} "])
    rows = [[_number(rng) for _ in names] for _ in range(rng.randint(0, 30))]
    flaw = rng.random()
    if rows and flaw < 0.25:
        rows[rng.randrange(len(rows))][rng.randrange(len(names))] = rng.choice(NOISE)
    elif rows and flaw < 0.35:
        rows.insert(rng.randrange(len(rows)), [""] * len(names))  # a comma-only row (or an empty one)
    elif rows and flaw < 0.45:
        row = rows[rng.randrange(len(rows))]
        row.append("7") if rng.random() < 0.5 or len(row) == 1 else row.pop()  # one field too many or too few
    elif len(rows) > 1 and len(names) > 1 and flaw < 0.55:  # as many fields in all, but two rows ragged
        a, b = rng.sample(range(len(rows)), 2)
        rows[a].append("7")
        rows[b].pop()
    eol = rng.choice(["\n", "\n", "\r\n", "\r"])
    text = eol.join(",".join(r) for r in [header, *rows])
    if rng.random() < 0.7:
        text += eol
    if rng.random() < 0.05:
        text += eol  # an empty last line
    return text, names


def test_random_files_read_as_the_csv_module_reads_them(tmp_path):
    rng = random.Random(20261225)
    took_fast = 0
    for i in range(600):
        text, names = _random_file(rng)
        path = tmp_path / f"f{i}.csv"
        path.write_bytes(text.encode("utf-8"))
        required = {n: float for n in rng.sample(names, rng.randint(1, len(names)))}
        if rng.random() < 0.1:
            required["missing"] = float
        optional = {"c": float, "zz": float} if rng.random() < 0.3 else None
        fast = _outcome(read_csv, path, required, optional)
        slow = _outcome(io.read_csv, path, required, optional)
        assert fast[0] == slow[0], (text, fast, slow)
        if fast[0] == "ok":
            assert _same_columns(fast[1], slow[1]), text
        else:
            assert fast[1] == slow[1]
        took_fast += numcsv._read_numeric_csv(path, required, optional or {}) is not None
    # the comparison means something: a good share of the files take each path
    assert 150 < took_fast < 450


def test_tcp_logs_take_the_numeric_path_with_the_values_float_reads(tmp_path):
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(1e-3, 2e-2, 500))
    az = rng.normal(1.0, 0.3, 500)
    path = tmp_path / "imu.csv"
    write_csv(path, {"t": t, "az": az})  # "%.9g", "\r\n" line ends: what the simulator writes
    assert numcsv._read_numeric_csv(path, {"t": float, "az": float}, {}) is not None
    cols = read_csv(path, {"az": float, "t": float})
    lines = path.read_text().splitlines()[1:]
    assert list(cols) == ["az", "t"]
    assert cols["t"].tolist() == [float(line.split(",")[0]) for line in lines]
    assert cols["az"].tolist() == [float(line.split(",")[1]) for line in lines]
    assert all(c.flags.c_contiguous and c.dtype == np.float64 for c in cols.values())


@pytest.mark.parametrize(
    "text, message",
    [
        ("t,az\n0,1\n1,x\n", r"row 3, column 'az': cannot parse 'x' as float"),
        ("t,az\n0,1\n1\n", r"row 3 has 1 fields, header has 2"),
        ("t,az\n0\n1\n", r"row 2 has 1 fields, header has 2"),  # every row short: a consistent table
        ("t\n0\n", r"missing column\(s\) \['az'\]"),
        ("", r"empty file"),
    ],
)
def test_a_bad_numeric_file_is_named_as_before(tmp_path, text, message):
    path = tmp_path / "imu.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        read_csv(path, {"t": float, "az": float})


def test_rows_wider_than_the_header_read_as_the_csv_module_reads_them(tmp_path):
    path = tmp_path / "imu.csv"
    path.write_text("t,az\n0,1,9\n1,2,9\n")  # the csv module's reader keeps the header's columns
    assert numcsv._read_numeric_csv(path, {"t": float, "az": float}, {}) is None
    assert read_csv(path, {"t": float, "az": float})["az"].tolist() == [1.0, 2.0]


def test_text_and_integer_columns_keep_the_csv_module_reader(tmp_path):
    path = tmp_path / "frames.csv"
    path.write_text("frame_id,t,file\n0,0.5,images/000000.jpg\n1,1.0,images/000001.jpg\n")
    assert numcsv._read_numeric_csv(path, {"frame_id": int, "t": float}, {}) is None
    cols = read_csv(path, {"frame_id": int, "t": float, "file": str})
    assert cols["frame_id"].dtype == np.int64 and cols["frame_id"].tolist() == [0, 1]
    assert cols["file"].tolist() == ["images/000000.jpg", "images/000001.jpg"]
    digits = tmp_path / "ids.csv"  # numeric text, but an integer column: int64, as the csv module's reader gives
    digits.write_text("frame_id,t\n0,0.5\n1,1.5\n")
    ids = read_csv(digits, {"frame_id": int, "t": float})
    assert ids["frame_id"].dtype == np.int64 and ids["frame_id"].tolist() == [0, 1]
    assert ids["t"].tolist() == [0.5, 1.5]
