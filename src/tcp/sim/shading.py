"""Shading kernels of the terrain tiles (:meth:`tcp.sim.terrain.TerrainWorld.tile`): the cast shadow, the
Lambertian shade from the height-field normals and the contact darkening around the artifacts.

Each computes only the output rows a tile keeps (its crop of the padded grid) and only where its value can
differ from the trivial one, with the very float operations, in the same order, of the whole-grid formula it
stands for: the tile maps are bit-identical to those formulas (``tests/test_sim_identity.py``).
"""

from __future__ import annotations

import cv2
import numpy as np

from tcp.sim.noise import Workspace

_SPARSE_SHARE = 0.04  # below this share (of the output cells) of sources, the shadow march updates cell by cell
_ROWS_PER_CHUNK = 32  # rows of the shade computed together (in work arrays that stay in cache)


def cast_shadow(h, rows: slice, dx: float, ux: float, uz: float, tan_el: float, work=None) -> np.ndarray:
    """Soft cast shadow (1 lit, 0 shadowed) on rows ``rows`` of the height grid ``h`` (float64, up positive):
    march towards the sun, ``(ux, uz)`` cells per step, over the whole grid.

    At step k a cell is shadowed by ``e = (h_src - h_dst) - c_k`` (float32) where positive. A source with
    ``h_src - min(h_dst) <= c_k`` (float32) gives ``e <= 0`` to every cell (rounding is monotone), and c_k grows
    with k, so once few sources are left only the cells they reach are updated.

    Returns
    -------
    (rows, W) float32 array (an array of ``work``, a :class:`tcp.sim.noise.Workspace`, when given)
    """
    work = Workspace() if work is None else work
    H, W = h.shape
    r0, r1 = rows.start, rows.stop
    rng_h = float(h.max() - h.min())
    reach = rng_h / max(tan_el, 1e-3)
    n = int(min(np.ceil(reach / dx), 80))
    if n < 1:
        return np.ones((r1 - r0, W), np.float32)
    excess = work.get("excess", (r1 - r0, W), np.float32)
    excess.fill(0.0)
    hf = work.get("hf", h.shape, np.float32)
    np.copyto(hf, h, casting="same_kind")
    rise = np.subtract(hf, hf[r0:r1].min(), out=work.get("rise", h.shape, np.float32))  # the most a source
    # stands above any cell of the rows
    step = work.get("step", excess.shape, np.float32)
    sample = rise[::4, ::4]  # estimates how many sources are left (it only chooses how the exact step runs)
    sources = None  # (row, column, height, rise) of the sources that may still shadow a cell
    for k in range(1, n + 1):
        oz, ox = int(round(k * uz)), int(round(k * ux))
        dist = dx * np.hypot(oz, ox)
        if abs(oz) >= H or abs(ox) >= W:
            break
        c = np.float32(dist * tan_el)
        if sources is None and np.count_nonzero(sample > c) * 16 < _SPARSE_SHARE * excess.size:
            at = np.flatnonzero(rise > c).astype(_index_type(hf.size))
            sr, sc = np.divmod(at, at.dtype.type(W))
            sources = (sr, sc, hf.ravel()[at], rise.ravel()[at])
        if sources is None:
            _shadow_step_dense(hf, excess, r0, r1, oz, ox, c, step)
        else:
            keep = sources[3] > c
            sources = tuple(a[keep] for a in sources)
            _shadow_step_sparse(hf, excess, r0, r1, oz, ox, c, sources)
    np.divide(excess, 0.003, out=excess)
    np.subtract(1.0, excess, out=excess)
    return np.clip(excess, 0.0, 1.0, out=excess)  # clip(1 - excess / 0.003, 0, 1)


def _index_type(n: int):
    """The smallest of int32 and int64 that indexes n cells."""
    return np.int32 if n < 2**31 else np.int64


def _shadow_step_dense(hf, excess, r0: int, r1: int, oz: int, ox: int, c, step) -> None:
    """One march step on every cell of rows r0..r1 whose source (oz, ox) cells away lies on the grid (``step``:
    a work array of the rows' shape)."""
    H, W = hf.shape
    d0, d1 = max(-oz, 0, r0), min(H + min(-oz, 0), r1)
    c0, c1 = max(-ox, 0), W + min(-ox, 0)
    if d1 <= d0:
        return
    src = hf[d0 + oz : d1 + oz, c0 + ox : c1 + ox]
    e = np.subtract(src, hf[d0:d1, c0:c1], out=step[: d1 - d0, : c1 - c0])
    e -= c  # src - dst - c
    ex = excess[d0 - r0 : d1 - r0, c0:c1]
    np.maximum(ex, e, out=ex)


def _shadow_step_sparse(hf, excess, r0: int, r1: int, oz: int, ox: int, c, sources) -> None:
    """One march step on the cells of rows r0..r1 reached from ``sources`` (rows, columns, heights, rises)."""
    W = hf.shape[1]
    sr, sc, sh, _ = sources
    i = sr.dtype.type
    dr, dc = sr - i(oz), sc - i(ox)
    ok = (dr >= r0) & (dr < r1) & (dc >= 0) & (dc < W)
    if not ok.all():
        sh, dr, dc = sh[ok], dr[ok], dc[ok]
    dst = dr * i(W) + dc
    e = sh - hf.ravel()[dst] - c
    at = dst - i(r0 * W)
    ex = excess.ravel()
    ex[at] = np.maximum(ex[at], e)


def lambert_shade(h, rows: slice, dx: float, sun, ambient: float, shadow, occl, work=None) -> np.ndarray:
    """The shade of rows ``rows`` of the height grid ``h``: the sun's Lambertian term from the normals
    (-h_x, 1, -h_z) (central differences along z, ``np.gradient`` along x), times the cast shadow, plus the sky
    light, times the contact occlusion, relative to flat lit ground. ``sun``: (sx, sz, sup), the direction
    towards the sun; ``shadow``, ``occl``: (rows, W) float32. Returns (rows, W) float32.

    The whole-grid formula ``occl * (amb + (1 - amb) * clip(ndots, 0) * shadow) / (amb + (1 - amb) * sup)``,
    ``ndots = (-hx * sx - hz * sz + sup) / sqrt(1 + hx * hx + hz * hz)``, a few rows at a time in place: each
    step is one of its operations (reordered only where exact: -a - b is -(a + b), a * b is b * a)."""
    sx, sz, sup = sun
    amb = ambient
    work = Workspace() if work is None else work
    W = h.shape[1]
    out = np.empty((rows.stop - rows.start, W), np.float32)
    den = amb + (1.0 - amb) * sup
    bufs = [work.get(f"shade{i}", (_ROWS_PER_CHUNK, W)) for i in range(4)]
    for a in range(rows.start, rows.stop, _ROWS_PER_CHUNK):
        b = min(a + _ROWS_PER_CHUNK, rows.stop)
        num, den2, hz, hx = (x[: b - a] for x in bufs)
        np.subtract(h[a + 1 : b + 1], h[a - 1 : b - 1], out=hz)
        hz /= 2.0 * dx
        _gradient_x(h[a:b], dx, hx)
        np.multiply(hx, sx, out=num)
        num += np.multiply(hz, sz, out=den2)
        np.subtract(sup, num, out=num)  # -hx * sx - hz * sz + sup
        np.multiply(hx, hx, out=den2)
        den2 += 1.0
        den2 += np.multiply(hz, hz, out=hz)
        num /= np.sqrt(den2, out=den2)  # ndots
        i, j = a - rows.start, b - rows.start
        np.clip(num, 0.0, None, out=num)
        num *= shadow[i:j]  # diffuse
        num *= 1.0 - amb
        num += amb
        num *= occl[i:j]
        num /= den
        out[i:j] = num
    return out


def _gradient_x(f, dx: float, out) -> None:
    """``np.gradient(f, dx, axis=1)`` into ``out``: central differences inside, one-sided at the two edges."""
    np.subtract(f[:, 2:], f[:, :-2], out=out[:, 1:-1])
    out[:, 1:-1] /= 2.0 * dx
    np.subtract(f[:, 1], f[:, 0], out=out[:, 0])
    out[:, 0] /= dx
    np.subtract(f[:, -1], f[:, -2], out=out[:, -1])
    out[:, -1] /= dx


def _blur_radius(sigma: float) -> int:
    """Half the kernel size OpenCV's GaussianBlur takes for a float image and ksize (0, 0)."""
    return (int(round(sigma * 4 * 2 + 1)) | 1) // 2


def blurred_near(mask, boxes, sigma: float, out=None) -> np.ndarray:
    """``cv2.GaussianBlur(mask, (0, 0), sigma)`` where ``mask`` (float32) is 0 outside ``boxes`` ((j0, j1, i0,
    i1) row and column ranges).

    The rows of each box are blurred, full width (OpenCV's sums at a column depend on where it falls in the
    SIMD lanes of a row), in a band reaching twice the kernel radius beyond them; the rows whose kernel stays
    inside the band (or meets the image border where the band does) are kept: there the sums are those of
    the whole image. Farther from every box the blur is 0."""
    H = mask.shape[0]
    near = np.zeros_like(mask) if out is None else out
    near.fill(0.0)
    r = _blur_radius(sigma)
    for a, b in _merged((max(j0 - 2 * r - 1, 0), min(j1 + 2 * r + 1, H)) for j0, j1, _, _ in boxes):
        band = cv2.GaussianBlur(mask[a:b], (0, 0), sigma)
        ka, kb = (0 if a == 0 else r), (b - a if b == H else b - a - r)
        near[a + ka : a + kb] = band[ka:kb]
    return near


def _merged(ranges) -> list:
    """Overlapping or touching (start, stop) ranges merged, sorted."""
    out: list = []
    for a, b in sorted(ranges):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        elif b > a:
            out.append((a, b))
    return out
