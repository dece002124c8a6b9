"""The simulated terrain world: patches of terrain types, a micro-rough heightfield, artifacts, and looks.

World frame of SPEC §1 (x right, y down, z forward, metres). Heights here are *up positive* (``h``);
a point of the surface is at ``y = -h``. The world is a straight strip along +z, generated in tiles of
``tile_length`` metres; nothing is ever built for a whole run at once, and every value is a pure
function of the seed, the run index and the world coordinates (so tiles join seamlessly):

* micro-roughness: a sum of octaves of Catmull-Rom interpolated lattice noise (a fractional Brownian
  surface: octave amplitude proportional to wavelength^H), lattice values drawn per (octave, block of
  lattice rows) from a ``numpy`` Generator seeded by ``(seed, run, purpose, octave, block)``;
* patches of terrain types along z, with ragged, blended boundaries;
* artifacts (stones: irregular domes; roots: half-buried tapered cylinders) whose height bump and whose
  albedo come from the same object, drawn per tile;
* per-tile maps for the renderer: height, Lambertian shade with cast shadows and contact darkening,
  artifact mask and albedo, and a macro albedo variation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tcp.sim.config import SimConfig
from tcp.sim.looks import ROOT_LOOK, STONE_LOOK, TERRAIN_LOOKS
from tcp.sim.noise import (  # noqa: F401  (catmull_rom_weights, interpolation_matrix: this module's names before)
    _BLOCK_OFFSET,
    CR_VAR_2D,
    LatticeNoise,
    Workspace,
    catmull_rom_weights,
    interpolation_matrix,
)
from tcp.sim.shading import blurred_near, cast_shadow, lambert_shade

# purpose codes for seeding
_P_HEIGHT, _P_MACRO, _P_PATCHES, _P_ARTIFACTS, _P_BOUNDARY, _P_LIGHT = 1, 2, 3, 4, 5, 6


ARTIFACT_KINDS = ("stone", "root")


def _sole_type(weights):
    """The type whose weight is 1 everywhere while every other type's is 0, else None."""
    ones = [t for t, w in weights.items() if np.all(w == 1.0)]
    if len(ones) == 1 and all(t == ones[0] or not np.any(w) for t, w in weights.items()):
        return ones[0]
    return None


def _crop_runs(runs, crop: slice):
    """Row runs of type weights (:meth:`TerrainWorld._grid_weights`) cut to the rows ``crop``, renumbered from it."""
    out = []
    for rows, weights in runs:
        a, b = max(rows.start, crop.start), min(rows.stop, crop.stop)
        if b > a:
            cut = slice(a - rows.start, b - rows.start)
            out.append((slice(a - crop.start, b - crop.start), {t: w[cut] for t, w in weights.items()}))
    return out


def smoothstep(s):
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


# ---------------------------------------------------------------------------------------------------
# artifacts
# ---------------------------------------------------------------------------------------------------
@dataclass
class Artifacts:
    """Artifacts of a run as parallel arrays (world metres). ``radius`` bounds the footprint: for a stone
    the largest radius of its outline, for a root the half-width of its capsule around the segment of
    length ``length`` through (x, z) at ``angle`` (rad, from +x towards +z)."""

    kind: np.ndarray  # (A,) object: 'stone' | 'root'
    x: np.ndarray
    z: np.ndarray
    radius: np.ndarray
    height: np.ndarray
    length: np.ndarray
    angle: np.ndarray
    brightness: np.ndarray
    shape: np.ndarray  # (A, 4): m2, phase2, m3, phase3 (stone outline modulation)

    def __len__(self):
        return len(self.x)

    def reach(self):
        """Footprint reach from (x, z): the bounding circle radius."""
        return self.radius + 0.5 * self.length

    def select(self, mask):
        return Artifacts(**{k: getattr(self, k)[mask] for k in self.__dataclass_fields__})

    @staticmethod
    def concat(items):
        return Artifacts(**{k: np.concatenate([getattr(a, k) for a in items]) for k in Artifacts.__dataclass_fields__})


def artifact_bump(art: Artifacts, i: int, X, Z):
    """Height bump (up positive, m) of artifact ``i`` on points X, Z (any equal shapes)."""
    dx, dz = X - art.x[i], Z - art.z[i]
    if art.kind[i] == "stone":
        m2, p2, m3, p3 = art.shape[i]
        rho2 = dx * dx + dz * dz
        th = np.arctan2(dz, dx)
        R0 = art.radius[i] / (1.0 + abs(m2) + abs(m3))
        R = R0 * (1.0 + m2 * np.cos(2 * (th - p2)) + m3 * np.cos(3 * (th - p3)))
        return art.height[i] * np.power(np.clip(1.0 - rho2 / (R * R), 0.0, None), 0.55)
    ca, sa = np.cos(art.angle[i]), np.sin(art.angle[i])
    along = dx * ca + dz * sa
    across = -dx * sa + dz * ca
    half = 0.5 * art.length[i]
    taper = smoothstep((half - np.abs(along)) / (0.25 * half))
    H = art.height[i] * (0.7 + 0.3 * taper)
    W = art.radius[i] * (0.75 + 0.25 * taper)
    u = np.where(np.abs(along) <= half, across / W, np.inf)
    return H * np.sqrt(np.clip(1.0 - u * u, 0.0, None)) * np.clip(taper * 4.0, 0.0, 1.0)


def artifact_heights(art: Artifacts, xs, zs):
    """Height bump (len(zs), len(xs)) of the artifacts on the tensor grid zs x xs (sorted ascending), and the
    index of the artifact that dominates each cell (-1 where none). Each artifact is evaluated only on its
    bounding box."""
    xs, zs = np.asarray(xs, np.float64), np.asarray(zs, np.float64)
    h = np.zeros((len(zs), len(xs)), np.float64)
    owner = np.full(h.shape, -1, np.int64)
    reach = art.reach()
    for i in range(len(art)):
        i0, i1 = np.searchsorted(xs, [art.x[i] - reach[i], art.x[i] + reach[i]])
        j0, j1 = np.searchsorted(zs, [art.z[i] - reach[i], art.z[i] + reach[i]])
        if i1 <= i0 or j1 <= j0:
            continue
        X, Z = np.meshgrid(xs[i0:i1], zs[j0:j1])
        b = artifact_bump(art, i, X, Z)
        hv, ov = h[j0:j1, i0:i1], owner[j0:j1, i0:i1]
        sel = b > hv
        ov[sel] = i
        np.maximum(hv, b, out=hv)
    return h, owner


def artifact_patches(art: Artifacts, xs, zs):
    """:func:`artifact_heights` on disjoint rectangles of the tensor grid zs x xs that cover the box each
    artifact is evaluated on: [(j0, j1, i0, i1, bump, owner)], row and column ranges, the bump and the owner
    (an index into ``art``, -1 where none) there; elsewhere the bump is 0.

    Overlapping boxes are merged into their bounding rectangle until none overlap, so each rectangle holds
    every artifact that reaches it, evaluated on the same cells in the same order as on the whole grid."""
    xs, zs = np.asarray(xs, np.float64), np.asarray(zs, np.float64)
    reach = art.reach()
    rects: list[tuple[int, int, int, int, list[int]]] = []
    for i in range(len(art)):
        i0, i1 = np.searchsorted(xs, [art.x[i] - reach[i], art.x[i] + reach[i]])
        j0, j1 = np.searchsorted(zs, [art.z[i] - reach[i], art.z[i] + reach[i]])
        if i1 > i0 and j1 > j0:
            rects.append((int(j0), int(j1), int(i0), int(i1), [i]))
    merged = True
    while merged:
        merged = False
        out: list[tuple[int, int, int, int, list[int]]] = []
        for r in rects:
            k = next(
                (k for k, o in enumerate(out) if r[0] < o[1] and o[0] < r[1] and r[2] < o[3] and o[2] < r[3]), None
            )
            if k is None:
                out.append(r)
            else:
                o = out[k]
                out[k] = (min(o[0], r[0]), max(o[1], r[1]), min(o[2], r[2]), max(o[3], r[3]), o[4] + r[4])
                merged = True
        rects = out
    patches = []
    for j0, j1, i0, i1, members in rects:
        idx = np.array(sorted(members))
        bump, owner = artifact_heights(art.select(np.isin(np.arange(len(art)), idx)), xs[i0:i1], zs[j0:j1])
        patches.append((j0, j1, i0, i1, bump, np.where(owner >= 0, idx[owner], -1)))
    return patches


def _draw_artifacts(rng, cfg: SimConfig, z0, z1, type_at, x_extent):
    """Artifacts whose centre lies in [z0, z1): in the two wheel-track bands and scattered in the field."""
    scales = np.asarray(cfg.terrain_artifact_scale, float)
    smax = max(float(scales.max()), 1e-9)
    xs, zs = [], []
    L = z1 - z0
    bw = cfg.artifact_track_band_max - cfg.artifact_track_band_min
    for sign in (-1.0, 1.0):
        n = rng.poisson(cfg.artifact_track_rate * L * smax)
        zs.append(rng.uniform(z0, z1, n))
        xs.append(sign * (cfg.artifact_track_band_min + bw * rng.random(n)))
    n = rng.poisson(cfg.artifact_field_density * L * 2 * x_extent * smax)
    zs.append(rng.uniform(z0, z1, n))
    xs.append(rng.uniform(-x_extent, x_extent, n))
    x, z = np.concatenate(xs), np.concatenate(zs)
    n = len(x)
    tidx = type_at(z)
    keep = rng.random(n) < scales[tidx] / smax
    root = rng.random(n) < np.asarray(cfg.terrain_root_fraction, float)[tidx]
    height = rng.uniform(cfg.artifact_height_min, cfg.artifact_height_max, n)
    aspect = rng.uniform(cfg.stone_aspect_min, cfg.stone_aspect_max, n)
    length = rng.uniform(cfg.root_length_min, cfg.root_length_max, n)
    angle = rng.uniform(-0.6, 0.6, n)
    bright = rng.uniform(cfg.artifact_brightness_min, cfg.artifact_brightness_max, n)
    shape = np.column_stack(
        [rng.uniform(0.0, 0.12, n), rng.uniform(0, np.pi, n), rng.uniform(0.0, 0.06, n), rng.uniform(0, 2 * np.pi, n)]
    )
    kind = np.where(root, "root", "stone").astype(object)
    radius = np.where(root, height * 0.8 * aspect, height * aspect)
    length = np.where(root, length, 0.0)
    angle = np.where(root, angle, 0.0)
    a = Artifacts(
        kind=kind, x=x, z=z, radius=radius, height=height, length=length, angle=angle, brightness=bright, shape=shape
    )
    return a.select(keep)


def draw_lighting(cfg: SimConfig, base) -> dict:
    """The sun (elevation, azimuth in degrees) and the exposure of one run, drawn within the config's ranges."""
    rng = np.random.default_rng(list(base) + [_P_LIGHT])
    return {
        "sun_elevation_deg": float(rng.uniform(cfg.sun_elevation_min_deg, cfg.sun_elevation_max_deg)),
        "sun_azimuth_deg": float(rng.uniform(cfg.sun_azimuth_min_deg, cfg.sun_azimuth_max_deg)),
        "exposure": float(cfg.exposure * (1.0 + cfg.exposure_jitter * rng.uniform(-1.0, 1.0))),
    }


# ---------------------------------------------------------------------------------------------------
# the world of one run
# ---------------------------------------------------------------------------------------------------
@dataclass
class TileMaps:
    """Renderer maps of one tile on the grid z = z0 + j*dx (rows), x = -extent + i*dx (columns)."""

    z0: float
    height: np.ndarray  # (nz, nx) float32, up positive
    channels: list  # six (nz, nx) float32 maps: shade, artifact mask, macro albedo factor, and the
    #                 artifact albedo r, g, b premultiplied by the mask


class TerrainWorld:
    """Terrain of one run along z in [z_min, z_max): patches, artifacts, and tiles on demand."""

    def __init__(self, cfg: SimConfig, run_index: int, z_min: float, z_max: float):
        self.cfg = cfg
        self.run_index = int(run_index)
        self.dx = float(cfg.heightfield_resolution)
        self.T = float(cfg.tile_length)
        self.extent = float(cfg.lateral_extent)
        self.nx = int(round(2 * self.extent / self.dx)) + 1
        self.nz_tile = int(round(self.T / self.dx))
        if abs(self.nz_tile * self.dx - self.T) > 1e-9:
            raise ValueError(f"sim.tile_length ({self.T}) must be a multiple of sim.heightfield_resolution ({self.dx})")
        self.x_grid = -self.extent + self.dx * np.arange(self.nx)
        base = [int(cfg.seed), self.run_index]
        self.lighting = draw_lighting(cfg, base)
        self.types = list(cfg.terrain_types)
        self._make_patches(base, z_min - 5.0, z_max + 5.0)
        # roughness octaves
        spac = []
        L = float(cfg.roughness_wavelength_max)
        while L >= cfg.roughness_wavelength_min * 0.999:
            spac.append(L)
            L /= 2.0
        self.height_noise = LatticeNoise(base + [_P_HEIGHT], spac, self.extent + 0.5, self.T)
        self.amplitudes = []  # per type, per octave
        for rms, H in zip(cfg.terrain_rms_height, cfg.terrain_hurst):
            a = np.array(spac) ** H
            a *= rms / np.sqrt(np.sum(a * a) * CR_VAR_2D)
            self.amplitudes.append(a)
        self.macro_noise = LatticeNoise(base + [_P_MACRO], [0.6, 0.15], self.extent + 0.5, self.T)
        # artifacts, drawn per tile
        self.t_min = int(np.floor(z_min / self.T))
        self.t_max = int(np.ceil(z_max / self.T))
        items = []
        for t in range(self.t_min, self.t_max):
            rng = np.random.default_rng(base + [_P_ARTIFACTS, t + _BLOCK_OFFSET])
            items.append(_draw_artifacts(rng, cfg, t * self.T, (t + 1) * self.T, self.type_index_at, self.extent))
        arts = Artifacts.concat(items)
        self.artifacts = arts.select(arts.z >= cfg.start_clear)
        self._tiles: dict[int, TileMaps] = {}
        self._work = Workspace()  # the tile builder's work arrays, reused tile to tile

    # -- patches ---------------------------------------------------------------------------------
    def _make_patches(self, base, z0, z1):
        rng = np.random.default_rng(base + [_P_PATCHES])
        starts, types = [], []
        z, prev = z0, -1
        n = len(self.types)
        while z < z1:
            choices = [i for i in range(n) if i != prev] or [0]
            t = int(rng.choice(choices))
            starts.append(z)
            types.append(t)
            z += rng.uniform(self.cfg.patch_length_min, self.cfg.patch_length_max)
            prev = t
        self.patch_start = np.array(starts)
        self.patch_end = np.append(self.patch_start[1:], z)
        self.patch_type = np.array(types, dtype=np.int64)
        rb = np.random.default_rng(base + [_P_BOUNDARY])
        nb = len(starts)
        self._bnd = np.column_stack(
            [
                rb.uniform(0.5, 0.9, nb),
                rb.uniform(0.15, 0.3, nb),
                rb.uniform(0, 2 * np.pi, nb),
                rb.uniform(0, 2 * np.pi, nb),
            ]
        )

    def type_index_at(self, z):
        """Terrain type index (into cfg.terrain_types) at z, ignoring the ragged boundary blend."""
        i = np.searchsorted(self.patch_start, np.asarray(z, float), side="right") - 1
        return self.patch_type[np.clip(i, 0, len(self.patch_type) - 1)]

    def type_weights(self, X, Z):
        """{type index: weight array} on points X, Z (same shape); weights sum to 1."""
        X, Z = np.asarray(X), np.asarray(Z)
        return self._weights(Z.shape, lambda b: self._step(b, X, Z), float(Z.min()), float(Z.max()))

    def _blend(self):
        """The boundary blend width and the margin around a boundary beyond which a point is not blended (m)."""
        blend = max(self.cfg.patch_blend, 1e-6)
        return blend, 2.0 * blend  # |ragged offset| <= 1.3 blend, smoothstep half-width 0.5 blend

    def _patch_boundaries(self, zlo, zhi):
        """The patches that may weigh on z in [zlo, zhi], each with its boundaries there: [(p, [(b, sign)])],
        sign +1 for the boundary at the patch's start, -1 at its end."""
        margin = self._blend()[1]
        idx = np.flatnonzero((self.patch_end > zlo - margin) & (self.patch_start < zhi + margin))
        plan = []
        for p in idx:
            bounds = []
            for b, sign in ((p, 1.0), (p + 1, -1.0)):
                if b <= 0 or b >= len(self.patch_start):
                    continue
                zb = self.patch_start[b]
                if sign > 0 and zb < zlo - margin or sign < 0 and zb > zhi + margin:
                    continue
                bounds.append((int(b), sign))
            plan.append((int(p), bounds))
        return plan

    def _weights(self, shape, step, zlo, zhi) -> dict:
        """:meth:`type_weights` on points of ``shape`` with the patches of [zlo, zhi] (the whole grid's range
        when the points are part of it); ``step(b)``: boundary b's smooth step on the points, evaluated once."""
        out: dict = {}
        steps: dict = {}
        for p, bounds in self._patch_boundaries(zlo, zhi):
            w = None
            for b, sign in bounds:
                if b not in steps:
                    steps[b] = step(b)
                f = steps[b] if sign > 0 else 1.0 - steps[b]
                # the weight starts at 1: 1 * f is f, so the first factor is a copy of it
                w = f.copy() if w is None else np.multiply(w, f, out=w)
            if w is None:
                w = np.ones(shape, np.float32)
            t = int(self.patch_type[p])
            out[t] = out[t] + w if t in out else w
        return out

    def _step(self, b, X, Z):
        """The ragged smooth step (float32, 0 before boundary b, 1 after) on points X, Z.

        Points farther than twice the margin from the boundary (tested in Z's own precision) are 0 or 1 as
        ``Z > z_b``; the others are evaluated as the full formula would (float64 where it is)."""
        blend, margin = self._blend()
        zb = self.patch_start[b]
        l1, l2, p1, p2 = self._bnd[b]
        kind = Z.dtype.type if Z.dtype in (np.float32, np.float64) else None
        lo = hi = mid = None
        if kind is not None:
            lo, hi, mid = kind(zb - 2.0 * margin), kind(zb + 2.0 * margin), kind(zb)
        if kind is None or not (float(lo) < zb - margin and float(hi) > zb + margin and lo < mid < hi):
            lo, hi, mid = -np.inf, np.inf, zb  # every point is evaluated in full
        s = (Z > mid).astype(np.float32, order="C")
        near = np.flatnonzero((Z > lo) & (Z < hi))
        Zn = Z.reshape(-1)[near]
        s.reshape(-1)[near] = Zn > zb
        band = np.abs(Zn - zb) < margin
        at = near[band]
        Xb = X.reshape(-1)[at]
        rag = blend * (0.8 * np.sin(2 * np.pi * Xb / l1 + p1) + 0.5 * np.sin(2 * np.pi * Xb / l2 + p2))
        s.reshape(-1)[at] = smoothstep((Zn[band] - zb - rag) / blend + 0.5)
        return s

    def _grid_step(self, b, xs, zs):
        """:meth:`_step` on the tensor grid meshgrid(xs, zs) (float64): the ragged offset is a function of x
        only, evaluated once per column, and z - z_b once per row (the same values, cell by cell)."""
        blend, margin = self._blend()
        zb = self.patch_start[b]
        l1, l2, p1, p2 = self._bnd[b]
        s = np.empty((len(zs), len(xs)), np.float32)
        s[...] = (zs > zb)[:, None]
        band = np.abs(zs - zb) < margin
        if band.any():
            rag = blend * (0.8 * np.sin(2 * np.pi * xs / l1 + p1) + 0.5 * np.sin(2 * np.pi * xs / l2 + p2))
            s[band] = smoothstep(((zs[band] - zb)[:, None] - rag[None, :]) / blend + 0.5)
        return s

    # -- heights ---------------------------------------------------------------------------------
    def _grid_weights(self, xs, zs, zlo, zhi):
        """:meth:`_weights` on the tensor grid meshgrid(xs, zs), by runs of rows: [(rows, weights)], a slice
        and a dict of (n, len(xs)) arrays near a boundary, of (n, 1) columns elsewhere (a row's weights there
        do not depend on x)."""
        zs = np.asarray(zs, np.float64)
        margin = self._blend()[1]
        near = np.zeros(len(zs), bool)
        for _, bounds in self._patch_boundaries(zlo, zhi):
            for b, _ in bounds:
                zb = self.patch_start[b]
                near |= (zs > zb - 2.0 * margin) & (zs < zb + 2.0 * margin)
        edges = np.flatnonzero(np.diff(near.astype(np.int8))) + 1
        runs = []
        for r0, r1 in zip(np.r_[0, edges], np.r_[edges, len(zs)]):
            rows = slice(int(r0), int(r1))
            if near[r0]:
                shape, step = (r1 - r0, len(xs)), lambda b, rows=rows: self._grid_step(b, xs, zs[rows])
            else:  # no band: each row's step is its z > z_b
                shape, step = (
                    (r1 - r0, 1),
                    lambda b, rows=rows: (zs[rows, None] > self.patch_start[b]).astype(np.float32),
                )
            runs.append((rows, self._weights(shape, step, zlo, zhi)))
        return runs

    def _blended(self, runs, out, value, combine):
        """A per-type quantity blended by the row runs of type weights ``runs`` (see :meth:`_grid_weights`),
        written into ``out``.

        ``value(t, rows, dst)`` writes type t's quantity on those rows into ``dst``; ``combine(weights, rows)``
        returns their blend on rows where more than one type weighs. Where one type has weight 1 and the others
        0 (all rows but those near a boundary) the blend is that type's quantity: ``combine`` must be such a sum
        (0 + 1 * v + 0 * u is v)."""
        for rows, weights in runs:
            pure = _sole_type(weights)
            if pure is not None:
                value(pure, rows, out[rows])
            else:
                out[rows] = combine(weights, rows)
        return out

    def _octave_sum(self, t, octs, out=None, tmp=None):
        """Type t's roughness: its amplitudes times the octaves, summed from 0 (as ``sum`` does), into ``out``
        (``tmp``: a work array of its shape) when given.

        With every amplitude > 0 no product is -0 (the octaves are sums from +0, never -0), so starting from
        the first product, in place, gives the same sums."""
        amps = self.amplitudes[t]
        if not np.all(amps > 0):
            total = sum(a * o for a, o in zip(amps, octs))
            if out is None:
                return total
            out[...] = total
            return out
        out = np.multiply(octs[0], amps[0], out=out)
        tmp = np.empty_like(out) if tmp is None else tmp
        for a, o in zip(amps[1:], octs[1:]):
            out += np.multiply(o, a, out=tmp)
        return out

    def _roughness(self, xs, zs, runs=None, work=None):
        """Micro-roughness heights (len(zs), len(xs)), float64: the types' octave sums blended by
        ``type_weights(*np.meshgrid(xs, zs))`` (whose row runs ``runs`` are, when given). ``work``: a
        :class:`Workspace` for the octaves and the result (which then is its array, overwritten next call)."""
        zs = np.asarray(zs, np.float64)
        shape = (len(zs), len(xs))
        if runs is None:
            runs = self._grid_weights(xs, zs, float(zs.min()), float(zs.max()))
        octs_out = out = tmp = None
        if work is not None:
            octs_out = [work.get(f"octave{k}", shape, np.float32) for k in range(len(self.height_noise.spacings))]
            out, tmp = work.get("h", shape), work.get("h_tmp", shape)
        octs = self.height_noise.octaves(xs, zs, out=octs_out)

        def value(t, rows, dst):
            self._octave_sum(t, [o[rows] for o in octs], dst, None if tmp is None else tmp[rows])

        def combine(weights, rows):
            sub = [o[rows] for o in octs]
            h = np.zeros((rows.stop - rows.start, len(xs)), np.float64)
            for t, w in weights.items():
                h += w * self._octave_sum(t, sub)
            return h

        return self._blended(runs, np.empty(shape) if out is None else out, value, combine)

    def artifacts_near(self, x0, x1, z0, z1):
        a = self.artifacts
        r = a.reach()
        m = (a.x + r > x0) & (a.x - r < x1) & (a.z + r > z0) & (a.z - r < z1)
        return a.select(m)

    def height_grid(self, xs, zs):
        """Heights (len(zs), len(xs)) on a tensor grid (up positive, m); also the artifact owner index grid."""
        h = self._roughness(xs, zs)
        art = self.artifacts_near(xs[0], xs[-1], zs[0], zs[-1])
        bump, owner = artifact_heights(art, xs, zs)
        return h + bump, bump, owner, art

    def wheel_profile(self, x_lo, x_hi, z0, z1, dz=0.001, dx=0.005):
        """Terrain profile under a wheel: max over x in [x_lo, x_hi] of the height, on z = z0 + k*dz < z1.

        Built tile by tile. Returns (z, profile)."""
        n = int(np.floor((z1 - z0) / dz + 1e-9))
        z = z0 + dz * np.arange(n)
        xs = np.linspace(x_lo, x_hi, int(np.ceil((x_hi - x_lo) / dx)) + 1)
        prof = np.empty(n)
        tiles = np.floor(z / self.T).astype(np.int64)
        for t in np.unique(tiles):
            sel = np.flatnonzero(tiles == t)
            hg, _, _, _ = self.height_grid(xs, z[sel])
            prof[sel] = hg.max(axis=1)
        return z, prof

    # -- render tiles ----------------------------------------------------------------------------
    def tile(self, t: int) -> TileMaps:
        if t not in self._tiles:
            self._tiles[t] = self._build_tile(t)
            while len(self._tiles) > 6:
                self._tiles.pop(min(self._tiles))
        return self._tiles[t]

    def _build_tile(self, t: int) -> TileMaps:
        """The maps of tile t, shaded on its grid padded by 0.25 m along z (the shadows, normals and contact
        darkening look past its edges), then cropped."""
        cfg, dx, work = self.cfg, self.dx, self._work
        pad = int(np.ceil(0.25 / dx))
        zs = t * self.T + dx * np.arange(-pad, self.nz_tile + pad)
        xs = self.x_grid
        crop = slice(pad, pad + self.nz_tile)
        runs = self._grid_weights(xs, zs, float(zs.min()), float(zs.max()))
        h = self._roughness(xs, zs, runs, work)  # in the workspace
        art = self.artifacts_near(xs[0], xs[-1], zs[0], zs[-1])
        patches = artifact_patches(art, xs, zs)
        mask = work.get("mask", h.shape, np.float32)  # the artifact mask, > 0 where the bump is
        mask.fill(0.0)
        for j0, j1, i0, i1, bump, _ in patches:
            h[j0:j1, i0:i1] += bump  # h + bump (the bump is 0 elsewhere)
            mask[j0:j1, i0:i1] = np.clip(bump / 0.004, 0.0, 1.0).astype(np.float32)
        # Lambertian shading from the height-field normals (up-positive heights: n ~ (-h_x, 1, -h_z))
        el, az = np.radians(self.lighting["sun_elevation_deg"]), np.radians(self.lighting["sun_azimuth_deg"])
        # direction towards the sun, horizontal part (x, z) and vertical (up) part
        sx, sz, sup = np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)
        shadow = cast_shadow(h, crop, dx, sx / np.cos(el), sz / np.cos(el), np.tan(el), work)
        occl = self._contact_occlusion(mask, [p[:4] for p in patches], crop)
        shade = lambert_shade(h, crop, dx, (sx, sz, sup), cfg.ambient, shadow, occl, work)
        chans = [shade, mask[crop].copy(), self._tile_macro(xs, zs, crop, runs)]
        chans += self._tile_albedo(art, patches, mask, crop)
        return TileMaps(z0=t * self.T, height=h[crop].astype(np.float32), channels=chans)

    def _contact_occlusion(self, mask, boxes, crop: slice):
        """Sky light lost in the crevice around an artifact's base, on the crop rows: 1 - darkening *
        clip(2 (blurred mask - mask), 0, 1), float32 (1 where neither the mask nor its blur reaches)."""
        cfg = self.cfg
        occl = self._work.get("occl", (crop.stop - crop.start, mask.shape[1]), np.float32)
        occl.fill(1.0)
        if not boxes:
            return occl
        sigma = 0.010 / self.dx
        near = blurred_near(mask, boxes, sigma, self._work.get("near", mask.shape, np.float32))
        r = int(np.ceil(4 * sigma)) + 2  # past the kernel radius the blur is 0
        for j0, j1, i0, i1 in boxes:  # each box and the blur's reach around it (overlaps get the same values)
            a, b = max(j0 - r, crop.start), min(j1 + r, crop.stop)
            c, d = max(i0 - r, 0), min(i1 + r, mask.shape[1])
            if b > a:
                o = 1.0 - cfg.contact_darkening * np.clip(2.0 * (near[a:b, c:d] - mask[a:b, c:d]), 0.0, 1.0)
                occl[a - crop.start : b - crop.start, c:d] = o
        return occl

    def _tile_macro(self, xs, zs, crop: slice, runs):
        """The macro albedo factor on the crop rows: exp of the types' macro amplitudes times two octaves of
        noise, blended by the type weights (``runs`` of the padded grid), float32."""
        work = self._work
        shape = (crop.stop - crop.start, len(xs))
        mo = self.macro_noise.octaves(xs, zs[crop], out=[work.get(f"macro{k}", shape, np.float32) for k in (0, 1)])
        noise = np.multiply(mo[0], 0.8, out=work.get("noise", shape, np.float32))
        noise += np.multiply(mo[1], 0.5, out=mo[1])  # 0.8 * mo[0] + 0.5 * mo[1]

        def value(t, rows, dst):
            term = np.multiply(noise[rows], np.float32(1.0) * TERRAIN_LOOKS[self.types[t]].macro, out=mo[0][rows])
            np.copyto(dst, term)  # 0.0 + the weight-1 term, in float64
            np.exp(dst, out=dst)

        def combine(weights, rows):
            macro = np.zeros((rows.stop - rows.start, len(xs)))
            for ti, w in weights.items():
                macro += w * TERRAIN_LOOKS[self.types[ti]].macro * noise[rows]
            return np.exp(macro)

        macro = self._blended(_crop_runs(runs, crop), work.get("macro", shape), value, combine)
        return macro.astype(np.float32)

    def _tile_albedo(self, art, patches, mask, crop: slice):
        """The artifact albedo r, g, b premultiplied by the mask on the crop rows (one colour per artifact), from
        the owners of the artifact patches (see :func:`artifact_patches`)."""
        n, nx = crop.stop - crop.start, mask.shape[1]
        rgb = [np.zeros((n, nx), np.float32) for _ in range(3)]
        if not len(art):
            return rgb
        cols = np.array([(STONE_LOOK if k == "stone" else ROOT_LOOK).tint for k in art.kind], np.float32)
        cols *= art.brightness[:, None].astype(np.float32)
        for j0, j1, i0, i1, _, owner in patches:
            a, b = max(j0, crop.start), min(j1, crop.stop)
            if b <= a:
                continue
            own = owner[a - j0 : b - j0]
            sel = own >= 0
            vals = cols[own[sel]] * mask[a:b, i0:i1][sel, None]
            for c in range(3):
                rgb[c][a - crop.start : b - crop.start, i0:i1][sel] = vals[:, c]
        return rgb

    def maps_for(self, z_lo, z_hi):
        """Concatenated tile maps covering [z_lo, z_hi]: (z0, height, channels, has_artifacts); the last is cached."""
        t0, t1 = int(np.floor(z_lo / self.T)), int(np.floor(z_hi / self.T))
        if getattr(self, "_maps_key", None) != (t0, t1):
            tiles = [self.tile(t) for t in range(t0, t1 + 1)]
            chans = [np.concatenate([m.channels[c] for m in tiles]) for c in range(6)]
            self._maps = (tiles[0].z0, np.concatenate([m.height for m in tiles]), chans, bool(chans[1].max() > 0))
            self._maps_key = (t0, t1)
        return self._maps

    def patches_table(self):
        return {
            "z_start": self.patch_start,
            "z_end": self.patch_end,
            "type": np.array([self.types[i] for i in self.patch_type], dtype=object),
        }
