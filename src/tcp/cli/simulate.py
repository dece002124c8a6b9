"""``tcp simulate``: write simulated robot run logs (run-log folders or ROS bags)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tcp.core.errors import ConfigError
from tcp.core.io import replace_path


def parser() -> argparse.ArgumentParser:
    """The ``tcp simulate`` command line."""
    p = argparse.ArgumentParser(
        prog="tcp simulate", description="Write simulated robot run logs (run-log folder format)."
    )
    p.add_argument(
        "--out",
        required=True,
        type=Path,
        metavar="DIR",
        help="output folder, new or empty (see --overwrite); one run-log folder per run is written inside it",
    )
    p.add_argument(
        "--preset",
        default="small",
        choices=["small", "default", "speed"],
        help="simulator preset (default: small; speed: runs at speeds drawn in 0.1-0.5 m/s, changing within each run)",
    )
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--runs", type=int, default=None, help="number of runs")
    p.add_argument("--frames", type=int, default=None, help="frames per run")
    p.add_argument(
        "--format",
        default="folder",
        choices=["folder", "rosbag2", "rosbag1"],
        help="folder: run-log folders (default); rosbag2: one ROS 2 bag folder per run (+ tcp_extrinsics.yaml); "
        "rosbag1: one ROS 1 <run>.bag file per run (+ <run>.tcp_extrinsics.yaml)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="write into a folder that is not empty: replace, in DIR, each entry of a name this command "
        "writes (run_NNN; for rosbag1 run_NNN.bag and run_NNN.tcp_extrinsics.yaml) that tcp simulate "
        "wrote before (a run-log folder whose run.yaml has a 'simulator' section, or a bag with a tcp "
        "side file), files added inside it included, each only once its new run is complete; "
        "anything else in DIR is kept, and any other entry of such a name is an error. A leftover "
        "run_NNN.partial is removed only if it carries tcp's marker file",
    )
    p.add_argument(
        "--texture",
        action="append",
        default=[],
        metavar="TYPE=FILE",
        help="take terrain type TYPE's look from a PNG or JPEG photo (repeatable; the look's tint and "
        "contrast, the sun, the roughness and the artifacts apply; sim.terrain_texture_files)",
    )
    p.add_argument(
        "--texture-scale",
        action="append",
        default=[],
        metavar="TYPE=METRES",
        help="metres of ground one photo width covers (default: the type's built-in scale; "
        "sim.terrain_texture_scale_m)",
    )
    p.add_argument(
        "--sheet",
        type=Path,
        default=None,
        metavar="PNG",
        help="also write a contact sheet of the runs (frames per terrain type, ROIs drawn) to PNG",
    )
    return p


def simulate(argv):
    # deferred: the simulator, OpenCV and the bag writer, for `tcp simulate` only
    from tcp.sim import simulate_dataset
    from tcp.sim.source import sim_config

    a = parser().parse_args(argv)
    if a.sheet is not None and a.format != "folder":
        raise ConfigError(f"--sheet draws run-log folders: give it with --format folder, not --format {a.format}")
    overrides = {k: v for k, v in (("seed", a.seed), ("n_runs", a.runs), ("frames_per_run", a.frames)) if v is not None}
    types = sim_config({"preset": a.preset, "sim": overrides}).terrain_types
    if a.texture:
        overrides["terrain_texture_files"] = _per_type(a.texture, types, "--texture", str)
    if a.texture_scale:
        overrides["terrain_texture_scale_m"] = _per_type(a.texture_scale, types, "--texture-scale", float)
    cfg = sim_config({"preset": a.preset, "sim": overrides}).validate("sim")
    if a.format == "folder":
        paths = simulate_dataset(cfg, a.out, progress=True, overwrite=a.overwrite)
    else:
        paths = _simulate_bags(cfg, a.out, a.format, a.overwrite)
    _note_runs_kept(a.out, paths)
    for path in paths:
        print(path)
    if a.format == "folder":
        print(
            f"wrote {len(paths)} run log(s); train on them with: tcp train data=folder 'data.paths=[{a.out.resolve()}]'"
        )
    else:
        kind = "ROS 2" if a.format == "rosbag2" else "ROS 1"
        print(
            f"wrote {len(paths)} {kind} bag(s); train on them with: tcp train data=folder 'data.paths=[{a.out.resolve()}]'"
        )
    if a.sheet is not None:
        # deferred: the figures, for `tcp simulate --sheet` only
        from tcp.reporting.figures import contact_sheet

        print(f"contact sheet: {contact_sheet(paths, a.sheet).path}")
    return 0


def _per_type(items, types, option: str, convert) -> list:
    """``TYPE=VALUE`` options as a list aligned with ``types`` (null where no option names the type).

    Raises
    ------
    ConfigError
        An item without ``=``, an unknown or repeated type, or a value ``convert`` refuses.
    """
    out = [None] * len(types)
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not value:
            raise ConfigError(f"{option} {item!r}: expected TYPE=VALUE with TYPE one of {types}")
        if name not in types:
            raise ConfigError(f"{option} {item!r}: unknown terrain type {name!r}; the preset's types are {types}")
        if out[types.index(name)] is not None:
            raise ConfigError(f"{option} {item!r}: terrain type {name!r} given twice")
        try:
            out[types.index(name)] = convert(value)
        except ValueError:
            raise ConfigError(f"{option} {item!r}: {value!r} is not a {convert.__name__}") from None
    return out


def _bag_names(name: str, fmt: str) -> list[str]:
    """The entries ``tcp simulate --format fmt`` writes for run ``name``: a ROS 2 bag folder, or a ROS 1 bag
    file and its side file."""
    # deferred: the simulator, OpenCV and the bag writer, for `tcp simulate` only
    from tcp.data.rosbag.sidefile import SIDE_FILE

    return [name] if fmt == "rosbag2" else [f"{name}.bag", f"{name}.{SIDE_FILE}"]


def _written_by_tcp(path: Path) -> bool:
    """A simulated run-log folder, a bag with a tcp side file, or such a side file (not a link)."""
    # deferred: the simulator, OpenCV and the bag writer, for `tcp simulate` only
    from tcp.data.rosbag.sidefile import written_by_tcp_bag
    from tcp.sim.simulate import written_by_simulate

    if path.is_symlink():
        return False
    return written_by_simulate(path) or written_by_tcp_bag(path)


def _simulate_bags(cfg, out: Path, fmt: str, overwrite: bool) -> list[Path]:
    """Simulate into a temporary folder inside ``out``, write each run as a bag there, then move each bag
    into ``out`` (:func:`tcp.core.io.replace_path`: an entry it replaces goes only once the new one is in)."""
    import tempfile

    # deferred: the simulator, OpenCV and the bag writer, for `tcp simulate` only
    from tcp.data.rosbag.sidefile import side_file_path
    from tcp.data.rosbag.writer import write_rosbag
    from tcp.data.runlog import read_runlog
    from tcp.sim import simulate_dataset
    from tcp.sim.simulate import check_destination, run_name

    names = [n for k in range(cfg.n_runs) for n in _bag_names(run_name(k), fmt)]
    check_destination(out, names, overwrite, replaceable=_written_by_tcp)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    with tempfile.TemporaryDirectory(dir=out, prefix=".tcp-simulate-") as tmp:
        folders = simulate_dataset(cfg, Path(tmp) / "logs", progress=True)
        for f in folders:
            bag = write_rosbag(read_runlog(f), Path(tmp) / "bags" / f.name, format=fmt)
            parts = [bag] if bag.is_dir() else [bag, side_file_path(bag)]
            for part in parts:
                replace_path(part, out / part.name)
            paths.append(out / bag.name)
    return paths


def _note_runs_kept(out: Path, written) -> None:
    """Say on stderr which other runs ``out`` holds (a later data.paths=[out] reads them too)."""
    # deferred: the simulator, OpenCV and the bag writer, for `tcp simulate` only
    from tcp.data.sources import is_run

    written = {Path(p).name for p in written}
    others = sorted(p.name for p in out.iterdir() if p.name not in written and not p.name.startswith(".") and is_run(p))
    if others:
        print(
            f"tcp simulate: note: {out} also holds {', '.join(others)} (kept; training on the folder reads them too)",
            file=sys.stderr,
        )
