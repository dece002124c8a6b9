"""The simulator's terrain and dynamics phases, one core, this tree against a baseline commit (issue 28).

    .venv/bin/python benchmarks/bench_terrain.py [--baseline de4f133] [--frames 30] [--repeats 3] [--cpu 0]

The baseline's ``src/tcp/sim/terrain.py`` and ``dynamics.py`` (``git show <commit>:...``) are loaded as modules
beside this tree's, and each phase of one run of the default world (``SimConfig()`` with ``--frames`` frames,
run 0) is timed with both, interleaved repeat by repeat (a burst of load on a shared machine hits both alike):

* world and wheel profiles: ``TerrainWorld`` and ``wheel_profile`` of both wheel tracks, as ``run_motion`` calls it;
* body dynamics: ``simulate_body`` on those profiles' wheel heights;
* accelerometer: the two draws of ``drive_run`` (after ``scipy.signal`` is imported: its import, which the
  baseline's first draw pays, is timed on its own in a fresh interpreter);
* tile build: each tile the run's frames see (``maps_for``), built in order after the wheel profiles, as in
  ``simulate_run`` (the median per tile, and the sum per frame);
* type weights: ``type_weights`` on the 640 x 360 float32 ground points of the thesis camera at each frame
  (the renderer's call, at its low resolution).

Each phase's outputs are checked bit for bit between the two (``np.array_equal``): the table is of the same
work. The table gives the wall-clock median and the median of the thread's CPU time (``time.thread_time``,
steadier on a shared machine) and their ratio. The script re-executes itself under ``taskset -c <cpu>``
(``--no-pin``) with one thread for numpy and OpenCV. The load average is printed before and after.
"""

from __future__ import annotations

import os
import sys

from common import pin_to_one_core  # noqa: E402  (standard library only: before numpy)

pin_to_one_core(__file__)

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import hashlib  # noqa: E402
import importlib.util  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

cv2.setNumThreads(1)

from common import cpu_name  # noqa: E402

from tcp.robot.camera import thesis_calibration  # noqa: E402
from tcp.robot.geometry import RobotGeometry  # noqa: E402
from tcp.sim import dynamics, terrain  # noqa: E402
from tcp.sim.config import SimConfig  # noqa: E402
from tcp.sim.dynamics import BodyParams, rolling_envelope  # noqa: E402
from tcp.sim.simulate import drive_profile, wheel_layout  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def load_baseline(commit: str, tmp: Path):
    """The baseline commit's terrain and dynamics modules (loaded from ``git show``, under their own names)."""
    mods = []
    for name in ("terrain", "dynamics"):
        src = subprocess.run(
            ["git", "-C", str(REPO), "show", f"{commit}:src/tcp/sim/{name}.py"], capture_output=True, text=True
        )
        if src.returncode != 0:
            raise SystemExit(f"git show {commit}:src/tcp/sim/{name}.py failed: {src.stderr.strip()}")
        path = tmp / f"baseline_{name}.py"
        path.write_text(src.stdout)
        spec = importlib.util.spec_from_file_location(f"baseline_{name}", path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mod  # dataclasses look their module up there
        spec.loader.exec_module(mod)
        mods.append(mod)
    return mods


def ground_points(z: float, n: int = 3):
    """Float32 ground hit points (X, Z) of the thesis camera's rays at 1/n resolution, the robot at z on flat
    ground (rays that do not come down get the camera's own point, as the renderer's sky)."""
    cal = thesis_calibration()
    w, h = -(-cal.width // n), -(-cal.height // n)
    U, V = np.meshgrid((np.arange(w) + 0.5) * n - 0.5, (np.arange(h) + 0.5) * n - 0.5)
    rays = np.stack([U, V, np.ones_like(U)], -1) @ np.linalg.inv(cal.K).T @ cal.R.T
    C = cal.C + np.array([0.0, 0.0, z])
    dy = rays[..., 1]
    s = np.where(dy > 1e-6, -C[1] / np.where(dy > 1e-6, dy, 1.0), 0.0)
    return (C[0] + s * rays[..., 0]).astype(np.float32), (C[2] + s * rays[..., 2]).astype(np.float32)


class Timer:
    """Wall and CPU seconds per (module pair, phase), summed over each repeat's calls."""

    def __init__(self):
        self.repeat = 0
        self.wall: dict = {}
        self.cpu: dict = {}

    def __call__(self, label, f, *args):
        w0, c0 = time.perf_counter(), time.thread_time()
        out = f(*args)
        for acc, dt in ((self.wall, time.perf_counter() - w0), (self.cpu, time.thread_time() - c0)):
            per_repeat = acc.setdefault(label, {})
            per_repeat[self.repeat] = per_repeat.get(self.repeat, 0.0) + dt
        return out

    def median(self, which: str, label) -> float:
        """Median over the repeats of a phase's summed seconds (``which``: "wall" or "cpu")."""
        return statistics.median(getattr(self, which)[label].values())


def digest(*arrays) -> str:
    """SHA-256 of arrays' dtypes, shapes and bytes: what the two module pairs' outputs are compared by (kept
    instead of the arrays, so a long run does not hold every tile twice)."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def frame_tiles(cfg: SimConfig, T: float):
    """The tiles the run's frames see (``maps_for``'s ranges), in the order the renderer first asks for them."""
    z = cfg.first_frame_z + cfg.frame_spacing * np.arange(cfg.frames_per_run)
    seen: list = []
    for zi in z:
        t0, t1 = int(np.floor((zi + cfg.view_near - 0.1) / T)), int(np.floor((zi + cfg.view_far) / T))
        seen += [t for t in range(t0, t1 + 1) if t not in seen]
    return seen, z


def drive(cfg, profile, z_end: float):
    """``run_motion``'s physics grid of a constant-speed run to travel z_end: times, speed, travel (N,)."""
    t_end = float(dynamics.time_at_travel(z_end, cfg.rest_duration, cfg.accel_duration, profile.base_speed))
    m = int(round(cfg.physics_rate / cfg.imu_rate))
    t = (1.0 / cfg.physics_rate) * np.arange(int(np.ceil(t_end * cfg.imu_rate)) * m)
    v = dynamics.speed_profile(t, cfg.rest_duration, cfg.accel_duration, profile.base_speed)
    return t, v, dynamics.travel(t, cfg.rest_duration, cfg.accel_duration, profile.base_speed)


def run_phases(cfg, ter, dyn, who: str, timer: Timer) -> dict:
    """Every phase once with the terrain and dynamics modules ``ter``, ``dyn``; their outputs."""
    robot = RobotGeometry()
    profile = drive_profile(cfg, 0)
    z_last = cfg.first_frame_z + cfg.frame_spacing * (cfg.frames_per_run - 1) + cfg.end_margin
    t, v, z = drive(cfg, profile, z_last)
    wxz = wheel_layout(robot)
    r, half = robot.wheel_radius, 0.5 * robot.wheel_width
    zmin, zmax = -0.5 * robot.wheelbase - r - 0.05, z[-1] + 0.5 * robot.wheelbase + r + 0.05

    def wheels():
        world = ter.TerrainWorld(cfg, 0, -1.0, z_last + cfg.view_far + 1.0)
        return world, [world.wheel_profile(xc - half, xc + half, zmin, zmax, dz=0.001) for xc in wxz[:2, 0]]

    world, profs = timer((who, "world and wheel profiles (2 tracks)"), wheels)
    out: dict = {"profiles": digest(*(p for zp_prof in profs for p in zp_prof))}
    E, ED = np.empty((4, t.size)), np.empty((4, t.size))
    for side, (zp, prof) in enumerate(profs):
        env = rolling_envelope(prof, 0.001, r) - r
        slope = np.gradient(env, 0.001)
        for w in (side, side + 2):
            E[w] = np.interp(z + wxz[w, 1], zp, env)
            ED[w] = np.interp(z + wxz[w, 1], zp, slope) * v
    params = BodyParams(
        cfg.body_mass, cfg.body_pitch_inertia, cfg.body_roll_inertia, cfg.tyre_stiffness, cfg.tyre_damping
    )
    motion = timer((who, "simulate_body"), dyn.simulate_body, t, E, ED, wxz, params)
    out["motion"] = digest(motion.heave, motion.pitch, motion.roll, motion.heave_acc)

    def imu():
        rngs = [np.random.default_rng([cfg.seed, 0, stream]) for stream in (11, 12)]
        return [dyn.accelerometer(motion, cfg.imu_rate, g, 0.03, 0.01, 8.0, v / cfg.speed, 0.02)[1] for g in rngs]

    out["imu"] = digest(*timer((who, "accelerometer (2 draws)"), imu))
    tiles, z_frames = frame_tiles(cfg, world.T)
    out["tiles"] = []
    for k in tiles:
        m = timer((who, "tile builds"), world.tile, k)
        out["tiles"].append(digest(m.height, *m.channels))
    out["weights"] = []
    for zf in z_frames:
        X, Z = ground_points(float(zf))
        w = timer((who, "type_weights (640 x 360, each frame)"), world.type_weights, X, Z)
        out["weights"].append(digest(np.array(list(w)), *w.values()))
    out["n_tiles"] = len(tiles)
    return out


def one_repeat(cfg, mods, timer: Timer) -> int:
    """Every phase once with each module pair; checks that the two give the same outputs. Returns the tiles."""
    a, b = (run_phases(cfg, ter, dyn, who, timer) for who, (ter, dyn) in mods.items())
    for key in ("profiles", "motion", "imu", "tiles", "weights"):
        if a[key] != b[key]:
            raise SystemExit(f"{key}: the baseline and this tree differ")
    return a["n_tiles"]


def scipy_signal_import() -> float:
    """Seconds to import scipy.signal in a fresh interpreter (numpy and scipy.sparse already imported)."""
    code = (
        "import numpy, scipy.sparse, time; t = time.perf_counter(); import scipy.signal; print(time.perf_counter() - t)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


def fmt(s: float) -> str:
    return f"{s * 1e3:9.1f} ms" if s < 10 else f"{s:9.2f} s "


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default="de4f133", help="commit whose terrain.py and dynamics.py are the baseline")
    ap.add_argument("--frames", type=int, default=30, help="frames of the run (default world, run 0)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cpu", default="0", help="core to pin to with taskset (default 0)")
    ap.add_argument("--no-pin", action="store_true", help="do not re-execute under taskset")
    args = ap.parse_args(argv)
    if args.frames < 1 or args.repeats < 1:
        ap.error("--frames and --repeats must be >= 1")
    cfg = dataclasses.replace(SimConfig(), frames_per_run=args.frames, n_runs=1).validate()
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores; pinned to {sorted(os.sched_getaffinity(0))}")
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory(prefix="bench_terrain_") as tmp:
        base_terrain, base_dynamics = load_baseline(args.baseline, Path(tmp))
        mods = {"baseline": (base_terrain, base_dynamics), "this tree": (terrain, dynamics)}
        import scipy.signal  # noqa: F401  (the baseline's accelerometer imports it: paid once, here)

        timer = Timer()
        one_repeat(dataclasses.replace(cfg, frames_per_run=min(args.frames, 3)), mods, timer)  # warm-up
        timer = Timer()
        for timer.repeat in range(args.repeats):
            n_tiles = one_repeat(cfg, mods, timer)
    imp = statistics.median(scipy_signal_import() for _ in range(3))
    labels = list(dict.fromkeys(label for _, label in timer.wall))
    print(
        f"\nOne run of the default world, {args.frames} frames ({n_tiles} tiles), one core, median of {args.repeats} "
        f"repeats (each phase's calls summed per run); baseline {args.baseline}; outputs bit-identical"
    )
    head = ("phase", "baseline", "this tree", "ratio", "CPU base", "CPU tree", "ratio", "tree/frame")
    print("  " + f"{head[0]:38s}" + "".join(f"{h:>12s}" for h in head[1:]))
    for label in labels:
        wb, wt = (timer.median("wall", (w, label)) for w in mods)
        cb, ct = (timer.median("cpu", (w, label)) for w in mods)
        row = f"{fmt(wb)}{fmt(wt)}{wb / wt:11.1f}x{fmt(cb)}{fmt(ct)}{cb / ct:11.1f}x{fmt(ct / args.frames)}"
        print(f"  {label:38s}{row}")
    print(f"  {'import scipy.signal (baseline only)':38s}{fmt(imp)}{fmt(0.0)}")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
