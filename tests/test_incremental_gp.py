"""tcp.gp.incremental: the incremental exact GP is, after every add and removal, the batch GP on its samples.

The oracle is ``ExactGPRegressor.from_state(inc.get_state())``: the same samples, hyperparameters and
standardisation constants, factored from scratch. Small n (<= 300) and d (4-6) keep each test fast.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tcp.gp.exact import ExactGPRegressor
from tcp.gp.incremental import _MAX_BLOCK, POLICIES, IncrementalGP
from tcp.gp.kernels import Matern52Kernel, RbfKernel

D = 5


def make_data(n, d=D, seed=0, speed=False):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d))
    y = np.sin(X[:, 0]) + 0.4 * X[:, 1] - 0.2 * X[:, 2] ** 2 + 0.1 * rng.normal(size=n) + 4.0
    if speed:  # the last column a window speed in m/s; the target rises with it
        X[:, -1] = rng.uniform(0.1, 0.4, size=n)
        y = y + 3.0 * X[:, -1]
    return X, y


FITS = {
    "rbf": dict(kernel=RbfKernel()),
    "matern52_ard_log": dict(kernel=Matern52Kernel(ard=True), target_transform="log"),
    "speed": dict(kernel=RbfKernel(), speed_input=True),
}


@pytest.fixture(scope="module")
def fitted():
    """One small exact GP per configuration, fitted on 50 samples (the hyperparameters everything freezes)."""
    out = {}
    for name, kw in FITS.items():
        X, y = make_data(50, seed=1, speed=kw.get("speed_input", False))
        out[name] = ExactGPRegressor(max_iter=15, **kw).fit(X, y)
    return out


def assert_batch(inc, X_test):
    """``inc``'s latent and predictive distributions equal the batch oracle's to rtol 1e-8.

    The atol is 1e-10 of each quantity's scale (the prior standard deviation or variance for the latent,
    the largest magnitude of a predictive field): the two factor the same matrix with different roundings,
    so they agree to roughly eps x cond(K) of that scale, and a value that cancels towards zero (a variance
    pulled down by nearby samples, a mean crossing 0) carries no more relative precision than that."""
    oracle = ExactGPRegressor.from_state(inc.get_state())
    np.testing.assert_array_equal(oracle._X, inc.get_state()["X_train"])
    m1, v1 = inc.latent(X_test)
    m2, v2 = oracle.latent(X_test)
    prior = float(np.max(oracle._cross(oracle._standardise_X(X_test))[1]))
    np.testing.assert_allclose(m1, m2, rtol=1e-8, atol=1e-10 * np.sqrt(prior))
    np.testing.assert_allclose(v1, v2, rtol=1e-8, atol=1e-10 * prior)
    p1, p2 = inc.predict(X_test), oracle.predict(X_test)
    for field in ("mean", "std_f", "std_y", "q05", "q95"):
        a, b = getattr(p1, field), getattr(p2, field)
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-10 * np.max(np.abs(b)), err_msg=field)
    assert p1.transform == p2.transform


@pytest.mark.parametrize("name", ["rbf", "matern52_ard_log", "speed"])
def test_single_adds_from_nothing_are_the_batch_gp(fitted, name):
    reg = fitted[name]
    X, y = make_data(20 if reg.speed_input else 40, seed=2, speed=reg.speed_input)  # GPyTorch's speed kernel is slow
    X_test, _ = make_data(9, seed=3, speed=reg.speed_input)
    inc = IncrementalGP.from_regressor(reg, budget=1000, keep_samples=False)
    assert inc.n == 0
    mean, var = inc.latent(X_test)  # no sample: the prior
    slope = reg._slope * reg._standardise_X(X_test)[:, -1] if reg.speed_input else 0.0
    np.testing.assert_allclose(mean, slope, atol=1e-15)
    np.testing.assert_allclose(var, reg._cross(reg._standardise_X(X_test))[1], rtol=1e-12)
    for i in range(X.shape[0]):
        evicted = inc.add(X[i : i + 1], y[i : i + 1])
        assert evicted.X.shape == (0, X.shape[1]) and evicted.y.shape == (0,)
        assert inc.n == i + 1
        assert_batch(inc, X_test)


@pytest.mark.parametrize("name", ["rbf", "matern52_ard_log", "speed"])
def test_rank_k_adds_from_a_fitted_model_are_the_batch_gp(fitted, name):
    reg = fitted[name]
    X, y = make_data(90, seed=4, speed=reg.speed_input)
    X_test, _ = make_data(7, seed=5, speed=reg.speed_input)
    inc = IncrementalGP.from_regressor(reg, budget=1000)
    np.testing.assert_array_equal(inc.get_state()["X_train"], reg._X)  # prior knowledge: its own samples
    assert_batch(inc, X_test)
    start = 0
    for k in (1, 5, 13, 30) if reg.speed_input else (1, 5, 2, 13, 30, 3, 36):
        inc.add(X[start : start + k], y[start : start + k])
        start += k
        assert inc.n == reg._X.shape[0] + start
        assert_batch(inc, X_test)


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize("name", ["rbf", "matern52_ard_log", "speed"])
def test_evictions_keep_the_batch_gp_and_the_budget(fitted, name, policy):
    reg = fitted[name]
    budget = 45
    X, y = make_data(150, seed=6, speed=reg.speed_input)
    X_test, _ = make_data(6, seed=7, speed=reg.speed_input)
    inc = IncrementalGP.from_regressor(reg, budget=budget, policy=policy)
    arrived_X, arrived_y = [reg._X[-budget:]], [reg._y[-budget:]]
    assert inc.n == budget
    start = 0
    for k in (1, 4, 1, 20, 3, 50) if reg.speed_input else (1, 1, 4, 1, 9, 1, 20, 1, 1, 50, 1, 3, 57):
        before = inc.get_state()
        evicted = inc.add(X[start : start + k], y[start : start + k])
        arrived_X.append(X[start : start + k])
        arrived_y.append(y[start : start + k])
        start += k
        assert inc.n == budget and evicted.X.shape == (k, X.shape[1])
        # the evicted samples are samples that were held (or just arrived), in raw units
        pool = np.concatenate([before["X_train"], X[start - k : start]])
        pool_y = np.concatenate([before["y_train"], y[start - k : start]])
        idx = [int(np.flatnonzero((pool == row).all(1))[0]) for row in evicted.X]
        np.testing.assert_array_equal(pool_y[idx], evicted.y)
        if policy == "oldest":  # first in, first out: the last `budget` arrivals stay, in order
            np.testing.assert_array_equal(inc.get_state()["X_train"], np.concatenate(arrived_X)[-budget:])
            np.testing.assert_array_equal(inc.get_state()["y_train"], np.concatenate(arrived_y)[-budget:])
        assert_batch(inc, X_test)


def brute_force_inverse_diagonal(reg, X):
    """``diag((K + sigma_n^2 I)^{-1})`` of the samples ``X`` at ``reg``'s hyperparameters, from GPyTorch's own
    kernel matrix and a dense inverse (no code of tcp.gp.incremental)."""
    from tcp.gp.predictive import _standardised_training_X

    Xs = torch.as_tensor(_standardised_training_X(X, reg._x_mean, reg._x_std, reg.speed_input))
    with torch.no_grad():
        K = reg._model.covar_module(Xs).to_dense().numpy()
    return np.diag(np.linalg.inv(K + reg._noise() * np.eye(X.shape[0])))


@pytest.mark.parametrize("name", ["rbf", "matern52_ard_log"])
def test_the_redundant_policy_removes_the_argmax_of_the_inverse_diagonal(fitted, name):
    reg = fitted[name]
    X, y = make_data(24, seed=8)
    inc = IncrementalGP.from_regressor(reg, budget=30, policy="redundant")
    X_dup = inc.get_state()["X_train"][3] + 1e-3  # one sample its neighbour explains: the likely victim
    removed_new = 0
    for i, x in enumerate(np.concatenate([X_dup[None, :], X])):
        held = inc.get_state()["X_train"]
        pool = np.concatenate([held, x[None, :]])
        expected = pool[int(np.argmax(brute_force_inverse_diagonal(reg, pool)))]
        evicted = inc.add(x[None, :], [float(y[i % len(y)])])
        np.testing.assert_array_equal(evicted.X[0], expected)
        removed_new += bool((evicted.X[0] == x).all())
    assert 0 < removed_new < X.shape[0] + 1  # both new and held samples leave: the rule is not first-in-first-out


@pytest.mark.parametrize("policy", POLICIES)
def test_a_long_stream_stays_within_the_budget_and_memory(fitted, policy):
    reg = fitted["rbf"]
    budget = 30
    X, y = make_data(260 + 2 * _MAX_BLOCK + 7, seed=9)
    X_test, _ = make_data(5, seed=10)
    inc = IncrementalGP.from_regressor(reg, budget=budget, policy=policy)
    for i in range(260):
        inc.add(X[i : i + 1], y[i : i + 1])
        assert inc.n <= budget
    evicted = inc.add(X[260:], y[260:])  # more than one block at once
    assert evicted.X.shape[0] == X.shape[0] - 260 and inc.n == budget
    if policy == "oldest":
        np.testing.assert_array_equal(inc.get_state()["X_train"], X[-budget:])
    assert inc.capacity <= budget + _MAX_BLOCK
    assert_batch(inc, X_test)
    info = inc.get_state()["info"]
    assert info["incremental_added"] == info["incremental_evicted"] == X.shape[0]


@pytest.mark.parametrize("policy", POLICIES)
def test_hundreds_of_removals_at_budget_300_stay_exact(fitted, policy):
    """Rounding does not build up: 300 single-sample updates at n = 300, then the batch GP."""
    reg = fitted["rbf"]
    X, y = make_data(600, seed=11)
    X_test, _ = make_data(8, seed=12)
    inc = IncrementalGP.from_regressor(reg, budget=300, policy=policy, keep_samples=False)
    inc.add(X[:300], y[:300])
    for i in range(300, 600):
        inc.add(X[i : i + 1], y[i : i + 1])
    assert inc.n == 300
    assert_batch(inc, X_test)


@pytest.mark.parametrize("policy", POLICIES)
def test_a_larger_regressor_is_trimmed_to_the_budget_by_the_policy(fitted, policy):
    reg = fitted["matern52_ard_log"]
    inc = IncrementalGP.from_regressor(reg, budget=25, policy=policy)
    assert inc.n == 25
    if policy == "oldest":
        np.testing.assert_array_equal(inc.get_state()["X_train"], reg._X[-25:])
    assert_batch(inc, make_data(5, seed=13)[0])


def test_bad_input_is_refused_naming_what_is_wrong_and_changes_nothing(fitted):
    inc = IncrementalGP.from_regressor(fitted["matern52_ard_log"], budget=100)
    before = inc.get_state()
    X, y = make_data(3, seed=14)
    bad_X = X.copy()
    bad_X[1, 2] = np.nan
    cases = [
        ((bad_X, y), "X holds 1 non-finite"),
        ((X, np.array([1.0, np.inf, 2.0])), "y holds 1 non-finite"),
        ((X[:, :4], y), "X has 4 features, the GP takes 5"),
        ((X, y[:2]), "y must have shape (3,)"),
        ((X, np.array([1.0, 0.0, 2.0])), "target_transform='log' needs y > 0"),
        ((X[0], y[:1]), "X must be a 2-D array"),
    ]
    for args, message in cases:
        with pytest.raises(ValueError) as err:
            inc.add(*args)
        assert message in str(err.value)
        with pytest.raises(ValueError):
            inc.latent(args[0][:, :4] if args[0].ndim == 2 else args[0])
    after = inc.get_state()
    assert inc.n == before["X_train"].shape[0]
    np.testing.assert_array_equal(after["X_train"], before["X_train"])
    speed = IncrementalGP.from_regressor(fitted["speed"], keep_samples=False)
    Xv, yv = make_data(2, seed=15, speed=True)
    Xv[0, -1] = 0.0
    with pytest.raises(ValueError, match="the last column .window speed, m/s. must be > 0"):
        speed.add(Xv, yv)
    with pytest.raises(ValueError, match="holds no samples"):
        speed.get_state()
    for kwargs, message in (
        (dict(budget=0), "budget must be an integer >= 1"),
        (dict(policy="newest"), "policy 'newest' is unknown"),
    ):
        with pytest.raises(ValueError, match=message):
            IncrementalGP.from_regressor(fitted["rbf"], **kwargs)
    with pytest.raises(ValueError, match="needs a fitted ExactGPRegressor"):
        IncrementalGP.from_regressor(object())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="needs the state of an"):
        IncrementalGP.from_state({**fitted["rbf"].get_state(), "class": "tcp.gp.svgp.SvgpRegressor"})


def test_rebase_and_set_hypers_swap_hyperparameters_whole(fitted):
    reg = fitted["rbf"]
    X, y = make_data(120, seed=16)
    X_test, _ = make_data(6, seed=17)
    inc = IncrementalGP.from_regressor(reg, budget=80, policy="redundant")
    inc.add(X[:50], y[:50])
    other = ExactGPRegressor(max_iter=40).fit(X[50:], y[50:])  # refitted elsewhere, other constants too
    samples = inc.get_state()["X_train"]
    inc.rebase(other)
    state = inc.get_state()
    np.testing.assert_array_equal(state["X_train"], samples)
    np.testing.assert_array_equal(state["x_mean"], other._x_mean)
    assert state["y_std"] == other._y_std
    assert_batch(inc, X_test)
    inc.add(X[100:110], y[100:110])
    assert_batch(inc, X_test)
    params = {k: v.copy() for k, v in inc.get_state()["params"].items()}
    params["covar_module.raw_outputscale"] = params["covar_module.raw_outputscale"] + 0.7
    inc.set_hypers(params)
    np.testing.assert_array_equal(
        inc.get_state()["params"]["covar_module.raw_outputscale"], params["covar_module.raw_outputscale"]
    )
    assert_batch(inc, X_test)
    inc.add(X[110:111], [-1.0])  # a target the log transform refuses, now among the samples
    before, latent_before = inc.get_state(), inc.latent(X_test)
    log_state = ExactGPRegressor(max_iter=5, target_transform="log").fit(X[:30], y[:30]).get_state()
    for source, message in (
        (ExactGPRegressor(max_iter=5).fit(X[:30, :4], y[:30]), "takes 4 features, this GP's samples have 5"),
        (log_state, "target_transform='log' needs y > 0"),
        ({**log_state, "params": {"covar_module.raw_outputscale": np.zeros(3)}}, "does not rebuild its posterior"),
    ):
        with pytest.raises(ValueError, match=message):  # a failed swap changes nothing
            inc.rebase(source)
        after = inc.get_state()
        np.testing.assert_array_equal(after["X_train"], before["X_train"])
        for key, value in before["params"].items():
            np.testing.assert_array_equal(after["params"][key], value)
        np.testing.assert_array_equal(inc.latent(X_test)[1], latent_before[1])


def test_a_speed_aware_set_that_becomes_one_speed_is_refactored_as_the_batch_gp(fitted):
    reg = fitted["speed"]
    X, y = make_data(30, seed=18, speed=True)
    X_test, _ = make_data(5, seed=19, speed=True)
    inc = IncrementalGP.from_regressor(reg, budget=10, keep_samples=False)
    X[:20, -1] = 0.2 + 1e-4 * np.arange(20) / 20  # one commanded speed through odometry noise
    for i in range(30):  # one speed, then mixed speeds, then (after 10 more) mixed
        inc.add(X[i : i + 1], y[i : i + 1])
        assert_batch(inc, X_test)
    inc.add(X[:10], y[:10])  # one speed again: every speaking speed left
    assert_batch(inc, X_test)


def test_a_block_whose_schur_complement_does_not_factor_is_refactored_with_the_rest(fitted, monkeypatch):
    """Where the bordered step fails (a duplicate at a near-zero noise), add() refactors the samples held and
    the new block from scratch (the batch GP's jitter escalation): the result is still the batch GP."""
    import tcp.gp.incremental as incremental

    reg = fitted["rbf"]
    X, y = make_data(12, seed=20)
    inc = IncrementalGP.from_regressor(reg, budget=55, policy="redundant")
    calls = []

    def failing_once(hy, post, Xb, yb):
        calls.append(Xb.shape[0])
        return False if len(calls) == 1 else real_append(hy, post, Xb, yb)

    real_append = incremental._append
    monkeypatch.setattr(incremental, "_append", failing_once)
    evicted = inc.add(X[:8], y[:8])
    assert calls == [8] and inc.n == 55 and evicted.X.shape == (3, D)
    assert_batch(inc, X[8:])
    inc.add(X[8:], y[8:])  # the bordered step again, on the refactored factor
    assert calls == [8, 4] and inc.n == 55
    assert_batch(inc, X[:8])
