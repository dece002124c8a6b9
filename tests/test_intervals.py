"""The interval machinery of issue 14 on its own (item 4): pure functions, no GP fits.

Unit tests check each function against a closed form or an oracle (numpy.quantile, scipy.stats.t, rows
duplicated by hand). The coverage study draws seeded synthetic data sets shaped like ours (runs of frames
every 0.5 m, two ROI rows per frame sharing the frame's target, errors correlated along distance and within a
frame, a per-run effect) with two predictors of equal expected loss, and checks that the block-bootstrap
interval of the RMSE difference covers zero at its nominal rate, that a row-level bootstrap on the same data
does not (so the study can tell), and that a planted difference of 0.02 g is found.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from scipy.signal import lfilter

from tcp.model import metrics
from tcp.model.intervals import (
    BlockBootstrap,
    block_totals,
    bootstrap_counts,
    distance_blocks,
    expanded_level,
    nadeau_bengio_interval,
    percentile_interval,
)

# ---------------------------------------------------------------------------------------------------------
# synthetic data shaped like ours

STEP = 0.5  # m between frames
# Error variance components, g^2, calibrated on the default experiment's test predictions (one seeded split,
# 260 rows): RMSE 0.454 (gated) and 0.471 (pooled) against a target std of 0.551; correlation of the two
# models' errors 0.935; of a frame's two rows' errors 0.83 / 0.73; of their loss difference 0.27, with no
# correlation beyond the frame that 130 test frames can resolve (|r| <= 0.17 at 0.5-40 m). "shared" is in
# both predictors' errors (the target's unexplained part), "own" is drawn per predictor. The synthetic errors
# are *more* dependent along distance than that (an AR(1) with a 2 m e-folding length carries 37 % of the
# shared and 40 % of the own variance), which is the harder case for an interval: total 0.205 (RMSE 0.453),
# correlation of the predictors' errors 0.93, of a frame's rows 0.81 (errors) and 0.39 (loss difference).
SHARED = {"frame": 0.085, "smooth": 0.07, "run": 0.005, "row": 0.03}
OWN = {"frame": 0.001, "smooth": 0.006, "row": 0.008}
LENGTH_M = 2.0
DEFAULT_DATA = (4, 324)  # runs x frames: the default data (1,296 frames, ~17 blocks of 10 m per run)
BY_RUN_DATA = (16, 81)  # the by_run evidence (the same 1,296 frames, ~5 blocks per run)
PLANTED_GAP = 0.02  # g: RMSE 0.473 against 0.453; gaps of 0.017 g are what the README reports


def _ar1(rng, shape, length_m):
    """Stationary unit-variance AR(1) along the last axis, correlation exp(-distance / length_m)."""
    phi = np.exp(-STEP / length_m)
    e = rng.standard_normal(shape)
    e[..., 1:] *= np.sqrt(1 - phi**2)
    return lfilter([1.0], [1.0, -phi], e, axis=-1)


def synth(rng, n_runs, frames, inflate=1.0):
    """One data set: rows ordered (run, frame, side); returns run, s, y, mean_a, mean_b (each (n,)).

    Predictor A's own error is ``inflate`` times B's (1: equal expected loss)."""
    R, F = n_runs, frames
    c = SHARED
    e0 = (
        np.sqrt(c["frame"]) * rng.standard_normal((R, 1, F))
        + np.sqrt(c["smooth"]) * _ar1(rng, (R, 1, F), LENGTH_M)
        + np.sqrt(c["run"]) * rng.standard_normal((R, 1, 1))
        + np.sqrt(c["row"]) * rng.standard_normal((R, 2, F))
    )

    def own():
        return (
            np.sqrt(OWN["frame"]) * rng.standard_normal((R, 1, F))
            + np.sqrt(OWN["smooth"]) * _ar1(rng, (R, 1, F), LENGTH_M)
            + np.sqrt(OWN["row"]) * rng.standard_normal((R, 2, F))
        )

    ea, eb = e0 + inflate * own(), e0 + own()
    y = np.broadcast_to(1.0 + 0.55 * rng.standard_normal((R, 1, F)), (R, 2, F))  # one target per frame
    run = np.broadcast_to(np.array([f"run_{i:03d}" for i in range(R)])[:, None, None], (R, 2, F))
    s = np.broadcast_to(STEP * np.arange(F, dtype=float), (R, 2, F))

    def rows(a):
        return np.ascontiguousarray(np.swapaxes(a, 1, 2)).ravel()

    return rows(run), rows(s), rows(y), rows(y - ea), rows(y - eb)


def true_gap(inflate):
    """Population RMSE of A minus that of B, g."""
    shared, own = sum(SHARED.values()), sum(OWN.values())
    return float(np.sqrt(shared + inflate**2 * own) - np.sqrt(shared + own))


def inflation_for(gap):
    """The ``inflate`` whose true RMSE gap is ``gap`` (closed form)."""
    shared, own = sum(SHARED.values()), sum(OWN.values())
    return float(np.sqrt(((gap + np.sqrt(shared + own)) ** 2 - shared) / own))


def study(n_runs, frames, n_sets, inflate=1.0, seed0=10_000, replicates=1000, keep=False, **bootstrap):
    """Point and interval of the RMSE difference A - B on ``n_sets`` seeded data sets: (n_sets, 3), and with
    ``keep`` the squared errors of A and B, each (n_sets, n). Every data set has the same rows and so the same
    blocks; each gets its own replicate weights (seed = its index)."""
    run, s, *_ = synth(np.random.default_rng(seed0), n_runs, frames, inflate)
    block_id, block_stratum = distance_blocks(run, s)
    out, sq = np.empty((n_sets, 3)), []
    for i in range(n_sets):
        _, _, y, ma, mb = synth(np.random.default_rng(seed0 + i), n_runs, frames, inflate)
        bb = BlockBootstrap(block_id, block_stratum, replicates=replicates, seed=i, **bootstrap)
        out[i] = bb.rmse_difference(y, ma, mb)
        if keep:
            sq.append(((y - ma) ** 2, (y - mb) ** 2))
    if keep:
        return out, np.array([a for a, _ in sq]), np.array([b for _, b in sq])
    return out


def covers(res, value):
    return float(np.mean((res[:, 1] <= value) & (value <= res[:, 2])))


# ---------------------------------------------------------------------------------------------------------
# distance_blocks


def test_distance_blocks_small_example():
    block_id, stratum = distance_blocks(["b", "a", "a", "a", "b", "a"], [3.0, 0.0, 9.99, 10.0, 25.0, 31.0])
    # runs sorted: a -> 0, b -> 1; a's blocks 0, 1, 3 (k = 0, 1, 3), b's blocks k = 0, 2
    assert block_id.tolist() == [3, 0, 0, 1, 4, 2]
    assert stratum.tolist() == [0, 0, 0, 1, 1]
    assert block_id.dtype == np.int64 and stratum.dtype == np.int64


def test_blocks_never_cross_runs_or_split_frames():
    run, s, *_ = synth(np.random.default_rng(1), 3, 101)
    order = np.random.default_rng(2).permutation(run.size)  # row order must not matter
    run, s = run[order], s[order]
    block_id, stratum = distance_blocks(run, s, 10.0)
    assert block_id.min() == 0 and block_id.max() == stratum.size - 1
    names = np.unique(run)
    for b in range(stratum.size):
        rows = block_id == b
        assert np.unique(run[rows]).tolist() == [names[stratum[b]]]  # one run, the block's stratum
        assert np.unique(np.floor(s[rows] / 10.0)).size == 1  # one 10 m interval of distance
    frame = np.char.add(run, s.astype(str))
    for f in np.unique(frame):  # both rows of a frame in one block
        assert np.unique(block_id[frame == f]).size == 1
    # 101 frames every 0.5 m span [0, 50] m: blocks k = 0..5 per run, the last holding one frame
    assert np.bincount(stratum).tolist() == [6, 6, 6]


def test_distance_blocks_rejects_bad_input():
    with pytest.raises(ValueError, match="block_length"):
        distance_blocks(["a"], [0.0], 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        distance_blocks(["a", "a"], [0.0, np.nan])
    with pytest.raises(ValueError, match="s has 1 rows, expected 2"):
        distance_blocks(["a", "b"], [0.0])
    with pytest.raises(ValueError, match="run must be 1-D"):
        distance_blocks([["a"]], [0.0])


# ---------------------------------------------------------------------------------------------------------
# bootstrap_counts, block_totals


@pytest.mark.parametrize("method", ["rescaled", "naive"])
def test_counts_per_stratum_sum_to_its_block_count(method):
    stratum = np.array([0, 0, 0, 0, 1, 1, 2, 3, 3, 3, 3, 3, 3])
    w = bootstrap_counts(stratum, replicates=500, seed=3, method=method)
    assert w.shape == (500, stratum.size) and w.dtype == np.float64 and (w >= 0).all()
    for h, m in zip(*np.unique(stratum, return_counts=True)):
        np.testing.assert_allclose(w[:, stratum == h].sum(axis=1), m, rtol=0, atol=1e-12)
    m = np.bincount(stratum)[stratum]  # blocks in each block's stratum
    draws = w if method == "naive" else w * np.where(m > 1, (m - 1) / np.maximum(m, 1), 1.0)
    np.testing.assert_allclose(draws, np.round(draws), atol=1e-12)  # whole numbers of draws
    assert (w[:, stratum == 2] == 1).all()  # a one-block stratum is drawn once in every replicate
    np.testing.assert_array_equal(w, bootstrap_counts(stratum, replicates=500, seed=3, method=method))
    assert not np.array_equal(w, bootstrap_counts(stratum, replicates=500, seed=4, method=method))


@pytest.mark.parametrize("method", ["rescaled", "naive"])
def test_counts_variance_of_a_stratified_total(method):
    """Var*(sum w z) of a linear statistic: the unbiased stratified variance sum_h m_h/(m_h-1) sum (z-zbar_h)^2
    for the rescaled weights (Rao & Wu 1988), (m_h-1)/m_h of it for the naive ones."""
    rng = np.random.default_rng(5)
    stratum = np.repeat(np.arange(4), [3, 4, 8, 16])
    z = rng.normal(size=stratum.size) + stratum
    w = bootstrap_counts(stratum, replicates=40_000, seed=6, method=method)
    expect = 0.0
    for h in range(4):
        zh = z[stratum == h]
        m = zh.size
        expect += (m / (m - 1) if method == "rescaled" else 1.0) * np.sum((zh - zh.mean()) ** 2)
    np.testing.assert_allclose((w @ z).mean(), z.sum(), rtol=0, atol=4 * np.sqrt(expect / 40_000))
    # the sample variance of 40,000 draws has a relative standard error of about sqrt(2 / 40,000) = 0.7 %
    np.testing.assert_allclose((w @ z).var(), expect, rtol=0.04)


def test_counts_reject_bad_input():
    with pytest.raises(ValueError, match="method"):
        bootstrap_counts([0, 0], method="wild")
    with pytest.raises(ValueError, match="replicates"):
        bootstrap_counts([0, 0], replicates=0)
    with pytest.raises(ValueError, match="block_stratum must be 1-D"):
        bootstrap_counts([[0, 0]])


def test_block_totals_against_a_loop():
    rng = np.random.default_rng(7)
    block_id = rng.integers(0, 6, 50)
    values = rng.normal(size=50)
    mask = rng.random(50) < 0.6
    sums, counts = block_totals(values, block_id, 7, mask)
    for b in range(7):
        assert sums[b] == pytest.approx(values[(block_id == b) & mask].sum(), abs=1e-12)
        assert counts[b] == ((block_id == b) & mask).sum()
    assert counts[6] == 0 and sums[6] == 0
    sums, counts = block_totals(values, block_id, 7)
    assert counts.sum() == 50
    with pytest.raises(ValueError, match=r"block_id must lie in \[0, 3\)"):
        block_totals(values, block_id, 3)
    with pytest.raises(ValueError, match="mask must be a boolean"):
        block_totals(values, block_id, 7, mask.astype(int))
    with pytest.raises(ValueError, match="values holds 1 non-finite"):
        block_totals(np.where(np.arange(50) == 4, np.inf, values), block_id, 7)


# ---------------------------------------------------------------------------------------------------------
# BlockBootstrap


@pytest.fixture(scope="module")
def small():
    run, s, y, ma, mb = synth(np.random.default_rng(11), 3, 120)
    mask = np.random.default_rng(12).random(y.size) < 0.4
    return run, s, y, ma, mb, mask


@pytest.mark.parametrize("masked", [False, True])
def test_point_is_the_plain_row_metric(small, masked):
    run, s, y, ma, mb, mask = small
    m = mask if masked else np.ones(y.size, bool)
    bb = BlockBootstrap.from_rows(run, s, replicates=200)
    arg = mask if masked else None
    assert bb.rmse(y, ma, arg)[0] == pytest.approx(metrics.rmse(y[m], ma[m]), rel=1e-12)
    assert bb.rmse(y, ma, arg)[0] == pytest.approx(np.sqrt(np.mean((y[m] - ma[m]) ** 2)), rel=1e-12)
    assert bb.mean(np.abs(y - ma), arg)[0] == pytest.approx(metrics.mae(y[m], ma[m]), rel=1e-12)
    assert bb.rmse_difference(y, ma, mb, arg)[0] == pytest.approx(
        metrics.rmse(y[m], ma[m]) - metrics.rmse(y[m], mb[m]), rel=1e-10
    )
    la, lb = (y - ma) ** 2 + 0.3, np.abs(y - mb)
    assert bb.mean_difference(la, lb, arg)[0] == pytest.approx(la[m].mean() - lb[m].mean(), rel=1e-10)
    ref = np.full(y.size, y[m].mean())
    assert bb.skill(y, ma, ref, arg)[0] == pytest.approx(
        1 - np.mean((y[m] - ma[m]) ** 2) / np.mean((y[m] - ref[m]) ** 2), rel=1e-10
    )


def test_unit_weights_reproduce_the_point(small):
    run, s, y, ma, mb, mask = small
    bb = BlockBootstrap.from_rows(run, s, replicates=5)
    bb.counts = np.ones_like(bb.counts)
    np.testing.assert_allclose(bb.replicates((y - ma) ** 2, mask), np.mean((y[mask] - ma[mask]) ** 2), rtol=1e-12)


def test_a_replicate_is_the_metric_of_its_resampled_rows(small):
    """The ratio estimator of a replicate equals the plain RMSE of the rows of its drawn blocks, each block's
    rows repeated as often as the block was drawn (naive weights: whole numbers of draws)."""
    run, s, y, ma, mb, mask = small
    bb = BlockBootstrap.from_rows(run, s, replicates=3, seed=13, method="naive")
    rmse_a = np.sqrt(bb.replicates((y - ma) ** 2, mask))
    diff = np.sqrt(bb.replicates((y - ma) ** 2, mask)) - np.sqrt(bb.replicates((y - mb) ** 2, mask))
    for r in range(3):
        take = np.concatenate(
            [np.flatnonzero((bb.block_id == b) & mask) for b in range(bb.n_blocks) for _ in range(int(bb.counts[r, b]))]
        )
        assert rmse_a[r] == pytest.approx(metrics.rmse(y[take], ma[take]), rel=1e-12)
        assert diff[r] == pytest.approx(metrics.rmse(y[take], ma[take]) - metrics.rmse(y[take], mb[take]), rel=1e-9)


def test_statistics_are_paired_and_interval_brackets_point(small):
    run, s, y, ma, mb, mask = small
    bb = BlockBootstrap.from_rows(run, s, replicates=400, seed=1, interval="percentile")
    reps = np.sqrt(bb.replicates((y - ma) ** 2)) - np.sqrt(bb.replicates((y - mb) ** 2))
    p, lo, hi = bb.rmse_difference(y, ma, mb)
    assert (lo, hi) == percentile_interval(reps, 0.95)  # one set of weights for A and B: paired
    assert lo < p < hi
    # the same bootstrap at a wider level, and the expanded interval, are wider
    assert BlockBootstrap.from_rows(run, s, replicates=400, seed=1, level=0.99).rmse_difference(y, ma, mb)[1] < lo
    _, lo_e, hi_e = BlockBootstrap.from_rows(run, s, replicates=400, seed=1).rmse_difference(y, ma, mb)
    assert lo_e < lo and hi_e > hi
    # a paired interval is narrower than the two RMSE intervals taken apart would suggest
    ra, rb = bb.rmse(y, ma), bb.rmse(y, mb)
    assert hi - lo < (ra[2] - ra[1]) + (rb[2] - rb[1])


def test_empty_class_and_no_degree_of_freedom(small):
    run, s, y, ma, mb, mask = small
    bb = BlockBootstrap.from_rows(run, s, replicates=50)
    p, lo, hi = bb.rmse(y, ma, np.zeros(y.size, bool))
    assert np.isnan(p) and np.isnan(lo) and np.isnan(hi)
    one_block = bb.block_id == 0  # a class seen in a single block: no variance to estimate
    assert bb.degrees_of_freedom(one_block) == 0
    p, lo, hi = bb.rmse(y, ma, one_block)
    assert p == pytest.approx(metrics.rmse(y[one_block], ma[one_block])) and np.isnan(lo) and np.isnan(hi)
    assert bb.degrees_of_freedom() == bb.n_blocks - np.unique(bb.block_stratum).size


def test_block_bootstrap_rejects_bad_input(small):
    run, s, y, ma, mb, mask = small
    bb = BlockBootstrap.from_rows(run, s, replicates=10)
    with pytest.raises(ValueError, match="level"):
        BlockBootstrap.from_rows(run, s, level=1.0)
    with pytest.raises(ValueError, match="interval"):
        BlockBootstrap.from_rows(run, s, interval="bca")
    with pytest.raises(ValueError, match="mean has 3 rows"):
        bb.rmse(y, ma[:3])
    with pytest.raises(ValueError, match="y holds 1 non-finite"):
        bb.rmse(np.where(np.arange(y.size) == 0, np.nan, y), ma)
    with pytest.raises(ValueError, match=r"mask must have shape"):
        bb.mean(y, mask[:-1])
    with pytest.raises(ValueError, match="block_id must lie in"):
        BlockBootstrap([0, 1, 2], [0, 0])


# ---------------------------------------------------------------------------------------------------------
# percentile_interval, expanded_level, nadeau_bengio_interval


def test_percentile_interval_against_numpy_quantile():
    r = np.random.default_rng(8).gamma(2.0, size=999)
    for level in (0.5, 0.9, 0.95):
        lo, hi = percentile_interval(r, level)
        assert (lo, hi) == tuple(np.quantile(r, [(1 - level) / 2, (1 + level) / 2]))
    with_nan = np.concatenate([r, [np.nan, np.inf]])
    assert percentile_interval(with_nan) == percentile_interval(r)
    assert all(np.isnan(percentile_interval([np.nan, np.nan])))
    for bad in (0.0, 1.0, -0.5, 95):
        with pytest.raises(ValueError, match="level must lie in"):
            percentile_interval(r, bad)


def test_expanded_level():
    for df in (3, 12, 64):
        lvl = expanded_level(0.95, df)
        assert stats.norm.ppf((1 + lvl) / 2) == pytest.approx(stats.t.ppf(0.975, df), rel=1e-10)
    assert expanded_level(0.95, 12) > expanded_level(0.95, 64) > 0.95
    assert expanded_level(0.95, 1e7) == pytest.approx(0.95, abs=1e-6)
    with pytest.raises(ValueError, match="df"):
        expanded_level(0.95, 0)


def test_nadeau_bengio_by_hand():
    v = np.array([0.452, 0.470, 0.441, 0.463, 0.458, 0.449, 0.472, 0.455, 0.446, 0.461])  # 5 folds x 2 repeats
    mean, lo, hi = nadeau_bengio_interval(v, n_test=259, n_train=1037, level=0.9)
    j = v.size
    s2 = np.sum((v - v.mean()) ** 2) / (j - 1)
    half = stats.t.ppf(0.95, j - 1) * np.sqrt((1 / j + 259 / 1037) * s2)
    assert mean == pytest.approx(v.mean(), rel=1e-14)
    assert lo == pytest.approx(v.mean() - half, rel=1e-12) and hi == pytest.approx(v.mean() + half, rel=1e-12)
    # the correction: wider than the naive t interval by sqrt(1 + J n_test / n_train)
    naive = stats.t.ppf(0.95, j - 1) * np.sqrt(s2 / j)
    assert (hi - lo) / (2 * naive) == pytest.approx(np.sqrt(1 + j * 259 / 1037), rel=1e-12)
    m, lo, hi = nadeau_bengio_interval([0.45], 1, 4)
    assert m == 0.45 and np.isnan(lo) and np.isnan(hi)
    with pytest.raises(ValueError, match="n_train"):
        nadeau_bengio_interval(v, 1, 0)
    with pytest.raises(ValueError, match="non-finite"):
        nadeau_bengio_interval([0.4, np.nan], 1, 4)
    with pytest.raises(ValueError, match="level"):
        nadeau_bengio_interval(v, 1, 4, level=0)


def test_nadeau_bengio_coverage_on_correlated_fold_values():
    """Fold values that share training data are correlated: k = 5 folds x 2 repeats with n_test / n_train =
    1/4, modelled as equicorrelated with rho = n_test / (n_test + n_train) (the model under which Nadeau &
    Bengio's correction is exact). The corrected interval covers the true mean at its level; the naive t
    interval that counts the 10 values as independent does not."""
    rng = np.random.default_rng(9)
    n_sim, j, n_test, n_train = 4000, 10, 1, 4
    rho = n_test / (n_test + n_train)
    common, own = rng.standard_normal((n_sim, 1)), rng.standard_normal((n_sim, j))
    v = 0.45 + 0.02 * (np.sqrt(rho) * common + np.sqrt(1 - rho) * own)  # corr(v_i, v_j) = rho
    cov = np.mean([lo <= 0.45 <= hi for _, lo, hi in (nadeau_bengio_interval(x, n_test, n_train) for x in v)])
    half = stats.t.ppf(0.975, j - 1) * v.std(axis=1, ddof=1) / np.sqrt(j)
    naive = np.mean(np.abs(v.mean(axis=1) - 0.45) <= half)
    assert 0.94 <= cov <= 0.96, cov  # 4,000 draws: standard error 0.0034
    assert naive < 0.80, naive


# ---------------------------------------------------------------------------------------------------------
# the coverage study


def test_synthetic_data_are_calibrated():
    """The generator has the properties the study claims (pooled over 20 data sets)."""
    e = [synth(np.random.default_rng(i), *DEFAULT_DATA) for i in range(20)]
    ea = np.concatenate([y - ma for _, _, y, ma, _ in e])
    eb = np.concatenate([y - mb for _, _, y, _, mb in e])
    assert np.sqrt(np.mean(ea**2)) == pytest.approx(0.453, abs=0.01)
    assert np.sqrt(np.mean(eb**2)) == pytest.approx(0.453, abs=0.01)
    assert np.corrcoef(ea, eb)[0, 1] == pytest.approx(0.93, abs=0.02)
    rows = ea.reshape(-1, 2)  # the two rows of each frame
    assert np.corrcoef(rows[:, 0], rows[:, 1])[0, 1] == pytest.approx(0.81, abs=0.03)
    assert inflation_for(PLANTED_GAP) == pytest.approx(1.495, abs=0.001)
    assert true_gap(inflation_for(PLANTED_GAP)) == pytest.approx(PLANTED_GAP, rel=1e-12)


@pytest.fixture(scope="module")
def default_null():
    return study(*DEFAULT_DATA, n_sets=2000, keep=True)


def test_block_bootstrap_covers_zero_on_the_default_data(default_null):
    """4 runs x 324 frames, 2,000 data sets with equal expected loss: the interval of sqrt(MSE_a) - sqrt(MSE_b)
    covers 0 at 0.95 (standard error of the estimated coverage 0.005; measured 0.936)."""
    res = default_null[0]
    cov = covers(res, 0.0)
    assert 0.93 <= cov <= 0.97, cov
    assert abs(np.mean(res[:, 0])) < 3 * np.std(res[:, 0]) / np.sqrt(len(res))  # no bias


def test_row_level_bootstrap_undercovers_on_the_same_data(default_null):
    """Resampling the 2,592 ROI rows i.i.d. ignores the frame pairing and the dependence along distance: too
    narrow. (One matrix of row weights serves every data set; each data set's interval is still a row
    bootstrap of its own rows, and the data sets are independent of the weights.)"""
    _, sq_a, sq_b = default_null  # (n_sets, n) squared errors of the same data sets
    n_reps, n = 1000, sq_a.shape[1]
    rng = np.random.default_rng(99)
    w = (
        np.bincount(
            (rng.integers(0, n, (n_reps, n)) + n * np.arange(n_reps)[:, None]).ravel(), minlength=n_reps * n
        ).reshape(n_reps, n)
        / n
    )  # rows drawn with replacement, as weights
    reps = np.sqrt(w @ sq_a.T) - np.sqrt(w @ sq_b.T)  # (n_reps, n_sets)
    lo, hi = np.quantile(reps, [0.025, 0.975], axis=0)
    cov = float(np.mean((lo <= 0) & (0 <= hi)))
    assert cov < 0.90, cov


def test_block_bootstrap_covers_zero_on_the_by_run_data():
    """16 runs x 81 frames: ~5 blocks per run. The default (rescaled weights, expanded percentile) covers at
    0.95 (measured 0.939 on 1,000 data sets); the textbook weights (m_h draws from m_h blocks) with a plain
    percentile interval do not (0.900 on 600)."""
    res = study(*BY_RUN_DATA, n_sets=1000)
    cov = covers(res, 0.0)
    assert 0.93 <= cov <= 0.97, cov
    naive = covers(study(*BY_RUN_DATA, n_sets=600, method="naive", interval="percentile"), 0.0)
    assert naive < 0.93, naive


def test_planted_difference_is_detected():
    """A's own error inflated so that its RMSE is 0.02 g above B's (0.473 against 0.453): the interval lies
    above zero in at least 80 % of the data sets (measured 0.875 on 600), and still covers the true gap."""
    res = study(*DEFAULT_DATA, n_sets=600, inflate=inflation_for(PLANTED_GAP), seed0=50_000)
    power = float(np.mean(res[:, 1] > 0))
    assert power >= 0.80, power
    assert 0.93 <= covers(res, PLANTED_GAP) <= 0.97


def test_expanded_level_with_one_degree_of_freedom_is_the_replicates_range_not_an_error():
    from tcp.model.intervals import BlockBootstrap, expanded_level

    assert expanded_level(0.95, 1) < 1.0 and expanded_level(0.95, 1) > 0.9999
    run = np.array(["a"] * 4 + ["b"] * 4)
    s = np.array([1.0, 1.0, 12.0, 12.0, 1.0, 1.0, 12.0, 12.0])  # two blocks per run: one degree of freedom each
    boot = BlockBootstrap.from_rows(run, s, 10.0, replicates=200, seed=0)
    y, mu = np.zeros(8), np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8])
    point, lo, hi = boot.rmse(y, mu, run == "a")  # one run: df = 1
    assert lo <= point <= hi and np.isfinite(lo) and np.isfinite(hi)
