"""Numeric CSV tables read in one numpy call: :func:`read_csv` is :func:`tcp.core.io.read_csv` (the same columns,
the same values to the bit, the same errors), faster on a file of decimal numbers only, as the simulator's
trajectory and second accelerometer draw are (a default run's 82,000-row trajectory: 18 ms against 166 ms,
2-core AMD EPYC VM).

No warning filter is touched (``warnings.catch_warnings`` is not thread-safe, and the ground truth is read in a
thread too: :func:`tcp.data.dataset.build_samples`).

Kept apart from :mod:`tcp.core.io`, which the simulator's cache key holds (:data:`tcp.core.cachekey.SIM_MODULES`):
a faster reader must not make every simulated data set stale. Only the readers outside that key use it (the
simulator's ground truth, :mod:`tcp.data.truth`).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from tcp.core.io import read_csv as read_csv_module


def read_csv(path, required: dict, optional: dict | None = None) -> dict:
    """:func:`tcp.core.io.read_csv`: a numeric file's columns from :func:`_read_numeric_csv`, any other file's
    (and every error) from the csv module's reading there."""
    path = Path(path)
    optional = optional or {}
    numeric = _read_numeric_csv(path, required, optional)
    return numeric if numeric is not None else read_csv_module(path, required, optional)


# the bytes of a numeric CSV's rows (:func:`_read_numeric_csv`): decimal numbers, commas and line feeds
_NUMERIC_BYTES = b"0123456789.+-eE,\n"


def _read_numeric_csv(path: Path, required: dict, optional: dict) -> dict | None:
    """:func:`tcp.core.io.read_csv`'s columns of a CSV of decimal numbers only (a trajectory, an accelerometer
    draw), parsed in one numpy call, or None for any other file.

    Numeric: every wanted column is ``float``, and the rows (after the header, ``"\\n"`` or ``"\\r\\n"`` line
    ends) hold only digits, ``.+-eE`` and commas, every one with the header's number of fields. The csv module
    then splits them at every comma, and ``np.loadtxt`` reads the same digits with the parser ``float()`` uses
    (``PyOS_string_to_double``), so the values are the same to the bit; both skip empty lines. Anything else
    (text, blanks, ``nan``, a missing column, a ragged row, a value that does not parse) returns None.
    """
    try:
        data = path.read_bytes().replace(b"\r\n", b"\n")
        header = [h.strip() for h in next(csv.reader([data.partition(b"\n")[0].decode("ascii")]), [])]
    except (OSError, UnicodeDecodeError, csv.Error):
        return None
    want = {**required, **{k: v for k, v in optional.items() if k in header}}
    if not header or any(c not in header for c in required) or any(t is not float for t in want.values()):
        return None
    body = data.partition(b"\n")[2]
    if body.translate(None, _NUMERIC_BYTES):
        return None
    if not body.strip(b"\n"):  # no rows (loadtxt would warn)
        return {k: np.array([], dtype=np.float64) for k in want}
    try:  # raises on a value it cannot read and on a row with another number of fields than the others
        table = np.loadtxt(io.StringIO(body.decode("ascii")), delimiter=",", comments=None, dtype=np.float64, ndmin=2)
    except ValueError:
        return None
    if table.shape[1] != len(header):
        return None
    return {k: table[:, header.index(k)].copy() for k in want}
