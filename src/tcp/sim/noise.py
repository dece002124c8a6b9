"""Lattice noise of the terrain (:mod:`tcp.sim.terrain`): Catmull-Rom interpolation of Gaussian lattice
values drawn in blocks of lattice rows, a pure function of the seed and the world coordinates.

The interpolation is two sparse products (along z, then along x) with scipy's CSR kernel; their sums are
the ones the simulator's data sets were made with (``tests/test_sim_identity.py``)."""

from __future__ import annotations

import cv2
import numpy as np
from scipy import sparse

try:  # scipy's own CSR x dense kernel, called with a reused result array
    from scipy.sparse._sparsetools import csr_matvecs as _csr_matvecs
except ImportError:  # pragma: no cover
    _csr_matvecs = None

_BLOCK_OFFSET = 1 << 20  # keeps block indices of negative z non-negative for SeedSequence
_BLOCK_CACHE_BYTES = 96 << 20  # lattice blocks kept per LatticeNoise: a default run's (both wheels, then the tiles)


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
    # four entries per row, in column order (the order the products are summed in)
    indptr = np.arange(0, 4 * len(coords) + 1, 4, dtype=np.int32)
    return sparse.csr_matrix((w.ravel(), cols.ravel().astype(np.int32), indptr), shape=(len(coords), n_nodes))


def transposed(a, out=None):
    """``a.T`` (2-D) as a C-ordered copy, into ``out`` when given (OpenCV's blocked transpose: a plain copy)."""
    if min(a.shape) <= 1:
        if out is None:
            return np.ascontiguousarray(a.T)
        out[...] = a.T
        return out
    return cv2.transpose(a) if out is None else cv2.transpose(a, dst=out)


def sparse_times(W, X, out):
    """``W @ X`` (W a CSR matrix, X a C-ordered float64 array) into ``out``: the same sums (scipy's own kernel,
    csr_matvecs, from a zeroed result), without a fresh result array per product (a fresh large array costs
    its pages on first write)."""
    out.fill(0.0)
    if _csr_matvecs is None:  # pragma: no cover - scipy without its sparsetools kernels
        out += W @ X
        return out
    _csr_matvecs(W.shape[0], W.shape[1], X.shape[1], W.indptr, W.indices, W.data, X.ravel(), out.ravel())
    return out


class Workspace:
    """Named work arrays reused from call to call (a shape or dtype change allocates anew)."""

    def __init__(self) -> None:
        self._arrays: dict = {}

    def get(self, name: str, shape, dtype=np.float64) -> np.ndarray:
        a = self._arrays.get(name)
        if a is None or a.shape != tuple(shape) or a.dtype != dtype:
            a = self._arrays[name] = np.empty(shape, dtype)
        return a


class LatticeNoise:
    """Octaves of lattice noise, a pure function of world (x, z), drawn lazily in blocks of lattice rows."""

    def __init__(self, seed_parts, spacings, x_extent, block_length) -> None:
        self.seed_parts = [int(s) for s in seed_parts]
        self.spacings = [float(s) for s in spacings]
        self.nx = [int(np.ceil(x_extent / L)) + 4 for L in self.spacings]  # nodes -nx..nx
        self.rows = [max(1, int(np.ceil(block_length / L))) for L in self.spacings]
        self._blocks: dict = {}
        self._block_bytes = 0
        self._x_weights: dict = {}
        self._work = Workspace()  # the octaves' float64 and float32 sums along x, reused call to call

    def _block(self, k, b):
        key = (k, b)
        if key not in self._blocks:
            rng = np.random.default_rng(self.seed_parts + [k, b + _BLOCK_OFFSET])
            self._blocks[key] = rng.standard_normal((self.rows[k], 2 * self.nx[k] + 1)).astype(np.float32)
            self._block_bytes += self._blocks[key].nbytes
            while len(self._blocks) > 1 and self._block_bytes > _BLOCK_CACHE_BYTES:
                self._block_bytes -= self._blocks.pop(next(iter(self._blocks))).nbytes
        return self._blocks[key]

    def _x_matrix(self, k, xs):
        """Octave k's Catmull-Rom matrix from the lattice columns that ``xs`` needs, and those columns (a slice of
        the lattice's 2 nx + 1): cached per grid (a tile's x grid and a wheel's are the same all run long)."""
        key = (k, xs.tobytes())
        hit = self._x_weights.get(key)
        if hit is None:
            L, nx = self.spacings[k], self.nx[k]
            base = np.floor(xs / L)  # interpolation_matrix's nodes are base - 1 .. base + 2
            lo, hi = int(base.min()) - 1, int(base.max()) + 2
            if lo < -nx or hi > nx:
                raise ValueError(f"coordinates need lattice nodes {lo}..{hi}, have {-nx}..{nx}")
            hit = (interpolation_matrix(xs, L, lo, hi - lo + 1), slice(lo + nx, hi + nx + 1))
            if len(self._x_weights) >= 64:
                self._x_weights.pop(next(iter(self._x_weights)))
            self._x_weights[key] = hit
        return hit

    def lattice(self, k, jz0, jz1):
        """Lattice rows jz0..jz1-1 of octave k, all columns (nodes -nx..nx)."""
        R = self.rows[k]
        out = []
        for b in range(jz0 // R, (jz1 - 1) // R + 1):
            blk = self._block(k, b)
            lo, hi = max(jz0, b * R) - b * R, min(jz1, (b + 1) * R) - b * R
            out.append(blk[lo:hi])
        return np.concatenate(out, axis=0)

    def octaves(self, xs, zs, out=None):
        """List of (len(zs), len(xs)) float32 arrays (C order), one per octave, on the tensor grid zs x xs
        (written into the arrays of ``out`` when given).

        Each is interpolated along z, then along x, from the lattice columns that xs reaches only (the
        others get weight 0: leaving them out changes no sum)."""
        xs, zs = np.asarray(xs, np.float64), np.asarray(zs, np.float64)
        res = []
        for k, L in enumerate(self.spacings):
            jz0 = int(np.floor(zs.min() / L)) - 1
            jz1 = int(np.floor(zs.max() / L)) + 3
            lat = self.lattice(k, jz0, jz1)
            Wz = interpolation_matrix(zs, L, jz0, jz1 - jz0)
            Wx, cols = self._x_matrix(k, xs)
            a = Wz @ lat[:, cols]  # (nz, nodes)
            along_x = sparse_times(Wx, np.ascontiguousarray(a.T), self._work.get("x", (len(xs), len(zs))))
            single = self._work.get("x32", along_x.shape, np.float32)
            np.copyto(single, along_x, casting="same_kind")
            res.append(transposed(single, None if out is None else out[k]))
        return res
