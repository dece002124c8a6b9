"""Render camera frames of the simulated terrain (SPEC §9).

The camera is rigidly mounted on the body. The body pose at a frame is the robot origin (platform centre
on the ground, at (x, -heave, z)) plus a rotation ``rotation_pitch_roll(pitch, roll)`` about that origin
(the pivot), so a camera at ``C`` / ``R`` in the body's rest pose sits at ``O + Rb C`` with rotation
``Rb R`` in the world. ``pitch`` follows :func:`tcp.robot.camera.rotation_pitch_roll`: a positive pitch turns
the forward axis (0, 0, 1) into (0, -sin p, cos p), i.e. raises the nose (y points down).

Per pixel: the ray meets the heightfield (a ray march between the highest and lowest visible surface,
then secant refinement, run at 1/``intersect_downsample`` resolution and upsampled); the hit point's
shade (Lambertian with cast shadows), artifact albedo and terrain texture are sampled with bilinear
``cv2.remap``; linear radiance gets sensor noise and is encoded as sRGB uint8.
"""

from __future__ import annotations

import cv2
import numpy as np

from tcp.robot.camera import Calibration, rotation_pitch_roll
from tcp.sim.config import SimConfig
from tcp.sim.looks import STONE_LOOK, TERRAIN_LOOKS
from tcp.sim.photos import photo_texture, read_photo, texture_image
from tcp.sim.terrain import TerrainWorld


def _wrap_blur(a, sigma_x: float, sigma_y: float) -> np.ndarray:
    """Gaussian blur of a periodic image (OpenCV's blur has no wrap border): pad by wrapping, blur, crop."""
    px, py = int(np.ceil(3 * sigma_x)) + 1, int(np.ceil(3 * sigma_y)) + 1
    big = np.pad(a, ((py, py), (px, px)), mode="wrap")
    out = cv2.GaussianBlur(big, (0, 0), sigmaX=sigma_x, sigmaY=sigma_y)
    return np.ascontiguousarray(out[py:-py, px:-px])


def tile_texture(n: int = 512, tiles: int = 2, grout: float = 0.012, seed: int = 11) -> np.ndarray:
    """Square floor tiles (``tiles`` x ``tiles`` per image, seamless when repeated) with grout lines
    ``grout`` of the image width, a per-tile albedo and a fine glaze mottle; float32, mean 1."""
    rng = np.random.default_rng(seed)
    p = n // tiles
    factor = rng.uniform(0.9, 1.1, (tiles, tiles))
    img = np.kron(factor, np.ones((p, p))).astype(np.float32)
    img *= 1.0 + 0.05 * _wrap_blur(rng.standard_normal((n, n)).astype(np.float32), 1.5, 1.5)
    idx = np.arange(n)
    half = max(1.0, grout * n / 2.0)
    d = np.abs(((idx + p / 2) % p) - p / 2)  # distance to the nearest tile edge, pixels
    g = np.clip((d - half) / 1.5 + 0.5, 0.0, 1.0).astype(np.float32)  # 0 in the grout, 1 on the tile
    joint = np.minimum.outer(g, g)
    img = img * (0.55 + 0.45 * joint)
    return img


def plank_texture(n: int = 512, planks: int = 4, gap: float = 0.01, seed: int = 13) -> np.ndarray:
    """Wooden deck boards (``planks`` per image along v, seamless) with grain streaks along u, a per-board
    shade and dark gaps ``gap`` of the image width; float32, mean 1."""
    rng = np.random.default_rng(seed)
    p = n // planks
    noise = rng.standard_normal((n, n)).astype(np.float32)
    grain = _wrap_blur(noise, 24.0, 1.2)
    grain /= grain.std() + 1e-6
    u = np.arange(n, dtype=np.float32)
    rings = np.sin(2 * np.pi * (u[None, :] / n * 3.0) + 2.5 * grain)
    board = np.repeat(rng.uniform(0.85, 1.15, planks), p)[:, None].astype(np.float32)
    img = board * (1.0 + 0.10 * grain + 0.06 * rings)
    d = np.abs(((np.arange(n) + p / 2) % p) - p / 2)
    half = max(1.0, gap * n / 2.0)
    g = np.clip((d - half) / 1.5 + 0.5, 0.0, 1.0).astype(np.float32)[:, None]
    return (img * (0.4 + 0.6 * g)).astype(np.float32)


PROCEDURAL = {"tiles": tile_texture, "planks": plank_texture}


def _photo(name: str, rotate: bool) -> np.ndarray:
    """A texture image of mean 1: a scikit-image photo (gray) or a procedural texture of :data:`PROCEDURAL`."""
    import skimage.data

    img = PROCEDURAL[name]() if name in PROCEDURAL else getattr(skimage.data, name)()
    return texture_image(img, rotate)


def _srgb_lut(n=4096) -> np.ndarray:
    lin = np.linspace(0.0, 1.0, n)
    s = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(lin, 1 / 2.4) - 0.055)
    return np.round(np.clip(s, 0, 1) * 255).astype(np.uint8)


def camera_pose(cal: Calibration, x: float, z: float, heave: float, pitch: float, roll: float):
    """World camera centre (3,) and camera-to-world rotation (3, 3) for the body at this pose (see module doc)."""
    Rb = rotation_pitch_roll(pitch, roll)
    origin = np.array([x, -heave, z])
    return origin + Rb @ cal.C, Rb @ cal.R


class Renderer:
    """Renders frames of one :class:`TerrainWorld` through one calibration."""

    def __init__(self, cfg: SimConfig, cal: Calibration, world: TerrainWorld):
        if cal.distortion.size and np.any(cal.distortion != 0):
            raise ValueError("the simulator renders an undistorted pinhole camera; got distortion coefficients")
        self.cfg, self.cal, self.world = cfg, cal, world
        self.W, self.H = cal.width, cal.height
        n = max(1, int(cfg.intersect_downsample))
        self.n = n
        self.w_lo, self.h_lo = -(-self.W // n), -(-self.H // n)
        u = (np.arange(self.w_lo) + 0.5) * n - 0.5
        v = (np.arange(self.h_lo) + 0.5) * n - 0.5
        U, V = np.meshgrid(u, v)
        Kinv = np.linalg.inv(cal.K)
        rays = np.stack([U, V, np.ones_like(U)], -1) @ Kinv.T  # (h, w, 3), camera frame
        self.rays_cam_f32 = [np.ascontiguousarray(rays[..., i], dtype=np.float32) for i in range(3)]
        self.lut = _srgb_lut()
        self.tex, self.scale = {}, {}
        for name, look in list(TERRAIN_LOOKS.items()) + [("_stone", STONE_LOOK)]:
            self.tex[name] = cv2.copyMakeBorder(_photo(look.photo, look.rotate), 0, 1, 0, 1, cv2.BORDER_WRAP)
            self.scale[name] = look.scale
        self.angles = {name: 0.3 + 0.7 * i for i, name in enumerate(self.tex)}
        for i, name in enumerate(cfg.terrain_types):  # the user's photos replace their types' textures
            path = cfg.texture_file(i)
            if path is not None:
                tex = photo_texture(read_photo(path, f"sim.terrain_texture_files[{i}] ({name})"))
                self.tex[name] = cv2.copyMakeBorder(tex, 0, 1, 0, 1, cv2.BORDER_WRAP)
                # the mirrored tile is two photo widths wide: one photo width is texture_scale metres
                self.scale[name] = 2.0 * cfg.texture_scale(i)
        self.sky = np.array(cfg.sky_rgb, np.uint8)
        rng = np.random.default_rng([int(cfg.seed), 7919])
        self.noise_bank = [rng.standard_normal((self.H + 64, self.W + 64)).astype(np.float32) for _ in range(3)]

    # -- geometry --------------------------------------------------------------------------------
    def intersect(self, C, R, z_lo, height, dx, z_far):
        """Hit points X, Z and a validity mask on the low-resolution pixel grid, camera C / R over ``height``.

        The ray is marched from where it crosses the highest surface point of the map down to where it
        crosses the lowest, and the first crossing is refined by regula falsi. Rays that never come down,
        or meet the ground beyond ``z_far``, are invalid (sky)."""
        cfg = self.cfg
        rc = self.rays_cam_f32
        R32 = R.astype(np.float32)
        dxr = rc[0] * R32[0, 0] + rc[1] * R32[0, 1] + rc[2] * R32[0, 2]
        dyr = rc[0] * R32[1, 0] + rc[1] * R32[1, 1] + rc[2] * R32[1, 2]
        dzr = rc[0] * R32[2, 0] + rc[1] * R32[2, 1] + rc[2] * R32[2, 2]
        Cx, Cy, Cz = (np.float32(c) for c in C)
        hmax, hmin = float(height.max()), float(height.min())
        ok = dyr > 1e-6
        dy = np.where(ok, dyr, np.float32(1.0))
        inv_dy = np.float32(1.0) / dy
        s_top = np.maximum((-np.float32(hmax) - Cy) * inv_dy, np.float32(0.0))
        s_bot = (-np.float32(hmin) - Cy) * inv_dy
        ok &= (Cz - Cy * inv_dy * dzr) < np.float32(z_far)
        inv = np.float32(1.0 / dx)
        ax, bx = dxr * inv, np.float32((Cx + self.world.extent) / dx)
        az, bz = dzr * inv, np.float32((Cz - z_lo) / dx)

        def f(s):
            h = cv2.remap(height, s * ax + bx, s * az + bz, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            return Cy + s * dy + h  # >= 0: at or below the surface (y down, surface at y = -h)

        steps = int(np.clip(np.ceil((hmax - hmin) / 0.006), 1, max(1, cfg.march_steps)))
        # march: first k with f(s_k) >= 0 (k = 0: under the surface already at the top; k = steps: bottom)
        first = np.full(s_top.shape, steps, np.float32)
        found = f(s_top) >= 0
        first[found] = 0
        step = (s_bot - s_top) * np.float32(1.0 / steps)
        for k in range(1, steps):
            new = f(s_top + step * np.float32(k)) >= 0
            new &= ~found
            first[new] = k
            found |= new
        hi = s_top + step * first
        lo = np.maximum(hi - step, s_top)
        f_lo, f_hi = np.minimum(f(lo), np.float32(0.0)), np.maximum(f(hi), np.float32(0.0))
        s = hi
        for _ in range(3):  # regula falsi on [lo, hi], f(lo) <= 0 <= f(hi)
            den = f_hi - f_lo
            good = den > 1e-9
            s = np.where(good, hi - f_hi * (hi - lo) / np.where(good, den, np.float32(1.0)), hi)
            fs = f(s)
            below = fs >= 0
            hi, f_hi = np.where(below, s, hi), np.where(below, fs, f_hi)
            lo, f_lo = np.where(below, lo, s), np.where(below, f_lo, fs)
        return Cx + s * dxr, Cz + s * dzr, ok

    # -- frame -----------------------------------------------------------------------------------
    def render(self, x, z, heave, pitch, roll, frame_key=0) -> np.ndarray:
        """RGB uint8 (H, W, 3) frame for the robot origin at (x, z) with the body's heave, pitch and roll."""
        cfg, world, dx = self.cfg, self.world, self.world.dx
        C, R = camera_pose(self.cal, x, z, heave, pitch, roll)
        z_lo, height, chans, has_art = world.maps_for(z + cfg.view_near - 0.1, z + cfg.view_far)
        Xl, Zl, okl = self.intersect(C, R, z_lo, height, dx, z + cfg.view_far)
        size = (self.W, self.H)
        X = cv2.resize(Xl, size, interpolation=cv2.INTER_LINEAR)
        Z = cv2.resize(Zl, size, interpolation=cv2.INTER_LINEAR)
        ok = cv2.resize(okl.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
        inv = np.float32(1.0 / dx)
        mx = (X + np.float32(world.extent)) * inv
        my = (Z - np.float32(z_lo)) * inv

        def sample(a):
            return cv2.remap(a, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

        shade, mask, macro = (sample(c) for c in chans[:3])
        # ground: macro variation x (1 - artifact mask) x shade
        exposure = float(world.lighting["exposure"])
        gk = cv2.multiply(cv2.multiply(macro, np.float32(1.0) - mask), shade, scale=exposure)
        # terrain albedo: the visible types' tinted textures, blended (weights at low resolution)
        weights = world.type_weights(Xl, Zl)
        layers = []
        for ti, w in weights.items():
            look_t = TERRAIN_LOOKS[world.types[ti]]
            tex = self._texture(world.types[ti], X, Z)
            a = cv2.addWeighted(tex, look_t.contrast, tex, 0.0, 1.0 - look_t.contrast)
            if len(weights) > 1:
                a = cv2.multiply(a, cv2.resize(w, size, interpolation=cv2.INTER_LINEAR))
            layers.append((cv2.multiply(a, gk), look_t.tint))
        art = None
        if has_art:
            A = [sample(c) for c in chans[3:]]
            stex = self._texture("_stone", X, Z)
            st = cv2.addWeighted(
                stex,
                cfg.artifact_texture_contrast * exposure,
                stex,
                0.0,
                (1.0 - cfg.artifact_texture_contrast) * exposure,
            )
            st = cv2.multiply(st, shade)
            art = [cv2.multiply(A[c], st) for c in range(3)]
        rng = np.random.default_rng([int(cfg.seed), int(world.run_index), 104729, int(frame_key)])
        oy, ox = (int(v) for v in rng.integers(0, 64, 2))
        channels = []
        for c in range(3):
            rad: np.ndarray = self.noise_bank[c][oy : oy + self.H, ox : ox + self.W] * np.float32(cfg.sensor_noise)
            for g, tint in layers:
                rad = cv2.scaleAdd(g, float(tint[c]), rad)
            if art is not None:
                rad = cv2.add(rad, art[c])
            ch = self.encode_srgb(rad)
            ch[~ok] = self.sky[c]
            channels.append(ch)
        return cv2.merge(channels)

    @staticmethod
    def encode_srgb(lin):
        """Linear radiance (float32, 1 = white) -> sRGB uint8 (the power branch of the sRGB curve; values
        below its linear segment, 0.0031, are darker than the exact curve by at most 10 codes)."""
        np.clip(lin, 0.0, 1.0, out=lin)
        p = cv2.pow(lin, 1.0 / 2.4)
        return cv2.convertScaleAbs(p, alpha=1.055 * 255.0, beta=-0.055 * 255.0)

    def _texture(self, name, X, Z):
        """Photo texture (mean 1) at world points, world-locked, tiled every ``self.scale[name]`` metres
        along the texture's width (its height in proportion: square texels) and turned by a fixed angle per
        type so that its repetition is not aligned with the path."""
        tex = self.tex[name]  # (nv + 1, n + 1): one wrapped row and column for bilinear at the seam
        nv, n = tex.shape[0] - 1, tex.shape[1] - 1
        sc = self.scale[name]
        ang = self.angles[name]
        ca, sa = np.cos(ang), np.sin(ang)
        # subtract a multiple of the period (float64 scalars) so that the float32 maps stay small
        x0 = np.floor(float(X[-1, self.W // 2]) / sc) * sc
        z0 = np.floor(float(Z[-1, self.W // 2]) / sc) * sc
        k = n / sc
        Xr, Zr = X - np.float32(x0), Z - np.float32(z0)
        mu = cv2.addWeighted(Xr, k * ca, Zr, -k * sa, 0.0)
        mv = cv2.addWeighted(Xr, k * sa, Zr, k * ca, 0.0)
        for m, p in ((mu, n), (mv, nv)):  # wrap into [0, p) (cheaper than cv2's BORDER_WRAP)
            m -= np.floor(m * np.float32(1.0 / p)) * np.float32(p)
        return cv2.remap(tex, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
