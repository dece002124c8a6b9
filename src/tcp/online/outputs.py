"""``tcp predict``'s output files: the predictions file, CSV (one row per ROI,
:data:`tcp.online.results.CSV_COLUMNS`) or JSON (frames with their ROIs and polygons, plus the skipped frames),
chosen by the file's suffix; and the record of what it wrote (:class:`OutputFiles`).

tcp predict never replaces a file it did not write unless told ``--overwrite`` (issue 27). It knows what it
wrote from the manifest :data:`MANIFEST` (``.tcp-outputs.json``) it keeps in each folder it writes into: the
names of the files it wrote there. Every output file is checked before anything is predicted (one line naming
the first file that is there and not listed); the names written are recorded once the files are in.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import TextIO

import tcp
from tcp.core.errors import InputError
from tcp.core.io import atomic_path, write_text_atomic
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
            doc = {
                "tcp_version": tcp.__version__,
                "model": str(model_source),
                "input": result.input,
                "kind": result.kind,
                "n_frames": len(result.frames),
                "n_skipped": len(result.skipped),
                "skipped_counts": result.skip_counts,
                "skipped": [vars(s) for s in result.skipped],
                "frames": [fr.to_dict() for fr in result.frames],
            }
            tmp.write_text(json.dumps(doc, indent=1))
    return path


MANIFEST = ".tcp-outputs.json"
"""The file, in each folder tcp predict writes into, listing the names of the files it wrote there."""
WRITTEN_BY = "tcp predict"


def listed_outputs(folder) -> set[str]:
    """The names the manifest of ``folder`` lists (none when it has no manifest).

    Raises
    ------
    InputError
        A manifest that is not tcp predict's (not its JSON, another writer, names that are not plain names).
    """
    path = Path(folder) / MANIFEST
    if not (path.exists() or path.is_symlink()):
        return set()
    try:
        doc = json.loads(path.read_text()) if not path.is_symlink() else None
    except (OSError, ValueError):
        doc = None
    files = doc.get("files") if isinstance(doc, dict) and doc.get("written_by") == WRITTEN_BY else None
    if not isinstance(files, list) or not all(isinstance(f, str) and f and Path(f).name == f for f in files):
        raise InputError(
            path,
            f"is not {WRITTEN_BY}'s list of the files it wrote here; move it away, or --overwrite "
            "replaces it and every output file",
        )
    return set(files)


class OutputFiles:
    """The files one ``tcp predict`` writes: each checked before anything is predicted (:meth:`claim`), each
    recorded in its folder's manifest once written (:meth:`wrote`, :meth:`record`).

    Parameters
    ----------
    overwrite : bool
        ``--overwrite``: replace files tcp predict did not write too.
    """

    def __init__(self, overwrite: bool = False):
        self.overwrite = bool(overwrite)
        self._written: dict[Path, list[str]] = {}
        self._listed: dict[Path, set[str]] = {}

    def _listing(self, folder: Path) -> set[str]:
        """The names the manifest of ``folder`` lists; with ``--overwrite``, a manifest not tcp predict's lists none."""
        if folder not in self._listed:
            try:
                self._listed[folder] = listed_outputs(folder)
            except InputError:
                if not self.overwrite:
                    raise
                self._listed[folder] = set()
        return self._listed[folder]

    def claim(self, path) -> None:
        """InputError unless ``path`` is free or a file tcp predict wrote (its folder's manifest lists it), or
        ``--overwrite`` was given; and unless a manifest already in its folder is tcp predict's."""
        path = Path(path)
        listed = self._listing(path.parent)
        if self.overwrite or not (path.exists() or path.is_symlink()):
            return
        if path.is_symlink() or not path.is_file() or path.name not in listed:
            raise InputError(
                path,
                f"exists and is not a file {WRITTEN_BY} wrote (its folder's {MANIFEST} does not list "
                "it); --overwrite replaces it: move it away or choose another name",
            )

    def wrote(self, path) -> None:
        """Note that ``path`` was written (recorded by :meth:`record`)."""
        path = Path(path)
        self._written.setdefault(path.parent, []).append(path.name)

    def record(self) -> None:
        """Add the names written to each folder's manifest (written atomically)."""
        for folder, names in self._written.items():
            listed = self._listing(folder) | set(names)
            doc = {"written_by": WRITTEN_BY, "tcp_version": tcp.__version__, "files": sorted(listed)}
            write_text_atomic(folder / MANIFEST, json.dumps(doc, indent=1) + "\n")
        self._written.clear()
