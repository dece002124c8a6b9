"""The simulator's speed-ups change no output bit (issue 28): the terrain tiles, the type weights, the wheel
profiles, the body motion and every log file of a run, against SHA-256 digests recorded before them.

``tests/fixtures/sim_identity.json`` holds the digests that this module's :func:`digests` computed at commit
de4f133 (before the terrain and dynamics speed-ups), written by running this file as a script::

    PYTHONPATH=src python tests/test_sim_identity.py --record          # the quick digests
    PYTHONPATH=src python tests/test_sim_identity.py --record --full   # and the default data set's logs

The fixture also names the numpy, OpenCV and SciPy versions and the SIMD level numpy dispatched to when it
was recorded: numpy's transcendental functions (sin, exp, power) and OpenCV's kernels may round differently
on another CPU or version, so there the digests do not apply and the tests skip, naming what differs.

What is digested (each array with its dtype and shape):

* the tile maps (height and the six channels) of tiles -1..6 of runs 0, 1 and 2 of the default world
  (patch boundaries, stones and roots fall in them);
* ``TerrainWorld.type_weights`` on renderer-like float32 hit-point grids (640 x 360) along run 0, and on the
  float64 grid of a tile;
* the wheel profiles of both wheel tracks of a short run;
* ``drive_run``'s arrays (body motion, IMU draws, odometry) and every file of the run folder except the
  images, for a two-frame run of the default config and of the speed-varying preset;
* ``--full`` (the ``slow`` test): the same for the four runs of the default data set (``SimConfig()``,
  325 frames each), rendered as blank frames (the images are not digested, and the logs do not depend on
  them).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "sim_identity.json"
TILES = range(-1, 7)
TILE_RUNS = (0, 1, 2)


def array_digest(*arrays) -> str:
    """SHA-256 of the arrays' dtypes, shapes and bytes (C order)."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def weights_digest(weights: dict) -> str:
    """SHA-256 of a ``type_weights`` result: its type indices in their order and each weight array."""
    keys = np.array(list(weights), np.int64)
    return array_digest(keys, *weights.values())


def environment() -> dict:
    """The versions and the numpy SIMD level the digests depend on."""
    import cv2
    import scipy
    from numpy._core._multiarray_umath import __cpu_features__

    simd = [k for k in ("AVX2", "FMA3", "AVX512F", "AVX512_SKX") if __cpu_features__.get(k)]
    return {"numpy": np.__version__, "opencv": cv2.__version__, "scipy": scipy.__version__, "simd": simd}


def renderer_like_grid(z0: float, seed: int):
    """Float32 hit points (360, 640) like the renderer's: x across +-2.7 m, z from z0 + 0.3 to z0 + 3.6
    (denser near), jittered."""
    rng = np.random.default_rng(seed)
    v = np.linspace(0.0, 1.0, 360)[:, None]
    u = np.linspace(-1.0, 1.0, 640)[None, :]
    Z = z0 + 0.3 + 3.3 * v**2 + 0.002 * rng.standard_normal((360, 640))
    X = 2.7 * u * (0.3 + 0.7 * v) + 0.002 * rng.standard_normal((360, 640))
    return X.astype(np.float32), Z.astype(np.float32)


def world_digests() -> dict:
    from tcp.sim.config import SimConfig
    from tcp.sim.terrain import TerrainWorld

    cfg = SimConfig()
    out = {}
    for k in TILE_RUNS:
        world = TerrainWorld(cfg, k, -1.0, 12.0)
        for t in TILES:
            m = world.tile(t)
            out[f"tile/run{k}/{t}"] = array_digest(np.float64(m.z0), m.height, *m.channels)
    world = TerrainWorld(cfg, 0, -1.0, 12.0)
    for i, z0 in enumerate(np.arange(-0.5, 9.0, 0.5)):
        X, Z = renderer_like_grid(float(z0), i)
        out[f"type_weights/render{i}"] = weights_digest(world.type_weights(X, Z))
    for t in (0, 1, 5):
        zs = t * world.T + world.dx * np.arange(-63, world.nz_tile + 63)
        Xg, Zg = np.meshgrid(world.x_grid, zs)
        out[f"type_weights/tile{t}"] = weights_digest(world.type_weights(Xg, Zg))
    return out


def wheel_digests() -> dict:
    from tcp.robot.geometry import RobotGeometry
    from tcp.sim.config import SimConfig
    from tcp.sim.simulate import wheel_layout
    from tcp.sim.terrain import TerrainWorld

    robot = RobotGeometry()
    wxz = wheel_layout(robot)
    half = 0.5 * robot.wheel_width
    out = {}
    for k in (0, 2):
        world = TerrainWorld(SimConfig(), k, -1.0, 12.0)
        for side in (0, 1):
            xc = wxz[side, 0]
            z, prof = world.wheel_profile(xc - half, xc + half, -0.5, 4.2, dz=0.001)
            out[f"wheel/run{k}/{side}"] = array_digest(z, prof)
    return out


def driven_digest(d) -> str:
    """SHA-256 of what ``drive_run`` drew: the motion, frames, IMU draws and wheel speeds."""
    m = d.motion
    return array_digest(
        d.t, d.z, d.v, m.t, m.heave, m.pitch, m.roll, m.heave_acc, d.z_frames, d.t_frames, np.float64(d.z_last),
        d.t_imu, d.az, d.az_repeat, d.t_odo, d.wheel_l, d.wheel_r,
    )  # fmt: skip


def folder_digests(root: Path, prefix: str) -> dict:
    """SHA-256 of every file under the run folder ``root`` but its images."""
    return {
        f"{prefix}/{p.relative_to(root).as_posix()}": hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.relative_to(root).parts[0] != "images"
    }


def run_digests(cfg, runs, prefix: str, blank_frames: bool = False) -> dict:
    """``drive_run``'s arrays and the run folder's files (images left out) of each run of ``cfg`` in ``runs``.
    ``blank_frames``: render black frames instead of the terrain (the logs never depend on the images)."""
    from unittest import mock

    from tcp.sim import simulate
    from tcp.sim.simulate import drive_run, simulate_run

    class BlankRenderer:
        def __init__(self, cfg, cal, world):
            self.shape = (cal.height, cal.width, 3)

        def render(self, *args, **kwargs):
            return np.zeros(self.shape, np.uint8)

    out = {}
    with tempfile.TemporaryDirectory(prefix="sim_identity_") as tmp:
        for k in runs:
            out[f"{prefix}/run{k}/drive_run"] = driven_digest(drive_run(cfg, k))
            if blank_frames:
                with mock.patch.object(simulate, "Renderer", BlankRenderer):
                    root = simulate_run(cfg, k, tmp)
            else:
                root = simulate_run(cfg, k, tmp)
            out.update(folder_digests(root, f"{prefix}/run{k}"))
    return out


def quick_run_digests() -> dict:
    from tcp.sim.config import SimConfig, sim_speed_config

    out = run_digests(dataclasses.replace(SimConfig(), frames_per_run=2, n_runs=1), (0,), "default2")
    out.update(run_digests(dataclasses.replace(sim_speed_config(), frames_per_run=2, n_runs=2), (1,), "speed2"))
    return out


def full_digests() -> dict:
    from tcp.sim.config import SimConfig

    cfg = SimConfig()
    return run_digests(cfg, range(cfg.n_runs), "default_dataset", blank_frames=True)


def digests(full: bool = False) -> dict:
    out = {**world_digests(), **wheel_digests(), **quick_run_digests()}
    if full:
        out.update(full_digests())
    return out


def recorded() -> dict:
    """The fixture, or a skip when it was recorded under another numpy / OpenCV / SciPy or SIMD level."""
    doc = json.loads(FIXTURE.read_text())
    env = environment()
    if doc["environment"] != env:
        pytest.skip(f"{FIXTURE.name} was recorded under {doc['environment']}; this machine has {env}")
    return doc["digests"]


def compare(expected: dict, got: dict) -> None:
    missing = sorted(set(expected) - set(got))
    changed = sorted(k for k in expected if k in got and got[k] != expected[k])
    assert not missing and not changed, f"changed: {changed}; not computed: {missing}"


def test_tiles_type_weights_and_wheel_profiles_are_unchanged():
    expected = recorded()
    got = {**world_digests(), **wheel_digests()}
    compare({k: v for k, v in expected.items() if k.split("/")[0] in ("tile", "type_weights", "wheel")}, got)


def test_short_runs_log_the_same_bits():
    expected = recorded()
    got = quick_run_digests()
    compare({k: v for k, v in expected.items() if k.split("/")[0] in ("default2", "speed2")}, got)


@pytest.mark.slow
def test_default_data_set_logs_the_same_bits():
    expected = recorded()
    if not any(k.startswith("default_dataset/") for k in expected):
        pytest.skip(f"{FIXTURE.name} holds no default data set digests (recorded without --full)")
    got = full_digests()
    compare({k: v for k, v in expected.items() if k.startswith("default_dataset/")}, got)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Record the simulator identity digests (run at commit de4f133).")
    ap.add_argument("--record", action="store_true", help=f"write {FIXTURE}")
    ap.add_argument("--full", action="store_true", help="also digest the default data set's logs (minutes)")
    args = ap.parse_args(argv)
    import subprocess

    commit = subprocess.run(
        ["git", "-C", str(FIXTURE.parent), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    doc = {
        "note": (
            "SHA-256 digests of the simulator's outputs (tests/test_sim_identity.py, digests()), recorded by "
            "`python tests/test_sim_identity.py --record --full` at the commit named here, before the terrain "
            "and dynamics speed-ups of issue 28; valid under the environment named here."
        ),
        "commit": commit,
        "environment": environment(),
        "digests": digests(full=args.full),
    }
    text = json.dumps(doc, indent=1, sort_keys=True) + "\n"
    if args.record:
        tmp = FIXTURE.with_suffix(".json.tmp")
        tmp.write_text(text)
        tmp.replace(FIXTURE)
        print(f"wrote {len(doc['digests'])} digests to {FIXTURE}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
