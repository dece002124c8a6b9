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

import cv2
import numpy as np
from scipy import sparse

from tcp.sim.config import SimConfig
from tcp.sim.looks import ROOT_LOOK, STONE_LOOK, TERRAIN_LOOKS

# purpose codes for seeding
_P_HEIGHT, _P_MACRO, _P_PATCHES, _P_ARTIFACTS, _P_BOUNDARY, _P_LIGHT = 1, 2, 3, 4, 5, 6
_BLOCK_OFFSET = 1 << 20  # keeps block indices of negative z non-negative for SeedSequence


ARTIFACT_KINDS = ("stone", "root")


# ---------------------------------------------------------------------------------------------------
# pure kernels
# ---------------------------------------------------------------------------------------------------
def catmull_rom_weights(t):
    """Catmull-Rom weights (..., 4) for nodes -1, 0, 1, 2 at fractional positions ``t`` in [0, 1)."""
    t = np.asarray(t, dtype=np.float64)[..., None]
    t2, t3 = t * t, t * t * t
    w = np.concatenate(
        [
            -0.5 * t3 + t2 - 0.5 * t,
            1.5 * t3 - 2.5 * t2 + 1.0,
            -1.5 * t3 + 2.0 * t2 + 0.5 * t,
            0.5 * t3 - 0.5 * t2,
        ],
        axis=-1,
    )
    return w


def _cr_variance():
    """Mean variance of Catmull-Rom interpolated iid N(0, 1) lattice values (2-D: the 1-D value squared)."""
    w = catmull_rom_weights(np.linspace(0.0, 1.0, 4096, endpoint=False))
    return float(np.mean(np.sum(w * w, axis=1))) ** 2


CR_VAR_2D = _cr_variance()


def interpolation_matrix(coords, spacing, j0, n_nodes):
    """Sparse (len(coords), n_nodes) Catmull-Rom matrix from lattice nodes j0..j0+n-1 (at j*spacing) to coords."""
    coords = np.asarray(coords, dtype=np.float64)
    g = coords / spacing
    base = np.floor(g).astype(np.int64)
    w = catmull_rom_weights(g - base)
    cols = base[:, None] + np.arange(-1, 3)[None, :] - j0
    if cols.min() < 0 or cols.max() >= n_nodes:
        raise ValueError(
            f"coordinates need lattice nodes {cols.min() + j0}..{cols.max() + j0}, have {j0}..{j0 + n_nodes - 1}"
        )
    rows = np.repeat(np.arange(len(coords)), 4)
    return sparse.csr_matrix((w.ravel(), (rows, cols.ravel())), shape=(len(coords), n_nodes))


def smoothstep(s):
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


# ---------------------------------------------------------------------------------------------------
# lattice noise
# ---------------------------------------------------------------------------------------------------
class LatticeNoise:
    """Octaves of lattice noise, a pure function of world (x, z), drawn lazily in blocks of lattice rows."""

    def __init__(self, seed_parts, spacings, x_extent, block_length):
        self.seed_parts = [int(s) for s in seed_parts]
        self.spacings = [float(s) for s in spacings]
        self.nx = [int(np.ceil(x_extent / L)) + 4 for L in self.spacings]  # nodes -nx..nx
        self.rows = [max(1, int(np.ceil(block_length / L))) for L in self.spacings]
        self._blocks = {}

    def _block(self, k, b):
        key = (k, b)
        if key not in self._blocks:
            rng = np.random.default_rng(self.seed_parts + [k, b + _BLOCK_OFFSET])
            self._blocks[key] = rng.standard_normal((self.rows[k], 2 * self.nx[k] + 1)).astype(np.float32)
            if len(self._blocks) > 512:
                self._blocks.pop(next(iter(self._blocks)))
        return self._blocks[key]

    def lattice(self, k, jz0, jz1):
        """Lattice rows jz0..jz1-1 of octave k, all columns (nodes -nx..nx)."""
        R = self.rows[k]
        out = []
        for b in range(jz0 // R, (jz1 - 1) // R + 1):
            blk = self._block(k, b)
            lo, hi = max(jz0, b * R) - b * R, min(jz1, (b + 1) * R) - b * R
            out.append(blk[lo:hi])
        return np.concatenate(out, axis=0)

    def octaves(self, xs, zs):
        """List of (len(zs), len(xs)) float32 arrays, one per octave, on the tensor grid zs x xs."""
        xs, zs = np.asarray(xs, np.float64), np.asarray(zs, np.float64)
        res = []
        for k, L in enumerate(self.spacings):
            jz0 = int(np.floor(zs.min() / L)) - 1
            jz1 = int(np.floor(zs.max() / L)) + 3
            lat = self.lattice(k, jz0, jz1)
            Wz = interpolation_matrix(zs, L, jz0, jz1 - jz0)
            Wx = interpolation_matrix(xs, L, -self.nx[k], 2 * self.nx[k] + 1)
            a = Wz @ lat  # (nz, nxl)
            res.append(np.asarray((Wx @ a.T).T, dtype=np.float32))
        return res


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
        zlo, zhi = float(Z.min()), float(Z.max())
        blend = max(self.cfg.patch_blend, 1e-6)
        margin = 2.0 * blend  # |ragged offset| <= 1.3 blend, smoothstep half-width 0.5 blend
        idx = np.flatnonzero((self.patch_end > zlo - margin) & (self.patch_start < zhi + margin))
        out = {}
        for p in idx:
            w = np.ones(Z.shape, np.float32)
            for b, sign in ((p, 1.0), (p + 1, -1.0)):  # the boundary at the patch's start and end
                if b <= 0 or b >= len(self.patch_start):
                    continue
                zb = self.patch_start[b]
                if sign > 0 and zb < zlo - margin or sign < 0 and zb > zhi + margin:
                    continue
                l1, l2, p1, p2 = self._bnd[b]
                s = (Z > zb).astype(np.float32)
                band = np.abs(Z - zb) < margin
                Xb = X[band]
                rag = blend * (0.8 * np.sin(2 * np.pi * Xb / l1 + p1) + 0.5 * np.sin(2 * np.pi * Xb / l2 + p2))
                s[band] = smoothstep((Z[band] - zb - rag) / blend + 0.5)
                w *= s if sign > 0 else (1.0 - s)
            t = int(self.patch_type[p])
            out[t] = out[t] + w if t in out else w
        return out

    # -- heights ---------------------------------------------------------------------------------
    def _roughness(self, xs, zs):
        octs = self.height_noise.octaves(xs, zs)
        Xg, Zg = np.meshgrid(xs, zs)
        h = np.zeros((len(zs), len(xs)), np.float64)
        for t, w in self.type_weights(Xg, Zg).items():
            ht = sum(a * o for a, o in zip(self.amplitudes[t], octs))
            h += w * ht
        return h, Xg, Zg

    def artifacts_near(self, x0, x1, z0, z1):
        a = self.artifacts
        r = a.reach()
        m = (a.x + r > x0) & (a.x - r < x1) & (a.z + r > z0) & (a.z - r < z1)
        return a.select(m)

    def height_grid(self, xs, zs):
        """Heights (len(zs), len(xs)) on a tensor grid (up positive, m); also the artifact owner index grid."""
        h, Xg, Zg = self._roughness(xs, zs)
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
        cfg, dx = self.cfg, self.dx
        pad = int(np.ceil(0.25 / dx))
        zs = t * self.T + dx * np.arange(-pad, self.nz_tile + pad)
        xs = self.x_grid
        h, bump, owner, art = self.height_grid(xs, zs)
        # Lambertian shading from the height-field normals (up-positive heights: n ~ (-h_x, 1, -h_z))
        hz, hx = np.gradient(h, dx)
        el, az = np.radians(self.lighting["sun_elevation_deg"]), np.radians(self.lighting["sun_azimuth_deg"])
        # direction towards the sun, horizontal part (x, z) and vertical (up) part
        sx, sz, sup = np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)
        ndots = (-hx * sx - hz * sz + sup) / np.sqrt(1.0 + hx * hx + hz * hz)
        shadow = self._cast_shadow(h, sx / np.cos(el), sz / np.cos(el), np.tan(el))
        diffuse = np.clip(ndots, 0.0, None) * shadow
        amb = cfg.ambient
        # sky light: reduced in concavities next to artifacts (contact darkening)
        mask = np.clip(bump / 0.004, 0.0, 1.0).astype(np.float32)
        # contact darkening: the crevice around an artifact's base gets little light of either kind
        near = cv2.GaussianBlur(mask, (0, 0), 0.010 / dx)
        occl = 1.0 - cfg.contact_darkening * np.clip(2.0 * (near - mask), 0.0, 1.0)
        shade = occl * (amb + (1.0 - amb) * diffuse) / (amb + (1.0 - amb) * sup)
        # macro albedo variation per type
        mo = self.macro_noise.octaves(xs, zs)
        Xg, Zg = np.meshgrid(xs, zs)
        macro = np.zeros_like(h)
        for ti, w in self.type_weights(Xg, Zg).items():
            look = TERRAIN_LOOKS[self.types[ti]]
            macro += w * look.macro * (0.8 * mo[0] + 0.5 * mo[1])
        macro = np.exp(macro)
        # artifact albedo (premultiplied by the mask), one colour per artifact
        art_rgb = np.zeros(h.shape + (3,), np.float32)
        if len(art):
            cols = np.array([(STONE_LOOK if k == "stone" else ROOT_LOOK).tint for k in art.kind], np.float32)
            cols *= art.brightness[:, None].astype(np.float32)
            sel = owner >= 0
            art_rgb[sel] = cols[owner[sel]] * mask[sel, None]
        crop = slice(pad, pad + self.nz_tile)
        chans = [shade, mask, macro] + [art_rgb[..., c] for c in range(3)]
        chans = [np.ascontiguousarray(c[crop], dtype=np.float32) for c in chans]
        return TileMaps(z0=t * self.T, height=np.ascontiguousarray(h[crop], dtype=np.float32), channels=chans)

    def _cast_shadow(self, h, ux, uz, tan_el):
        """Soft cast shadow (1 lit, 0 shadowed): march towards the sun over the height grid."""
        dx = self.dx
        rng_h = float(h.max() - h.min())
        reach = rng_h / max(tan_el, 1e-3)
        n = int(min(np.ceil(reach / dx), 80))
        lit = np.ones(h.shape, np.float32)
        if n < 1:
            return lit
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
