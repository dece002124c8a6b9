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

    driven = []

    def spy(*args, **kwargs):  # the run's own drive_run, digested as simulate_run drew it (not drawn twice)
        driven.append(drive_run(*args, **kwargs))
        return driven[-1]

    out = {}
    with tempfile.TemporaryDirectory(prefix="sim_identity_") as tmp, mock.patch.object(simulate, "drive_run", spy):
        for k in runs:
            if blank_frames:
                with mock.patch.object(simulate, "Renderer", BlankRenderer):
                    root = simulate_run(cfg, k, tmp)
            else:
                root = simulate_run(cfg, k, tmp)
            assert len(driven) == 1, f"simulate_run drew {len(driven)} drives of run {k}"
            out[f"{prefix}/run{k}/drive_run"] = driven_digest(driven.pop())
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


# -- the fast kernels against the whole-grid formulas they replace (portable: both run here) -------------------
def _reference_type_weights(world, X, Z):
    """de4f133's ``TerrainWorld.type_weights``: every patch and boundary evaluated on every point."""
    from tcp.sim.terrain import smoothstep

    X, Z = np.asarray(X), np.asarray(Z)
    zlo, zhi = float(Z.min()), float(Z.max())
    blend = max(world.cfg.patch_blend, 1e-6)
    margin = 2.0 * blend
    idx = np.flatnonzero((world.patch_end > zlo - margin) & (world.patch_start < zhi + margin))
    out = {}
    for p in idx:
        w = np.ones(Z.shape, np.float32)
        for b, sign in ((p, 1.0), (p + 1, -1.0)):
            if b <= 0 or b >= len(world.patch_start):
                continue
            zb = world.patch_start[b]
            if sign > 0 and zb < zlo - margin or sign < 0 and zb > zhi + margin:
                continue
            l1, l2, p1, p2 = world._bnd[b]
            s = (Z > zb).astype(np.float32)
            band = np.abs(Z - zb) < margin
            Xb = X[band]
            rag = blend * (0.8 * np.sin(2 * np.pi * Xb / l1 + p1) + 0.5 * np.sin(2 * np.pi * Xb / l2 + p2))
            s[band] = smoothstep((Z[band] - zb - rag) / blend + 0.5)
            w *= s if sign > 0 else (1.0 - s)
        t = int(world.patch_type[p])
        out[t] = out[t] + w if t in out else w
    return out


def _reference_shadow(h, dx, ux, uz, tan_el):
    """de4f133's ``TerrainWorld._cast_shadow``: every march step on every cell of the grid."""
    rng_h = float(h.max() - h.min())
    n = int(min(np.ceil(rng_h / max(tan_el, 1e-3) / dx), 80))
    if n < 1:
        return np.ones(h.shape, np.float32)
    excess = np.zeros(h.shape, np.float32)
    H, W = h.shape
    hf = h.astype(np.float32)
    for k in range(1, n + 1):
        oz, ox = int(round(k * uz)), int(round(k * ux))
        dist = dx * np.hypot(oz, ox)
        if abs(oz) >= H or abs(ox) >= W:
            break
        src = hf[max(oz, 0) : H + min(oz, 0), max(ox, 0) : W + min(ox, 0)]
        dst = (slice(max(-oz, 0), H + min(-oz, 0)), slice(max(-ox, 0), W + min(-ox, 0)))
        e = src - hf[dst] - np.float32(dist * tan_el)
        np.maximum(excess[dst], e, out=excess[dst])
    return np.clip(1.0 - excess / 0.003, 0.0, 1.0)


def _rough_grid(seed: int, shape=(160, 230), stones: int = 6):
    """A random height grid (m, float64): correlated roughness of a few mm plus a few domes of 4 to 8 cm."""
    rng = np.random.default_rng(seed)
    h = np.cumsum(np.cumsum(rng.standard_normal(shape) * 2e-4, axis=0), axis=1)
    h -= h.mean()
    jj, ii = np.mgrid[: shape[0], : shape[1]]
    for _ in range(stones):
        j, i, r = rng.uniform(0, shape[0]), rng.uniform(0, shape[1]), rng.uniform(5, 20)
        h += rng.uniform(0.04, 0.08) * np.sqrt(np.clip(1 - ((jj - j) ** 2 + (ii - i) ** 2) / r**2, 0, None))
    return h


@pytest.mark.parametrize("seed", range(6))
def test_cast_shadow_is_the_whole_grid_march_on_the_kept_rows(seed):
    from tcp.sim.shading import cast_shadow

    rng = np.random.default_rng(100 + seed)
    h = _rough_grid(seed, stones=0 if seed == 5 else 6)
    el, az = np.radians(rng.uniform(8, 60)), np.radians(rng.uniform(-180, 180))
    ux, uz, tan_el = np.sin(az), np.cos(az), np.tan(el)
    want = _reference_shadow(h, 0.004, ux, uz, tan_el)
    rows = slice(20, 140)
    got = cast_shadow(h, rows, 0.004, ux, uz, tan_el)
    assert got.dtype == np.float32 and np.array_equal(got, want[rows])
    assert (want[rows] < 1).any()  # something is shadowed: the test compares a real march


@pytest.mark.parametrize("seed", range(4))
def test_blurred_near_and_lambert_shade_are_the_whole_grid_formulas(seed):
    import cv2

    from tcp.sim.shading import blurred_near, lambert_shade

    rng = np.random.default_rng(seed)
    h = _rough_grid(seed)
    mask = np.zeros(h.shape, np.float32)
    boxes = []
    for _ in range(4):
        j0, i0 = int(rng.integers(0, 150)), int(rng.integers(0, 220))
        j1, i1 = min(j0 + int(rng.integers(3, 20)), 160), min(i0 + int(rng.integers(3, 20)), 230)
        mask[j0:j1, i0:i1] = rng.uniform(0, 1, (j1 - j0, i1 - i0))
        boxes.append((j0, j1, i0, i1))
    assert np.array_equal(blurred_near(mask, boxes, 2.5), cv2.GaussianBlur(mask, (0, 0), 2.5))
    sx, sz, sup, amb, dx = 0.4, 0.7, float(np.sqrt(1 - 0.4**2 - 0.7**2)), 0.03, 0.004
    shadow = rng.uniform(0, 1, h.shape).astype(np.float32)
    occl = rng.uniform(0.5, 1, h.shape).astype(np.float32)
    hz, hx = np.gradient(h, dx)
    ndots = (-hx * sx - hz * sz + sup) / np.sqrt(1.0 + hx * hx + hz * hz)
    want = occl * (amb + (1.0 - amb) * np.clip(ndots, 0.0, None) * shadow) / (amb + (1.0 - amb) * sup)
    rows = slice(1, 159)
    got = lambert_shade(h, rows, dx, (sx, sz, sup), amb, shadow[rows], occl[rows])
    assert np.array_equal(got, want[rows].astype(np.float32))


def test_type_weights_are_the_every_point_formula():
    from tcp.sim.config import SimConfig
    from tcp.sim.terrain import TerrainWorld

    short = dataclasses.replace(SimConfig(), patch_length_min=0.3, patch_length_max=0.8)  # many boundaries
    for cfg in (SimConfig(), short):
        world = TerrainWorld(cfg, 1, -1.0, 12.0)
        rng = np.random.default_rng(7)
        for i in range(12):
            dtype = (np.float32, np.float64)[i % 2]
            z0 = rng.uniform(-1.0, 9.0)
            X = rng.uniform(-3, 3, (50, 70)).astype(dtype)
            Z = (z0 + rng.uniform(0, 3.0, (50, 70))).astype(dtype)
            if i % 3 == 0:
                X, Z = X.T, Z.T  # column-major points
            want, got = _reference_type_weights(world, X, Z), world.type_weights(X, Z)
            assert list(got) == list(want) and all(np.array_equal(got[t], want[t]) for t in want)
        zs = 1.5 + world.dx * np.arange(-63, world.nz_tile + 63)
        Xg, Zg = np.meshgrid(world.x_grid[::7], zs)
        want = _reference_type_weights(world, Xg, Zg)
        runs = world._grid_weights(world.x_grid[::7], zs, float(zs.min()), float(zs.max()))
        for t in want:
            got = np.concatenate([np.broadcast_to(w[t], (r.stop - r.start, Xg.shape[1])) for r, w in runs])
            assert np.array_equal(got, want[t])


def test_octaves_are_the_full_lattice_products():
    from tcp.sim.noise import interpolation_matrix
    from tcp.sim.terrain import TerrainWorld
    from tcp.sim.config import SimConfig

    noise = TerrainWorld(SimConfig(), 0, -1.0, 12.0).height_noise
    for xs, zs in (
        (np.linspace(0.13, 0.23, 21), 2.0 + 0.001 * np.arange(700)),
        (np.linspace(-2.8, 2.8, 301), np.linspace(-0.3, 1.7, 90)),
    ):
        got = noise.octaves(xs, zs)
        for k, L in enumerate(noise.spacings):
            jz0, jz1 = int(np.floor(zs.min() / L)) - 1, int(np.floor(zs.max() / L)) + 3
            a = interpolation_matrix(zs, L, jz0, jz1 - jz0) @ noise.lattice(k, jz0, jz1)
            Wx = interpolation_matrix(xs, L, -noise.nx[k], 2 * noise.nx[k] + 1)
            assert np.array_equal(got[k], np.asarray((Wx @ a.T).T, dtype=np.float32))


def test_first_order_lowpass_is_lfilter_bit_for_bit():
    from scipy.signal import lfilter

    from tcp.sim.dynamics import first_order_lowpass

    for seed, scale in enumerate((1e-300, 1e-8, 1.0, 1e12)):
        rng = np.random.default_rng(seed)
        x = scale * rng.standard_normal(3001)
        for rate in (37.0, 100.0, 1000.0):
            a = np.exp(-2 * np.pi * 15.0 / rate)
            want, got = lfilter([1 - a], [1, -a], x), first_order_lowpass(x, a)
            assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))
