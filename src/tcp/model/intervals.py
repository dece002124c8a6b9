"""Intervals that respect the dependence between test rows (issue 14, item 2).

Rows of a traversability data set are far from independent: both ROI rows of a frame share one target,
adjacent frames' motion windows overlap and terrain patches run several metres. An interval that resamples
rows treats 2,592 correlated rows as 2,592 independent ones and is far too narrow. Here the resampling unit
is a contiguous *distance block* (default 10 m, the ``blocked`` split's blocks) and blocks are resampled
within their run (a stratified block bootstrap), never rows or single frames.

Every statistic is a row-weighted ratio estimator: block ``b`` contributes the sum ``S_b`` of its rows'
losses and its row count ``N_b``; with block weights ``w`` the statistic is ``sum(w S) / sum(w N)`` (then a
square root for an RMSE). With every weight 1 it equals the plain row-level metric exactly, so the point
estimate is the metric the report already prints. One matrix of replicate weights ``(B, n_blocks)`` is
shared by every statistic of a :class:`BlockBootstrap`, so differences and ratios of two models are paired
(computed from the same resampled blocks) and ``sqrt(MSE_a) - sqrt(MSE_b)`` is recomputed in each replicate.

The replicate weights and the interval
--------------------------------------
The textbook stratified bootstrap draws ``m_h`` blocks with replacement from a stratum of ``m_h`` blocks
(``method="naive"``). Its variance for a stratum mean is ``(m_h - 1) / m_h`` times the unbiased one: 6 %
too small with 17 blocks per run (the default data: 4 runs of 162 m) but 20-25 % too small with 4-5 (the
``by_run`` evidence: 16 runs of 40 m). The default, ``method="rescaled"``, is the rescaling bootstrap of
Rao & Wu (1988) with ``m_h - 1`` draws per stratum, the form used for survey replicate weights (Rao, Wu &
Yue 1992): each stratum draws ``m_h - 1`` of its blocks with replacement and every drawn block gets weight
``m_h / (m_h - 1)`` per draw. A stratum's total weight stays ``m_h`` and, for a linear statistic, the
bootstrap variance equals the unbiased stratified variance estimator. A stratum of one block keeps weight 1
in every replicate (it has no within-stratum variance to estimate) and adds nothing to the width.

The interval is the percentile interval of the replicates at an *expanded* level (``interval="expanded"``,
:func:`expanded_level`; Hesterberg 2015): the level whose normal quantile is the t quantile for the
``sum_h (m_h - 1)`` degrees of freedom of the blocks, so that few blocks give a t interval's width
(0.9543 instead of 0.95 for 64 degrees of freedom, 0.9707 for 12).

Measured in the coverage study of ``tests/test_intervals.py`` (seeded synthetic data shaped like ours: two
rows per frame, errors with an AR(1) dependence of 2 m e-folding length along distance, a per-run effect,
two predictors of equal expected loss), the nominal 95 % interval of ``sqrt(MSE_a) - sqrt(MSE_b)`` with
10 m blocks covered 0.936 on the default data and 0.939 on the by_run data; naive weights with a plain
percentile interval covered 0.918 and 0.900. The blocks are taken as independent, so dependence that
crosses a block boundary is missed and the interval is too narrow when the errors stay correlated over a
good part of a block: with a 4 m AR(1) 10 m blocks covered 0.93, with errors constant over the simulator's
terrain patches (4-12 m) 0.90, where 20 m blocks covered 0.925 (and 0.95 with the 2 m AR(1)). Choose the
block length above the distance over which a model's errors persist.

Intervals over fold values (one number per cross-validation fold) are :func:`nadeau_bengio_interval`.

References
----------
Rao, J. N. K. & Wu, C. F. J. (1988). Resampling inference with complex survey data. JASA 83, 231-241.
Rao, J. N. K., Wu, C. F. J. & Yue, K. (1992). Some recent work on resampling methods for complex surveys.
Survey Methodology 18, 209-217.
Hesterberg, T. C. (2015). What teachers should know about the bootstrap. The American Statistician 69, 371-386.
Kunsch, H. R. (1989). The jackknife and the bootstrap for general stationary observations. Ann. Stat. 17.
Nadeau, C. & Bengio, Y. (2003). Inference for the generalization error. Machine Learning 52, 239-281.
"""

from __future__ import annotations

import numpy as np

from tcp.core.contracts import INTERVAL_DEFAULTS as _DEFAULT  # intervals' defaults: 10 m blocks, 2000 replicates, ...

METHODS = ("rescaled", "naive")
INTERVALS = ("expanded", "percentile")


def _check_level(level) -> float:
    if not (isinstance(level, (int, float, np.floating)) and 0.0 < float(level) < 1.0):
        raise ValueError(f"level must lie in (0, 1), got {level!r}")
    return float(level)


def _vector(name, a, dtype=np.float64, n=None) -> np.ndarray:
    """``a`` as a 1-D finite array of ``dtype`` (of length ``n`` when given), else a one-line ValueError."""
    try:
        out = np.asarray(a, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be a 1-D array of numbers, got {type(a).__name__} ({e})") from None
    if out.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {out.shape}")
    if n is not None and out.shape[0] != n:
        raise ValueError(f"{name} has {out.shape[0]} rows, expected {n}")
    if out.dtype.kind == "f":
        bad = ~np.isfinite(out)
        if bad.any():
            raise ValueError(f"{name} holds {int(bad.sum())} non-finite value(s); first at index {int(np.argmax(bad))}")
    return out


def _mask(mask, n) -> np.ndarray:
    if mask is None:
        return np.ones(n, bool)
    m = np.asarray(mask)
    if m.dtype != bool:
        raise ValueError(f"mask must be a boolean array, got dtype {m.dtype}")
    if m.shape != (n,):
        raise ValueError(f"mask must have shape ({n},), got {m.shape}")
    return m


def distance_blocks(run, s, block_length=_DEFAULT.block_length) -> tuple[np.ndarray, np.ndarray]:
    """Contiguous distance blocks of rows, numbered run by run.

    A row's block is ``floor(s / block_length)`` within its run; only blocks that hold a row are numbered.
    Both rows of a frame share ``s``, so a block never splits a frame, and a block never spans two runs.

    Parameters
    ----------
    run : (n,) array_like of str (or any hashable that ``str`` spells uniquely)
        The run of each row.
    s : (n,) array_like of float
        Travelled distance of each row within its run, metres.
    block_length : float
        Block length, metres (> 0).

    Returns
    -------
    block_id : (n,) int64
        Block of each row, in ``[0, n_blocks)``, ordered by run (sorted names) then distance.
    block_stratum : (n_blocks,) int64
        The run of each block, as an index into the sorted distinct run names.

    Examples
    --------
    >>> b, st = distance_blocks(["a", "a", "a", "b"], [0.0, 9.5, 10.0, 3.0])
    >>> b.tolist(), st.tolist()
    ([0, 0, 1, 2], [0, 0, 1])
    """
    if not (isinstance(block_length, (int, float, np.number)) and np.isfinite(block_length) and block_length > 0):
        raise ValueError(f"block_length must be a finite number > 0 (metres), got {block_length!r}")
    run = np.asarray(run)
    if run.ndim != 1:
        raise ValueError(f"run must be 1-D, got shape {run.shape}")
    s = _vector("s", s, n=run.shape[0])
    if not run.size:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    _, run_idx = np.unique(run if run.dtype.kind == "U" else run.astype(str), return_inverse=True)
    k = np.floor(s / float(block_length)).astype(np.int64)
    k -= k.min()
    span = int(k.max()) + 1
    keys, block_id = np.unique(run_idx.astype(np.int64).ravel() * span + k, return_inverse=True)
    return block_id.astype(np.int64).ravel(), (keys // span).astype(np.int64)


def bootstrap_counts(
    block_stratum, replicates=_DEFAULT.replicates, seed=_DEFAULT.seed, method="rescaled"
) -> np.ndarray:
    """Replicate weights of a stratified block bootstrap.

    Parameters
    ----------
    block_stratum : (n_blocks,) array_like of int
        The stratum (run) of each block.
    replicates : int
        Number of bootstrap replicates B (>= 1).
    seed : int
        Seed of ``numpy.random.default_rng``.
    method : {"rescaled", "naive"}
        ``"naive"``: in each replicate and stratum, as many blocks as the stratum has are drawn with
        replacement from it; a weight is the number of times a block was drawn. ``"rescaled"`` (default):
        ``m_h - 1`` draws from a stratum of ``m_h`` blocks, each weighted ``m_h / (m_h - 1)`` (Rao & Wu 1988;
        see the module docstring for why); a one-block stratum keeps weight 1.

    Returns
    -------
    (B, n_blocks) float64
        Block weights; in every replicate the weights of a stratum sum to its block count.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if isinstance(replicates, bool) or not isinstance(replicates, (int, np.integer)) or replicates < 1:
        raise ValueError(f"replicates must be an integer >= 1, got {replicates!r}")
    strata = _vector("block_stratum", block_stratum, dtype=np.int64)
    b, nb = int(replicates), strata.size
    order = np.argsort(strata, kind="stable")  # blocks grouped by stratum
    _, first, m = np.unique(strata[order], return_index=True, return_counts=True)
    if method == "naive":
        draws, scale = m, np.ones(m.size)
    else:  # a one-block stratum is drawn once, weight 1
        draws, scale = np.maximum(m - 1, 1), np.where(m > 1, m / np.maximum(m - 1, 1), 1.0)
    slot = np.repeat(np.arange(m.size), draws)  # the stratum of each draw
    rng, offset = np.random.default_rng(seed), np.empty((b, slot.size), np.int64)
    for size in np.unique(m[slot]):  # one draw per distinct stratum size (few): integers() with a scalar bound
        cols = np.flatnonzero(m[slot] == size)
        offset[:, cols] = rng.integers(0, int(size), size=(b, cols.size))
    pick = order[first[slot] + offset]
    counts = np.bincount((pick + nb * np.arange(b)[:, None]).ravel(), minlength=b * nb).reshape(b, nb)
    block_scale = np.empty(nb)
    block_scale[order] = np.repeat(scale, m)
    return counts * block_scale


def block_totals(values, block_id, n_blocks, mask=None) -> tuple[np.ndarray, np.ndarray]:
    """Per-block sum of ``values`` over the rows in ``mask`` and per-block row counts.

    Parameters
    ----------
    values : (n,) array_like of float
        Per-row values (e.g. squared errors), finite.
    block_id : (n,) array_like of int
        Block of each row, in ``[0, n_blocks)``.
    n_blocks : int
    mask : (n,) bool, optional
        Rows to count (default all).

    Returns
    -------
    sums : (n_blocks,) float64
    counts : (n_blocks,) float64
    """
    block_id = _vector("block_id", block_id, dtype=np.int64)
    values = _vector("values", values, n=block_id.size)
    if block_id.size and (block_id.min() < 0 or block_id.max() >= n_blocks):
        raise ValueError(f"block_id must lie in [0, {n_blocks}), got values in [{block_id.min()}, {block_id.max()}]")
    m = _mask(mask, block_id.size)
    sums = np.bincount(block_id[m], weights=values[m], minlength=n_blocks).astype(np.float64)
    counts = np.bincount(block_id[m], minlength=n_blocks).astype(np.float64)
    return sums, counts


def percentile_interval(replicates, level=_DEFAULT.level) -> tuple[float, float]:
    """Central ``level`` percentile interval of bootstrap replicates (``numpy.quantile``, linear).

    Non-finite replicates (e.g. one whose resampled blocks hold no row of a class) are left out; ``(nan,
    nan)`` when no replicate is finite.
    """
    level = _check_level(level)
    r = np.asarray(replicates, dtype=np.float64)
    if r.ndim != 1:
        raise ValueError(f"replicates must be 1-D (B,), got shape {r.shape}")
    r = r[np.isfinite(r)]
    if not r.size:
        return float("nan"), float("nan")
    lo, hi = np.quantile(r, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def expanded_level(level, df) -> float:
    """The level whose normal quantile equals the t quantile of ``level`` with ``df`` degrees of freedom.

    ``2 Phi(t_df^-1((1 + level) / 2)) - 1``: a percentile interval at this level is as much wider than the
    normal one as a t interval is (the expanded percentile interval of Hesterberg 2015, without its
    ``sqrt(n / (n - 1))`` factor, which the rescaled replicate weights already carry). It tends to
    ``level`` as ``df`` grows: 0.9543 for 64 degrees of freedom, 0.9707 for 12; at most ``1 - 1e-12`` (the
    replicates' whole range) where it would round to 1 (``df = 1`` at level 0.95).
    """
    from scipy import stats  # deferred: scipy.stats takes ~0.5 s to import, and tcp predict loads this module

    level = _check_level(level)
    if not (isinstance(df, (int, float, np.number)) and df >= 1):
        raise ValueError(f"df must be a number >= 1, got {df!r}")
    expanded = float(2.0 * stats.norm.cdf(stats.t.ppf((1.0 + level) / 2.0, df)) - 1.0)
    # with very few degrees of freedom the t quantile's normal level rounds to 1: the interval is then the
    # replicates' whole range (the widest percentile interval there is), never an error
    return min(expanded, 1.0 - 1e-12)


def nadeau_bengio_interval(values, n_test, n_train, level=_DEFAULT.level) -> tuple[float, float, float]:
    """Mean of fold values with the corrected resampled-t interval of Nadeau & Bengio (2003).

    ``var = (1/J + n_test/n_train) s^2`` with ``s^2`` the sample variance (ddof 1) of the J fold values
    (J = k * repeats) and a t distribution with J - 1 degrees of freedom: the folds share training data,
    so repeats never count as independent beyond the correction.

    Parameters
    ----------
    values : (J,) array_like of float
        One value per fold (finite).
    n_test, n_train : float
        Test and training set sizes of one fold (> 0).
    level : float
        In (0, 1).

    Returns
    -------
    (mean, lo, hi)
        ``lo`` and ``hi`` are NaN when J < 2; all three NaN when J = 0.
    """
    from scipy import stats  # deferred: scipy.stats takes ~0.5 s to import, and tcp predict loads this module

    level = _check_level(level)
    v = _vector("values", values)
    for name, x in (("n_test", n_test), ("n_train", n_train)):
        if not (isinstance(x, (int, float, np.number)) and np.isfinite(x) and x > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {x!r}")
    j = v.size
    mean = float(v.mean()) if j else float("nan")
    if j < 2:
        return mean, float("nan"), float("nan")
    se = np.sqrt((1.0 / j + float(n_test) / float(n_train)) * v.var(ddof=1))
    half = float(stats.t.ppf((1 + level) / 2, j - 1) * se)
    return mean, mean - half, mean + half


class BlockBootstrap:
    """Intervals over resampled distance blocks, with one set of replicate weights shared by every
    statistic (so that differences and ratios of two models are paired).

    Parameters
    ----------
    block_id : (n,) array_like of int
        Block of each row (:func:`distance_blocks`).
    block_stratum : (n_blocks,) array_like of int
        Stratum (run) of each block.
    replicates : int
        Bootstrap replicates B.
    seed : int
    level : float
        Interval level in (0, 1).
    method : {"rescaled", "naive"}
        Replicate weights, :func:`bootstrap_counts`.
    interval : {"expanded", "percentile"}
        ``"percentile"``: the central ``level`` percentile interval of the replicates. ``"expanded"``
        (default): the percentile interval at the level :func:`expanded_level` gives for the degrees of
        freedom of the blocks that hold a row of the statistic (``sum_h (m_h - 1)``), so that a small number
        of blocks gets a t quantile's width rather than a normal one's (Hesterberg 2015).

    Attributes
    ----------
    counts : (B, n_blocks) float64
        The replicate weights.

    Notes
    -----
    Each statistic is ``(point, lo, hi)``: the plain row-level metric over the rows in ``mask`` and the
    interval of its replicates (NaN-aware: a replicate whose blocks hold no masked row is left out). An
    empty mask gives NaN throughout; so does the interval when no stratum has two blocks holding a masked
    row (no degree of freedom: nothing to estimate a variance from).
    """

    def __init__(
        self,
        block_id,
        block_stratum,
        replicates=_DEFAULT.replicates,
        seed=_DEFAULT.seed,
        level=_DEFAULT.level,
        method="rescaled",
        interval="expanded",
    ):
        self.level = _check_level(level)
        if interval not in INTERVALS:
            raise ValueError(f"interval must be one of {', '.join(INTERVALS)}, got {interval!r}")
        self.interval = interval
        self.block_stratum = _vector("block_stratum", block_stratum, dtype=np.int64)
        self.n_blocks = self.block_stratum.size
        self.block_id = _vector("block_id", block_id, dtype=np.int64)
        if self.block_id.size and (self.block_id.min() < 0 or self.block_id.max() >= self.n_blocks):
            raise ValueError(
                f"block_id must lie in [0, {self.n_blocks}) (one entry of block_stratum per block), "
                f"got values in [{self.block_id.min()}, {self.block_id.max()}]"
            )
        self.n = self.block_id.size
        self.method = method
        self.counts = bootstrap_counts(self.block_stratum, replicates, seed, method)

    @classmethod
    def from_rows(
        cls,
        run,
        s,
        block_length=_DEFAULT.block_length,
        replicates=_DEFAULT.replicates,
        seed=_DEFAULT.seed,
        level=_DEFAULT.level,
        method="rescaled",
        interval="expanded",
    ):
        """Blocks from each row's run and distance (:func:`distance_blocks`)."""
        block_id, block_stratum = distance_blocks(run, s, block_length)
        return cls(
            block_id, block_stratum, replicates=replicates, seed=seed, level=level, method=method, interval=interval
        )

    # building blocks

    def degrees_of_freedom(self, mask=None) -> int:
        """``sum_h (m_h - 1)`` over strata, ``m_h`` the blocks of stratum h holding a row in ``mask``."""
        return self._df(np.bincount(self.block_id[_mask(mask, self.n)], minlength=self.n_blocks))

    def _df(self, counts):
        _, per = np.unique(self.block_stratum[np.asarray(counts) > 0], return_counts=True)
        return int(np.maximum(per - 1, 0).sum())

    def _mean(self, values, mask):
        """(point, (B,) replicates, degrees of freedom) of ``sum(w S) / sum(w N)``; NaN where sum(w N) = 0."""
        sums, counts = block_totals(values, self.block_id, self.n_blocks, mask)
        total = counts.sum()
        point = sums.sum() / total if total > 0 else np.nan
        num, den = self.counts @ sums, self.counts @ counts
        reps = np.full(num.shape, np.nan)
        np.divide(num, den, out=reps, where=den > 0)
        return float(point), reps, self._df(counts)

    def _sq_err(self, y, mean):
        y = _vector("y", y, n=self.n)
        return (y - _vector("mean", mean, n=self.n)) ** 2

    def _result(self, point, reps, df):
        if not np.isfinite(point) or df < 1:
            return float(point), float("nan"), float("nan")
        level = expanded_level(self.level, df) if self.interval == "expanded" else self.level
        return (float(point), *percentile_interval(reps, level))

    def replicates(self, values, mask=None) -> np.ndarray:
        """(B,) replicates of the mean of ``values`` over the rows in ``mask`` (ratio estimator)."""
        return self._mean(_vector("values", values, n=self.n), mask)[1]

    # statistics

    def mean(self, values, mask=None) -> tuple[float, float, float]:
        """Mean of per-row ``values`` (e.g. a loss) over the rows in ``mask``: (point, lo, hi)."""
        return self._result(*self._mean(_vector("values", values, n=self.n), mask))

    def rmse(self, y, mean, mask=None) -> tuple[float, float, float]:
        """``sqrt(mean((y - mean)^2))`` over the rows in ``mask``: (point, lo, hi)."""
        point, reps, df = self._mean(self._sq_err(y, mean), mask)
        return self._result(np.sqrt(point), np.sqrt(reps), df)

    def rmse_difference(self, y, mean_a, mean_b, mask=None) -> tuple[float, float, float]:
        """``sqrt(MSE_a) - sqrt(MSE_b)`` of two predictions of the same rows, recomputed in each replicate."""
        pa, ra, df = self._mean(self._sq_err(y, mean_a), mask)
        pb, rb, _ = self._mean(self._sq_err(y, mean_b), mask)
        return self._result(np.sqrt(pa) - np.sqrt(pb), np.sqrt(ra) - np.sqrt(rb), df)

    def mean_difference(self, values_a, values_b, mask=None) -> tuple[float, float, float]:
        """Mean of ``values_a`` minus mean of ``values_b`` over the same rows (e.g. NLPD_a - NLPD_b)."""
        a = _vector("values_a", values_a, n=self.n)
        return self._result(*self._mean(a - _vector("values_b", values_b, n=self.n), mask))

    def skill(self, y, mean, mean_ref, mask=None) -> tuple[float, float, float]:
        """Skill score ``1 - MSE / MSE_ref`` against a reference prediction, recomputed in each replicate."""
        p, r, df = self._mean(self._sq_err(y, mean), mask)
        p_ref, r_ref, _ = self._mean(self._sq_err(y, mean_ref), mask)
        with np.errstate(divide="ignore", invalid="ignore"):
            return self._result(1.0 - p / p_ref if p_ref > 0 else np.nan, 1.0 - r / r_ref, df)
