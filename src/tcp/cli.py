"""The ``tcp`` command: train (the Hydra app), simulate, plugins. Thin: the work lives in the modules."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

USAGE = """usage: tcp <command> [args]

commands:
  train [overrides...]   run an experiment (Hydra): tcp train tnud.cd_gate=0.45 regressor/kernel=matern52
                         a sweep: tcp train -m tnud.cd_gate=0.35,0.4,0.45,0.5
  simulate --out DIR     write simulated robot run logs (the format `data=folder` reads)
  plugins                list every registered stage by kind and name, and who provides it
  predict --model M IN   costs for new images, a folder, or a run log (CSV/JSON, overlays, costmap)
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


def train(argv):
    import hydra

    from tcp import plugins

    plugins.register_stages(conf_dir())

    @hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="train")
    def _train(cfg):
        from tcp.experiment import run

        return run(cfg)

    sys.argv = ["tcp train"] + list(argv)
    return _train()


def simulate(argv):
    import dataclasses

    from tcp.data.sources import sim_config
    from tcp.sim import simulate_dataset

    p = argparse.ArgumentParser(prog="tcp simulate", description="Write simulated robot run logs (run-log folder format).")
    p.add_argument("--out", required=True, type=Path, help="output folder; one run-log folder per run is written inside it")
    p.add_argument("--preset", default="small", choices=["small", "default"], help="simulator preset (default: small)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--runs", type=int, default=None, help="number of runs")
    p.add_argument("--frames", type=int, default=None, help="frames per run")
    p.add_argument("--format", default="folder", choices=["folder", "rosbag2", "rosbag1"],
                   help="folder: run-log folders (default); rosbag2: one ROS 2 bag folder per run (+ tcp_extrinsics.yaml); "
                        "rosbag1: one ROS 1 <run>.bag file per run (+ <run>.tcp_extrinsics.yaml)")
    a = p.parse_args(argv)
    overrides = {k: v for k, v in (("seed", a.seed), ("n_runs", a.runs), ("frames_per_run", a.frames)) if v is not None}
    cfg = sim_config({"preset": a.preset, "sim": overrides})
    if a.format == "folder":
        paths = simulate_dataset(cfg, a.out, progress=True)
    else:
        import shutil
        import tempfile

        from tcp.data.rosbag import write_rosbag
        from tcp.data.runlog import read_runlog

        a.out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=a.out) as tmp:
            folders = simulate_dataset(cfg, tmp, progress=True)
            paths = [write_rosbag(read_runlog(f), a.out / f.name, format=a.format, overwrite=True) for f in folders]
            for f in folders:
                shutil.rmtree(f)
    for path in paths:
        print(path)
    if a.format == "folder":
        print(f"wrote {len(paths)} run log(s); train on them with: tcp train data=folder 'data.paths=[{a.out.resolve()}]'")
    else:
        kind = "ROS 2" if a.format == "rosbag2" else "ROS 1"
        print(f"wrote {len(paths)} {kind} bag(s); train on them with: tcp train data=folder 'data.paths=[{a.out.resolve()}]'")
    return 0


def list_plugins(argv):
    from tcp import plugins

    print(plugins.format_stage_table(plugins.discover_stages()))
    return 0


def motion_stats(argv):
    from tcp.data.borealtc import main as motion_stats_main

    return motion_stats_main(argv)


def predict(argv):
    from tcp.predict import main as predict_main

    return predict_main(argv)


def compare(argv):
    from tcp.compare import main as compare_main

    return compare_main(argv)


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0
    cmd, rest = argv[0], argv[1:]
    commands = {"train": train, "simulate": simulate, "plugins": list_plugins, "motion-stats": motion_stats, "predict": predict, "compare": compare}
    if cmd not in commands:
        print(f"tcp: unknown command {cmd!r}; commands: {', '.join(commands)}\n", file=sys.stderr)
        print(USAGE, file=sys.stderr)
        return 2
    from tcp.errors import TcpError

    try:
        result = commands[cmd](rest)
    except TcpError as e:
        print(f"tcp {cmd}: error: {e}", file=sys.stderr)
        return 1
    return 0 if cmd == "train" or result is None else result


if __name__ == "__main__":
    sys.exit(main())
