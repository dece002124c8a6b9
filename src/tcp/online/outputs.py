"""``tcp predict``'s predictions file: CSV (one row per ROI, :data:`tcp.online.results.CSV_COLUMNS`) or JSON
(frames with their ROIs and polygons, plus the skipped frames), chosen by the file's suffix."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import TextIO

import tcp
from tcp.core.errors import InputError
from tcp.core.io import atomic_path
from tcp.online.results import CSV_COLUMNS, PathPrediction

OUTPUT_SUFFIXES = (".csv", ".json")


def write_csv(stream: TextIO, result: PathPrediction) -> None:
    """The CSV of ``result`` (a header, then one row per ROI; floats to 9 significant digits) onto ``stream``."""
    w = csv.DictWriter(stream, fieldnames=CSV_COLUMNS)
    w.writeheader()
    for fr in result.frames:
        for row in fr.rows():
            w.writerow({k: (f"{v:.9g}" if isinstance(v, float) else v) for k, v in row.items()})


def check_output_suffix(path) -> None:
    """InputError unless ``path`` names a .csv or .json file."""
    path = Path(path)
    if path.suffix.lower() not in OUTPUT_SUFFIXES:
        raise InputError(path, f"unknown output format {path.suffix!r}; expected a .csv or .json file name")


def write_predictions(path, result: PathPrediction, model_source="") -> Path:
    """CSV (one row per ROI) or JSON (frames with ROIs and polygons, plus the skipped frames) by suffix."""
    path = Path(path)
    check_output_suffix(path)
    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".csv":
            with open(tmp, "w", newline="") as f:
                write_csv(f, result)
        else:
            doc = {"tcp_version": tcp.__version__, "model": str(model_source), "input": result.input, "kind": result.kind,
                   "n_frames": len(result.frames), "n_skipped": len(result.skipped), "skipped_counts": result.skip_counts,
                   "skipped": [vars(s) for s in result.skipped], "frames": [fr.to_dict() for fr in result.frames]}
            tmp.write_text(json.dumps(doc, indent=1))
    return path
