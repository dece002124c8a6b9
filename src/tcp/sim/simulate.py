"""Simulate robot runs and write them as ordinary run logs (SPEC §9), plus their ground truth.

A run: the robot stands still for ``rest_duration`` (the at-rest IMU statistics), ramps up to its base
speed and drives straight along +z. Frame i is taken when the true origin reaches
``first_frame_z + i * frame_spacing``. Everything is a deterministic function of the config and the
run index.

Speed (:func:`drive_profile`): the base speed is ``speed``, or with ``speed_range = [lo, hi]`` drawn
uniformly in it per run; with ``speed_variation = a > 0`` it changes smoothly within the run
(:class:`tcp.sim.dynamics.SpeedProfile`). A constant speed keeps the closed forms of the travel and its
inverse (the output of a constant-speed config is what it was before speed could vary); a varying one is
integrated on the physics grid (1 kHz, trapezoidal) and inverted by interpolation on it. The drive
vibration's std is ``drive_vibration_g * v(t) / speed``: ``speed`` is its reference speed.

Random streams: each is seeded by (seed, run index, stream id), so adding a stream never moves another.
``_P_IMU`` draws the run's accelerometer bias, then the logged IMU's drive vibration and white noise;
``_P_ODOM`` the wheel encoders; ``_P_IMU_REPEAT`` the vibration and noise of a second accelerometer draw of
the same motion, with the same bias and clip (``truth/imu_repeat.csv``: the noise floor of the target);
``_P_SPEED`` the run's base speed in ``speed_range``, then the phases of its speed change (drawn whatever
the config, so neither knob moves the other's draw).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tcp.core.cachekey import file_digest
from tcp.data.runlog import RunLogWriter, clear_stale_partial, runlog_meta
from tcp.core.errors import InputError
from tcp.core.io import write_csv
from tcp.core.parallel import pool_context, worker_allowance
from tcp.robot.camera import thesis_calibration
from tcp.robot.geometry import RobotGeometry
from tcp.sim.config import SIM_VERSION, SimConfig
from tcp.sim.dynamics import (
    SPEED_CHANGE_WAVELENGTHS,
    BodyMotion,
    BodyParams,
    SpeedProfile,
    accelerometer,
    rolling_envelope,
    simulate_body,
    speed_profile,
    time_at_travel,
    time_at_travel_on_grid,
    travel,
    travel_on_grid,
    wheel_odometry,
)
from tcp.sim.render import Renderer
from tcp.sim.terrain import TerrainWorld

_P_IMU, _P_ODOM, _P_IMU_REPEAT, _P_SPEED = 11, 12, 13, 14


def wheel_layout(robot: RobotGeometry) -> np.ndarray:
    """(4, 2) wheel centre positions (x, z) in the body frame: front-left, front-right, rear-left, rear-right."""
    xw = robot.track_inner_half + 0.5 * robot.wheel_width
    zw = 0.5 * robot.wheelbase
    return np.array([[-xw, zw], [xw, zw], [-xw, -zw], [xw, -zw]])


def drive_profile(cfg: SimConfig, run_index: int) -> SpeedProfile:
    """The speed of run ``run_index``: base speed ``cfg.speed``, or uniform in ``cfg.speed_range`` (stream
    ``_P_SPEED``, then the change's phases uniform in [0, 2 pi)), changed by ``cfg.speed_variation``."""
    rng = np.random.default_rng([int(cfg.seed), int(run_index), _P_SPEED])
    u = rng.uniform()
    phases = tuple(float(p) for p in 2 * np.pi * rng.uniform(size=len(SPEED_CHANGE_WAVELENGTHS)))
    base = cfg.speed
    if cfg.speed_range:
        lo, hi = (float(x) for x in cfg.speed_range)
        base = lo + (hi - lo) * u
    return SpeedProfile(
        cfg.rest_duration,
        cfg.accel_duration,
        float(base),
        float(cfg.speed_variation),
        float(cfg.speed_change_length_m),
        phases,
    )


def travel_at(profile: SpeedProfile, times, t_grid, z_grid) -> np.ndarray:
    """The true travel (m) at ``times`` (s): the closed form for a constant speed, else interpolated on the
    physics grid (``t_grid``, ``z_grid`` from :func:`run_motion`)."""
    if profile.constant:
        return travel(times, profile.rest_duration, profile.accel_duration, profile.base_speed)
    return np.interp(times, t_grid, z_grid)


def run_motion(cfg: SimConfig, world: TerrainWorld, robot: RobotGeometry, profile: SpeedProfile | None = None):
    """Drive the run: returns (t_phys, z_true(t), v(t), BodyMotion, frame z, frame t).

    ``profile``: the run's speed (default: :func:`drive_profile` of ``world.run_index``). A constant one
    uses the closed forms :func:`travel` / :func:`time_at_travel`; a varying one integrates v(t) on the
    physics grid and inverts the travel by interpolation on it."""
    profile = drive_profile(cfg, world.run_index) if profile is None else profile
    z_frames = cfg.first_frame_z + cfg.frame_spacing * np.arange(cfg.frames_per_run)
    z_end = z_frames[-1] + cfg.end_margin
    dt = 1.0 / cfg.physics_rate
    m = int(round(cfg.physics_rate / cfg.imu_rate))
    if profile.constant:
        t_end = float(time_at_travel(z_end, cfg.rest_duration, cfg.accel_duration, profile.base_speed))
        n = int(np.ceil(t_end * cfg.imu_rate)) * m
        t = dt * np.arange(n)
        v = speed_profile(t, cfg.rest_duration, cfg.accel_duration, profile.base_speed)
        z = travel(t, cfg.rest_duration, cfg.accel_duration, profile.base_speed)
    else:
        # a grid long enough at the slowest cruise speed, then cut where the constant path would cut it
        t_bound = cfg.rest_duration + cfg.accel_duration + z_end / profile.min_cruise_speed() + 1.0
        t_all = dt * np.arange(int(np.ceil(t_bound * cfg.imu_rate)) * m)
        v_all = profile.speed(t_all)
        z_all = travel_on_grid(t_all, v_all)
        t_end = float(time_at_travel_on_grid(z_end, t_all, z_all))
        n = int(np.ceil(t_end * cfg.imu_rate)) * m
        t, v, z = t_all[:n], v_all[:n], z_all[:n]
    wxz = wheel_layout(robot)
    r = robot.wheel_radius
    dzp = 0.001
    zmin = -0.5 * robot.wheelbase - r - 0.05
    zmax = z[-1] + 0.5 * robot.wheelbase + r + 0.05
    E, ED = np.empty((4, n)), np.empty((4, n))
    half = 0.5 * robot.wheel_width
    for side, xc in ((0, wxz[0, 0]), (1, wxz[1, 0])):
        zp, prof = world.wheel_profile(xc - half, xc + half, zmin, zmax, dz=dzp)
        env = rolling_envelope(prof, dzp, r) - r
        slope = np.gradient(env, dzp)
        for w in (side, side + 2):
            zw = z + wxz[w, 1]
            E[w] = np.interp(zw, zp, env)
            ED[w] = np.interp(zw, zp, slope) * v
    params = BodyParams(
        cfg.body_mass, cfg.body_pitch_inertia, cfg.body_roll_inertia, cfg.tyre_stiffness, cfg.tyre_damping
    )
    motion = simulate_body(t, E, ED, wxz, params)
    if profile.constant:
        t_frames = time_at_travel(z_frames, cfg.rest_duration, cfg.accel_duration, profile.base_speed)
    else:
        t_frames = time_at_travel_on_grid(z_frames, t, z)
    return t, z, v, motion, z_frames, t_frames


def run_name(run_index: int) -> str:
    """The folder name of simulated run ``run_index``: ``run_000``, ``run_001``, ..."""
    return f"run_{int(run_index):03d}"


def written_by_simulate(path) -> bool:
    """Whether ``path`` is a run-log folder the simulator wrote (its run.yaml has a ``simulator`` section)."""
    meta = runlog_meta(path)
    return meta is not None and isinstance(meta.get("simulator"), dict)


def check_destination(out_root, names, overwrite: bool, replaceable=written_by_simulate) -> None:
    """Refuse to simulate into ``out_root`` unless it is new or empty, or ``overwrite``; then every entry named
    in ``names`` that exists must pass ``replaceable``. Raises InputError naming the folder or entry."""
    out_root = Path(out_root)
    if out_root.exists() and not out_root.is_dir():
        raise InputError(out_root, "is not a folder; --out must name a new or empty folder")
    entries = sorted(p.name for p in out_root.iterdir()) if out_root.is_dir() else []
    if entries and not overwrite:
        shown = ", ".join(entries[:5]) + (f" and {len(entries) - 5} more" if len(entries) > 5 else "")
        raise InputError(
            out_root,
            f"is not empty (it holds {shown}); tcp simulate writes into a new or empty folder; "
            "--overwrite replaces the runs it wrote there before",
        )
    for name in names:
        p = out_root / name
        if (p.exists() or p.is_symlink()) and not replaceable(p):
            raise InputError(
                p,
                "exists and is not what tcp simulate writes (a run-log folder whose run.yaml has a "
                "'simulator' section, or a bag with a tcp side file); --overwrite replaces only those: "
                "move it away or choose another --out",
            )


@dataclass
class DrivenRun:
    """Everything of a simulated run but its images (:func:`drive_run`): the world, the speed, the body's
    motion on the physics grid, the frames' true positions and times, both accelerometer draws and the wheels."""

    world: TerrainWorld
    profile: SpeedProfile
    t: np.ndarray  # (N,) physics times (s)
    z: np.ndarray  # (N,) true travel (m)
    v: np.ndarray  # (N,) true speed (m/s)
    motion: BodyMotion
    z_frames: np.ndarray  # (F,) true travel at the frames (m)
    t_frames: np.ndarray  # (F,) frame times (s)
    z_last: float  # m: the last frame's travel plus end_margin
    t_imu: np.ndarray  # (M,) IMU sample times (s)
    az: np.ndarray  # (M,) the logged accelerometer (g)
    az_repeat: np.ndarray  # (M,) its second draw (g)
    t_odo: np.ndarray  # (K,) wheel encoder times (s)
    wheel_l: np.ndarray  # (K,) left and right wheel angular speeds (rad/s)
    wheel_r: np.ndarray


def drive_run(cfg: SimConfig, run_index: int, robot: RobotGeometry | None = None) -> DrivenRun:
    """Drive run ``run_index`` of ``cfg`` without rendering it: what :func:`simulate_run` logs beside the
    images (the same draws: it calls this), for studies of the motion alone (``benchmarks/bench_speed.py``)."""
    robot = robot or RobotGeometry()
    z_last = cfg.first_frame_z + cfg.frame_spacing * (cfg.frames_per_run - 1) + cfg.end_margin
    world = TerrainWorld(cfg, run_index, -1.0, z_last + cfg.view_far + 1.0)
    profile = drive_profile(cfg, run_index)
    t, z, v, motion, z_frames, t_frames = run_motion(cfg, world, robot, profile)
    base = [int(cfg.seed), int(run_index)]
    rng_imu = np.random.default_rng(base + [_P_IMU])
    # the drive vibration's std is drive_vibration_g at the reference speed cfg.speed, proportional to v(t)
    bias = cfg.imu_bias_g + cfg.imu_bias_run_std_g * rng_imu.standard_normal()
    t_imu, az = accelerometer(
        motion,
        cfg.imu_rate,
        rng_imu,
        bias,
        cfg.imu_noise_g,
        cfg.imu_clip_g,
        moving=v / cfg.speed,
        vibration_g=cfg.drive_vibration_g,
    )
    # a second draw of the same reading: same motion, bias and clip; its own vibration and white noise
    rng_rep = np.random.default_rng(base + [_P_IMU_REPEAT])
    _, az_repeat = accelerometer(
        motion,
        cfg.imu_rate,
        rng_rep,
        bias,
        cfg.imu_noise_g,
        cfg.imu_clip_g,
        moving=v / cfg.speed,
        vibration_g=cfg.drive_vibration_g,
    )
    rng_odo = np.random.default_rng(base + [_P_ODOM])
    t_odo = np.arange(0.0, t[-1], 1.0 / cfg.odom_rate)
    v_odo = profile.speed(t_odo)
    wl, wr = wheel_odometry(t_odo, v_odo, robot.wheel_radius, rng_odo, cfg.odom_scale_std, cfg.odom_noise_std)
    return DrivenRun(
        world, profile, t, z, v, motion, z_frames, t_frames, float(z_last), t_imu, az, az_repeat, t_odo, wl, wr
    )


def simulate_run(
    cfg: SimConfig, run_index: int, out_dir, progress=None, robot: RobotGeometry | None = None, overwrite: bool = False
) -> Path:
    """Simulate run ``run_index`` of ``cfg`` into ``out_dir/run_XXX`` (a run-log folder) and return its path.

    ``progress``: optional callable, called with 1 after each frame (e.g. ``tqdm.update``).
    ``robot``: the platform geometry (default: the Pioneer 3-AT class robot of SPEC §1).
    ``overwrite``: replace an existing run log of that name once the new one is complete (else an error)."""
    cfg.validate()
    robot = robot or RobotGeometry()
    cal = thesis_calibration()
    name = run_name(run_index)
    root = Path(out_dir) / name
    d = drive_run(cfg, run_index, robot)
    frames = _frame_truth(cfg, d)
    writer = RunLogWriter(
        root, name, cal, robot, image_format=cfg.image_format, jpeg_quality=cfg.jpeg_quality, overwrite=overwrite
    )
    writer.extra_meta["simulator"] = _simulator_meta(cfg, run_index, d)
    try:
        _render_frames(cfg, cal, d.world, frames, writer, progress)
        writer.set_imu(d.t_imu, d.az, unit="g")
        writer.set_wheels(d.t_odo, d.wheel_l, d.wheel_r)
        _write_truth(writer.truth_dir, cfg, d, frames)
        return writer.close()
    except OSError:  # a full disk, a read-only folder: no unfinished run is left to fill it
        writer.discard()
        raise


def _frame_truth(cfg: SimConfig, d: DrivenRun) -> dict:
    """Each frame's true pose, the columns of ``truth/frames.csv``: its time, the origin's travel, the lateral
    offset (none: the robot drives straight) and the body's heave, pitch and roll at the camera's time."""
    motion = d.motion
    return {
        "frame_id": np.arange(cfg.frames_per_run),
        "t": d.t_frames,
        "z_true": d.z_frames,
        "x_true": np.zeros_like(d.z_frames),
        "heave": np.interp(d.t_frames, motion.t, motion.heave),
        "pitch": np.interp(d.t_frames, motion.t, motion.pitch),
        "roll": np.interp(d.t_frames, motion.t, motion.roll),
    }


def _simulator_meta(cfg: SimConfig, run_index: int, d: DrivenRun) -> dict:
    """The ``simulator`` section of the run's ``run.yaml``: what made the run, and what it drew."""
    meta = {
        "version": SIM_VERSION,
        "run_index": int(run_index),
        "config": cfg.to_dict(),
        "lighting": d.world.lighting,
    }
    if not cfg.constant_speed():  # what the run drew (absent for a constant speed: run.yaml as before)
        meta["speed"] = {"base_speed": d.profile.base_speed, "phases": list(d.profile.phases)}
    if cfg.has_photos():  # what the photos held, beside their paths
        meta["texture_files_sha256"] = [None if f is None else file_digest(f) for f in cfg.terrain_texture_files]
    return meta


def _render_frames(cfg: SimConfig, cal, world: TerrainWorld, frames: dict, writer: RunLogWriter, progress) -> None:
    """Render each frame at its true pose (``frames``, see :func:`_frame_truth`) into ``writer``."""
    x, z, heave, pitch, roll = (frames[k] for k in ("x_true", "z_true", "heave", "pitch", "roll"))
    renderer = Renderer(cfg, cal, world)
    for i in range(cfg.frames_per_run):
        rgb = renderer.render(x[i], z[i], heave[i], pitch[i], roll[i], frame_key=i)
        writer.add_frame(float(frames["t"][i]), rgb, frame_id=i)
        if progress is not None:
            progress(1)


def _write_truth(td: Path, cfg: SimConfig, d: DrivenRun, frames: dict) -> None:
    """Write the run's ground truth into its truth folder ``td``: the artifacts in view, the terrain patches, the
    frames' poses, the trajectory at the IMU times and the repeat IMU trace."""
    a = d.world.artifacts
    keep = a.z < d.z_last + cfg.view_far + 1.0
    a = a.select(keep & (a.z > -1.0))
    write_csv(
        td / "artifacts.csv",
        {
            "id": np.arange(len(a)),
            "kind": a.kind,
            "x": a.x,
            "z": a.z,
            "radius": a.radius,
            "height": a.height,
            "length": a.length,
            "angle": a.angle,
        },
        float_format="%.6f",
    )
    write_csv(td / "terrain.csv", d.world.patches_table(), float_format="%.6f")
    write_csv(td / "frames.csv", frames, float_format="%.9g")
    # the true origin travel and speed at the IMU sample times (closed forms of a constant drive, else the
    # travel integrated on the physics grid and the speed profile itself)
    t_imu = d.t_imu
    write_csv(
        td / "trajectory.csv",
        {"t": t_imu, "z": travel_at(d.profile, t_imu, d.t, d.z), "speed": d.profile.speed(t_imu)},
        float_format="%.9g",
    )
    write_csv(td / "imu_repeat.csv", {"t": t_imu, "az": d.az_repeat}, float_format="%.6f")  # as imu.csv


def _simulate_run_job(cfg, k, out_root, queue, robot, overwrite):
    return simulate_run(cfg, k, out_root, progress=lambda n=1: queue.put(n), robot=robot, overwrite=overwrite)


def simulate_dataset(
    cfg: SimConfig,
    out_root,
    progress: bool = True,
    workers: int | None = None,
    robot: RobotGeometry | None = None,
    overwrite: bool = False,
) -> list[Path]:
    """Simulate ``cfg.n_runs`` runs into ``out_root/run_000``, ``run_001``, ...; returns their paths.

    Runs are independent (each seeded by ``cfg.seed`` and its index), so they are simulated in parallel
    worker processes (``workers``: default one per core, at most one per run); the output does not
    depend on the number of workers.

    ``out_root`` must be new or empty (InputError naming it, before any work) unless ``overwrite``; then
    each ``run_XXX`` of the same name that the simulator wrote before (:func:`written_by_simulate`) is
    replaced, each once its new run is complete, and any other entry of such a name is an error. Nothing
    else in ``out_root`` is touched.
    """
    import queue as queue_mod
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    cfg.validate()
    out_root = Path(out_root)
    names = [run_name(k) for k in range(cfg.n_runs)]
    check_destination(out_root, names, overwrite)
    for name in names:
        clear_stale_partial(out_root / name)  # an interrupted earlier write's; anything else: an error now
    out_root.mkdir(parents=True, exist_ok=True)
    if workers is None:
        workers = worker_allowance()
    workers = max(1, min(int(workers), cfg.n_runs))
    with tqdm(total=cfg.n_runs * cfg.frames_per_run, desc="simulate", unit="frame", disable=not progress) as bar:
        if workers == 1:
            return [
                simulate_run(cfg, k, out_root, progress=bar.update, robot=robot, overwrite=overwrite)
                for k in range(cfg.n_runs)
            ]
        ctx = pool_context()  # spawn, or loky's inside a joblib job (where spawn cannot start)
        with ctx.Manager() as manager, ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as ex:
            q = manager.Queue()
            futures = [ex.submit(_simulate_run_job, cfg, k, out_root, q, robot, overwrite) for k in range(cfg.n_runs)]
            while not all(f.done() for f in futures):
                try:
                    bar.update(q.get(timeout=0.5))
                except queue_mod.Empty:
                    pass
            while not q.empty():
                bar.update(q.get())
            return [f.result() for f in futures]
