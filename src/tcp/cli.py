"""The ``tcp`` command: train and prepare (the Hydra apps), simulate, plugins, ... Thin: the work lives in the
modules."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from tcp import plugins, schema
from tcp.errors import ConfigError, TcpError
from tcp.io import replace_path

USAGE = """usage: tcp <command> [args]

commands:
  train [overrides...]   run an experiment (Hydra): tcp train tnud.cd_gate=0.45 regressor/kernel=matern52
                         a sweep: tcp train -m tnud.cd_gate=0.35,0.4,0.45,0.5
  prepare [overrides...] fill the feature cache `tcp train` with the same overrides reads, fitting nothing;
                         in N parallel jobs: tcp prepare --jobs N ... (a joblib multirun, job i the runs i::N:
                         tcp prepare -m prepare.shards=N 'prepare.shard=range(N)' hydra/launcher=joblib)
  simulate --out DIR     write simulated robot run logs (the format `data=folder` reads) into a new or empty DIR
                         (--overwrite: replace the runs an earlier tcp simulate wrote there)
  plugins                list every registered stage by kind and name, and who provides it
  predict --model M IN   costs for new images, a folder, or a run log (CSV/JSON, overlays, costmap)
                         at a planned speed: --speed M/S (a model trained with features.speed=true needs it)
  compare RUN|EXPERIMENT thesis Tables 4.1/4.3 and Fig. 4.4 across a sweep's child runs (MLflow)
  motion-stats [ROOT]    motion features per 0.25 m of travel of BorealTC-style IMU + wheel-speed CSV logs
"""


def conf_dir() -> Path:
    """The composition configs: $TCP_CONF_DIR, else conf/ of the source checkout tcp is installed from."""
    env = os.environ.get("TCP_CONF_DIR")
    if env:
        return Path(env).resolve()
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / "conf" / "train.yaml").is_file():
            return parent / "conf"
    raise SystemExit("tcp: cannot find conf/train.yaml; install tcp editable from its checkout (pip install -e .) or set TCP_CONF_DIR")


def full_error() -> bool:
    """Hydra's switch for complete stack traces (``HYDRA_FULL_ERROR=1``), which tcp honours for ``train`` too."""
    return os.environ.get("HYDRA_FULL_ERROR") == "1"


def _error_text(error) -> str:
    """One exception's message as one line: no ``full_key:``/``object_type=`` detail lines, no config search
    path, the available options of a group listed with commas."""
    lines, options = [], None
    for line in str(error).splitlines():
        if line.startswith("Config search path"):
            break
        if line.startswith("\t") and options is not None:
            options.append(line.strip())
        elif line.strip() and not line.startswith(" "):
            if options:
                lines.append(", ".join(options))
            options = [] if line.startswith("Available options") else None
            lines.append(line.strip())
    if options:
        lines.append(", ".join(options))
    return " ".join(lines)


def one_line(error, schemas=()) -> str:
    """A Hydra or OmegaConf error and its direct cause (what Hydra itself prints) as one line.

    An unknown key of a structured config (``Key 'foo' not in 'PairingConfig'``) gets the key's full name
    and the schema's fields, from ``schemas`` (dataclasses, looked up by name), in place of Hydra's
    ``+key`` hint (appending to a schema is refused as well).
    """
    import dataclasses
    import re

    from omegaconf.errors import OmegaConfBaseException

    chain = [error] + ([error.__cause__] if isinstance(error.__cause__, OmegaConfBaseException) else [])
    parts = [t for t in (_error_text(e) for e in chain) if t and t != "None"]
    text = "; ".join(dict.fromkeys(parts))
    full = "\n".join(str(e) for e in chain)
    unknown = re.search(r"Key '([^']+)' not in '(\w+)'", full)
    if unknown:
        text = re.sub(r"\s*To append to your config use \S+", "", text)
        key = re.search(r"full_key: (\S+)", full)
        if key and key.group(1) not in text:
            text += f" (key {key.group(1)})"
        node = {s.__name__: s for s in schemas}.get(unknown.group(2))
        if node is not None and dataclasses.is_dataclass(node):
            text += f"; allowed: {', '.join(f.name for f in dataclasses.fields(node))}"
    return text


class _HydraJobLineFilter:
    """``sys.stderr`` without Hydra's ``Error executing job with overrides: [...]`` line: a single run's
    overrides are the user's own command line, and the error itself follows in one line."""

    PREFIX = "Error executing job with overrides: "

    def __init__(self, stream):
        self.stream = stream

    def write(self, text):
        return len(text) if text.startswith(self.PREFIX) else self.stream.write(text)

    def __getattr__(self, name):
        return getattr(self.stream, name)


def train(argv):
    """``tcp train``: the Hydra app of :func:`tcp.experiment.run` (:func:`hydra_command`). ``prepare.*`` (``tcp
    prepare``'s options; ``prepare: null`` in an experiment) is refused by name."""
    taken = [a for a in argv if _override_key(a).startswith("prepare.")]
    if taken:
        raise ConfigError(f"{taken[0]}: prepare.shard and prepare.shards are options of tcp prepare (which fills the "
                          f"feature cache); tcp train does not take them")

    def _train(cfg):
        # deferred: torch, GPyTorch and MLflow's tracking, for `tcp train` only
        from tcp.experiment import run
        from tcp.parallel import size_threads_to_allocation

        size_threads_to_allocation()  # a scheduler's job (SLURM, submitit_local): threads = its allocated CPUs
        return run(cfg)

    return hydra_command("tcp train", _train, argv)


def hydra_command(prog: str, task, argv):
    """Run ``task(cfg)`` as the Hydra app composed from ``conf/train.yaml`` with Hydra's command line ``argv``.

    A config mistake (composition, a value out of range) is raised as one ConfigError line, without a
    traceback unless ``HYDRA_FULL_ERROR=1``."""
    import hydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    stages = plugins.register_stages(conf_dir())

    @hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="train")
    def _app(cfg):
        return task(cfg)

    sys.argv = [prog] + list(argv)
    if full_error():
        return _app()
    multirun = any(a in ("-m", "--multirun") for a in argv)  # there, Hydra's line says which job failed
    old = os.environ.get("HYDRA_FULL_ERROR")
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra re-raises instead of printing a trace: tcp reports it in one line
    stderr = sys.stderr
    if not multirun:
        sys.stderr = _HydraJobLineFilter(stderr)
    try:
        return _app()
    except (HydraException, OmegaConfBaseException) as e:
        raise ConfigError(one_line(e, [*schema.GROUP_NODES.values(), *(r.spec.config for r in stages)])) from None
    finally:
        sys.stderr = stderr
        if old is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = old


# what `tcp prepare` adds to the user's command line: its options' node, and its own output folders (a job
# writes prepare.json and Hydra's .hydra/ there, beside no experiment's) where the user does not choose them ...
PREPARE_DEFAULTS = ("hydra.run.dir=outputs/prepare/${now:%Y-%m-%d_%H-%M-%S}",
                    "hydra.sweep.dir=outputs/prepare/multirun/${now:%Y-%m-%d_%H-%M-%S}")
# ... and always: no MLflow run (no model, no metric; no sweep parent either)
PREPARE_ALWAYS = ("+prepare=default", "tracking.enabled=false")


def _override_key(arg: str) -> str:
    """The key of a Hydra override (``+data.sim.seed=3`` -> ``data.sim.seed``; ``hydra/launcher=joblib`` ->
    ``hydra/launcher``)."""
    return arg.lstrip("+~").split("=", 1)[0]


def split_hydra_argv(argv) -> tuple[list[str], list[str]]:
    """Hydra's command line as (its flags with their values, in order; the overrides, in order), as Hydra's
    own parser reads it (flags and overrides may be mixed): the two can then be given flags first, which
    Hydra's parser always accepts (it refuses overrides, a flag, then more overrides)."""
    from hydra._internal.utils import get_args_parser  # the parser hydra.main itself uses

    overrides = list(get_args_parser().parse_intermixed_args(list(argv)).overrides)
    flags, pending = [], list(overrides)
    for a in argv:
        if pending and a == pending[0]:
            pending.pop(0)
        else:
            flags.append(a)
    return flags, overrides


def prepare_overrides(argv) -> list[str]:
    """The Hydra command line of ``tcp prepare argv``: its flags (``--jobs`` expanded, :func:`expand_jobs`),
    its overrides, then :data:`PREPARE_DEFAULTS` of the keys they do not set, then :data:`PREPARE_ALWAYS`."""
    flags, overrides = split_hydra_argv(expand_jobs(argv))
    keys = {_override_key(a) for a in overrides}
    return [*flags, *overrides, *(a for a in PREPARE_DEFAULTS if _override_key(a) not in keys), *PREPARE_ALWAYS]


def prepare(argv):
    """``tcp prepare``: the Hydra app of :func:`tcp.experiment.prepare`, composed as ``tcp train``'s (the same
    ``data=...``, stage options and feature-cache key), with ``--jobs N`` (:func:`expand_jobs`)."""

    def _prepare(cfg):
        # deferred: the stages and the data pipeline, for `tcp prepare` only
        from tcp.experiment import prepare as prepare_task
        from tcp.parallel import size_threads_to_allocation

        size_threads_to_allocation()  # a scheduler's job (SLURM, submitit_local): threads = its allocated CPUs
        return prepare_task(cfg)

    return hydra_command("tcp prepare", _prepare, prepare_overrides(argv))


def expand_jobs(argv) -> list[str]:
    """``tcp prepare``'s ``--jobs N`` (or ``--jobs=N``) as Hydra's command line: a multirun of N jobs, job i
    filling the cache for share i of N (``-m prepare.shards=N prepare.shard=range(N)``), launched by joblib
    with N workers (``hydra/launcher=joblib hydra.launcher.n_jobs=N``) unless ``argv`` names a launcher
    (``hydra/launcher=submitit_slurm``: its own settings apply). Without ``--jobs``, ``argv`` unchanged.

    Raises
    ------
    ConfigError
        ``--jobs`` without an integer >= 1, or beside ``prepare.shard`` / ``prepare.shards`` (it sets them).
    """
    rest, jobs = [], None
    args = list(argv)
    while args:
        a = args.pop(0)
        if a == "--jobs" or a.startswith("--jobs="):
            value = a.split("=", 1)[1] if "=" in a else (args.pop(0) if args else "")
            if not (value.isascii() and value.isdigit() and int(value) >= 1):
                raise ConfigError(f"--jobs={value!r}: expected an integer >= 1 (the number of parallel jobs)")
            jobs = int(value)
        else:
            rest.append(a)
    if jobs is None:
        return rest
    clash = [a for a in rest if _override_key(a) in ("prepare.shard", "prepare.shards")]
    if clash:
        raise ConfigError(f"--jobs {jobs} sets prepare.shard and prepare.shards: give either --jobs or {clash[0]!r}")
    added = [f"prepare.shards={jobs}", f"prepare.shard=range({jobs})"]
    launcher = [a.split("=", 1)[1] for a in rest if _override_key(a) == "hydra/launcher" and "=" in a]
    if not launcher:
        added.append("hydra/launcher=joblib")
    if (launcher or ["joblib"])[-1] == "joblib" and not any(a.startswith("hydra.launcher.n_jobs=") for a in rest):
        added.append(f"hydra.launcher.n_jobs={jobs}")
    return ["-m", *(a for a in rest if a not in ("-m", "--multirun")), *added]


def simulate(argv):
    # deferred: the simulator, OpenCV and the bag writer, for `tcp simulate` only
    from tcp.sim import simulate_dataset
    from tcp.sim.source import sim_config

    p = argparse.ArgumentParser(prog="tcp simulate", description="Write simulated robot run logs (run-log folder format).")
    p.add_argument("--out", required=True, type=Path, metavar="DIR",
                   help="output folder, new or empty (see --overwrite); one run-log folder per run is written inside it")
    p.add_argument("--preset", default="small", choices=["small", "default", "speed"],
                   help="simulator preset (default: small; speed: runs at speeds drawn in 0.1-0.5 m/s, changing within each run)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--runs", type=int, default=None, help="number of runs")
    p.add_argument("--frames", type=int, default=None, help="frames per run")
    p.add_argument("--format", default="folder", choices=["folder", "rosbag2", "rosbag1"],
                   help="folder: run-log folders (default); rosbag2: one ROS 2 bag folder per run (+ tcp_extrinsics.yaml); "
                        "rosbag1: one ROS 1 <run>.bag file per run (+ <run>.tcp_extrinsics.yaml)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a folder that is not empty: replace, in DIR, each entry of a name this command "
                        "writes (run_NNN; for rosbag1 run_NNN.bag and run_NNN.tcp_extrinsics.yaml) that tcp simulate "
                        "wrote before (a run-log folder whose run.yaml has a 'simulator' section, or a bag with a tcp "
                        "side file), files added inside it included, each only once its new run is complete; "
                        "anything else in DIR is kept, and any other entry of such a name is an error. A leftover "
                        "run_NNN.partial is removed only if it carries tcp's marker file")
    p.add_argument("--texture", action="append", default=[], metavar="TYPE=FILE",
                   help="take terrain type TYPE's look from a PNG or JPEG photo (repeatable; the look's tint and "
                        "contrast, the sun, the roughness and the artifacts apply; sim.terrain_texture_files)")
    p.add_argument("--texture-scale", action="append", default=[], metavar="TYPE=METRES",
                   help="metres of ground one photo width covers (default: the type's built-in scale; "
                        "sim.terrain_texture_scale_m)")
    p.add_argument("--sheet", type=Path, default=None, metavar="PNG",
                   help="also write a contact sheet of the runs (frames per terrain type, ROIs drawn) to PNG")
    a = p.parse_args(argv)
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
        print(f"wrote {len(paths)} run log(s); train on them with: tcp train data=folder 'data.paths=[{a.out.resolve()}]'")
    else:
        kind = "ROS 2" if a.format == "rosbag2" else "ROS 1"
        print(f"wrote {len(paths)} {kind} bag(s); train on them with: tcp train data=folder 'data.paths=[{a.out.resolve()}]'")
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
    from tcp.data.rosbag import SIDE_FILE

    return [name] if fmt == "rosbag2" else [f"{name}.bag", f"{name}.{SIDE_FILE}"]


def _written_by_tcp(path: Path) -> bool:
    """A simulated run-log folder, a bag with a tcp side file, or such a side file (not a link)."""
    # deferred: the simulator, OpenCV and the bag writer, for `tcp simulate` only
    from tcp.data.rosbag import written_by_tcp_bag
    from tcp.sim.simulate import written_by_simulate

    if path.is_symlink():
        return False
    return written_by_simulate(path) or written_by_tcp_bag(path)


def _simulate_bags(cfg, out: Path, fmt: str, overwrite: bool) -> list[Path]:
    """Simulate into a temporary folder inside ``out``, write each run as a bag there, then move each bag
    into ``out`` (:func:`tcp.io.replace_path`: an entry it replaces goes only once the new one is in)."""
    import tempfile

    # deferred: the simulator, OpenCV and the bag writer, for `tcp simulate` only
    from tcp.data.rosbag import side_file_path, write_rosbag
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
        print(f"tcp simulate: note: {out} also holds {', '.join(others)} (kept; training on the folder reads them too)",
              file=sys.stderr)


def list_plugins(argv):

    print(plugins.format_stage_table(plugins.discover_stages()))
    return 0


def motion_stats(argv):
    # deferred: for `tcp motion-stats` only
    from tcp.data.borealtc import main as motion_stats_main

    return motion_stats_main(argv)


def predict(argv):
    # deferred: torch and GPyTorch, for `tcp predict` only
    from tcp.online.predict import main as predict_main

    return predict_main(argv)


def compare(argv):
    # deferred: MLflow and matplotlib, for `tcp compare` only
    from tcp.reporting.compare import main as compare_main

    return compare_main(argv)


HYDRA_COMMANDS = ("train", "prepare")  # Hydra apps (hydra_command): their return value is no exit status


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0
    cmd, rest = argv[0], argv[1:]
    commands = {"train": train, "prepare": prepare, "simulate": simulate, "plugins": list_plugins,
                "motion-stats": motion_stats, "predict": predict, "compare": compare}
    if cmd not in commands:
        print(f"tcp: unknown command {cmd!r}; commands: {', '.join(commands)}\n", file=sys.stderr)
        print(USAGE, file=sys.stderr)
        return 2

    try:
        result = commands[cmd](rest)
    except TcpError as e:
        if cmd in HYDRA_COMMANDS and full_error():
            raise
        hydra_app = cmd in HYDRA_COMMANDS
        message = " ".join(line.strip() for line in str(e).splitlines() if line.strip()) if hydra_app else e
        print(f"tcp {cmd}: error: {message}", file=sys.stderr)
        return 1
    return 0 if cmd in HYDRA_COMMANDS or result is None else result


if __name__ == "__main__":
    sys.exit(main())
