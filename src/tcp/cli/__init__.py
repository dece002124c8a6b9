"""The ``tcp`` command, one module per verb: train and prepare (the Hydra apps), simulate, plugins, predict,
compare, motion-stats, serve, ros, watch. Thin: the work lives in the packages below."""

from __future__ import annotations

import sys

from tcp.cli.compare import compare
from tcp.cli.hydra_app import conf_dir, full_error
from tcp.cli.motion_stats import motion_stats
from tcp.cli.plugins import list_plugins
from tcp.cli.predict import predict
from tcp.cli.prepare import prepare
from tcp.cli.ros import ros
from tcp.cli.serve import serve
from tcp.cli.simulate import simulate
from tcp.cli.sweep import sweep
from tcp.cli.train import train
from tcp.cli.watch import watch
from tcp.core.errors import TcpError

__all__ = ["USAGE", "conf_dir", "main"]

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
  serve --model URI      a logged model over HTTP as `mlflow models serve` serves it, bodies above
                         --max-body-bytes (default 20 MiB) answered 413 before they are read
  ros --model M [ROS args]
                         the ROS 1 node (Debian's ROS): camera + odometry topics in, the rolling costmap, the
                         per-frame costs, an overlay and /diagnostics out; --sim-time for rosbag play --clock
  compare RUN|EXPERIMENT thesis Tables 4.1/4.3 and Fig. 4.4 across a sweep's child runs (MLflow)
  sweep status|collect|cancel DIR
                         a SLURM or submitit_local sweep after its submitter has gone: its jobs' states
                         beside their runs, the runs of ended jobs mended, the jobs left cancelled
  watch --model M IN     replay a run log or bag through the streaming engine: a live Foxglove view (--port P)
                         and/or a ROS 2 MCAP recording of its outputs (--record DIR); no ROS needed
  motion-stats [ROOT]    motion features per 0.25 m of travel of BorealTC-style IMU + wheel-speed CSV logs
"""


def os_error_line(e: OSError) -> str:
    """One line for an ``OSError``: the path and the cause in the system's words (``/x: Permission denied``)."""
    cause = e.strerror or str(e)
    paths = [str(p) for p in (e.filename, e.filename2) if p is not None]
    return f"{' -> '.join(paths)}: {cause}" if paths else cause


HYDRA_COMMANDS = ("train", "prepare")  # Hydra apps (hydra_command): their return value is no exit status


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0
    cmd, rest = argv[0], argv[1:]
    commands = {
        "train": train,
        "prepare": prepare,
        "simulate": simulate,
        "plugins": list_plugins,
        "motion-stats": motion_stats,
        "predict": predict,
        "serve": serve,
        "ros": ros,
        "compare": compare,
        "sweep": sweep,
        "watch": watch,
    }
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
    except OSError as e:  # a full disk, a read-only or forbidden folder that no tcp write turned into a WriteError
        if cmd in HYDRA_COMMANDS and full_error():
            raise
        print(f"tcp {cmd}: error: {os_error_line(e)}", file=sys.stderr)
        return 1
    return 0 if cmd in HYDRA_COMMANDS or result is None else result


if __name__ == "__main__":
    sys.exit(main())
