"""The speed-aware GP kernel (issue 17, item 4): ``speed_input=True`` on the exact GP and the SVGP.

Known answers (the kernel matrix against its closed form inside and past the training speeds, the speed
starts), and behaviour on data where the speed matters, ``y = r(x) s(v) + noise`` with ``v`` in
[0.1, 0.4] m/s: a predictive mean that keeps rising with speed up to 1.25 times the fastest training speed
(past it by construction: the edge's prediction plus the mean's slope), for a speed effect linear in ``v``
(``s = 0.5 + v``) and a curved one (``s = 0.5 + v + 3 v^2``, a drive vibration whose energy grows as
``v^2``); on the curved one a finite speed length scale (on the linear one the mean's slope carries the
effect and the length scale grows long). Saved states keep ``speed_input``; a state saved before it existed
loads as speed-blind.
"""

import math

import numpy as np
import pytest
import torch

from tcp.gp.exact import ExactGPConfig, ExactGPRegressor
from tcp.gp.kernels import SLOPE_FLOOR, RbfKernel, SpeedProductKernel, _built_kernel, _speed_start, _start_hypers
from tcp.gp.predictive import SPEED_SD_MIN
from tcp.gp.speed_lml import _SpeedProductLML
from tcp.gp.svgp import SvgpConfig, SvgpRegressor

V_LO, V_HI = 0.1, 0.4  # training speeds, m/s
L_V_BOUND = 20.0
"""On the curved data the fitted speed length scale must stay below this, in standardised speed units: the
training speeds span about 3.5 of them (uniform in 0.1-0.4 m/s, sd 0.087 m/s), so 20 is a correlation
above 0.98 across the whole range; measured 5.7-7.1 (seeds 0-2). A length scale that ran off to
infinity, the optimiser finding no curvature, fails."""
SPEED_EFFECT = {"linear": lambda v: 0.5 + v, "curved": lambda v: 0.5 + v + 3 * v**2}


def roughness(X):
    return 1.0 + 0.5 * np.sin(2 * X[:, 0]) + 0.3 * X[:, 1] ** 2


def speed_data(n, seed=0, effect="linear", noise=0.02):
    """(n, 4) inputs (3 texture features, the last one irrelevant; speed in m/s last) and y = r(x) s(v)."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 3))
    v = rng.uniform(V_LO, V_HI, n)
    return np.column_stack([X, v]), roughness(X) * SPEED_EFFECT[effect](v) + noise * rng.standard_normal(n)


def speed_sweep(reg, speeds, effect="linear", n_points=6, seed=11):
    """Predictive means (n_points, len(speeds)) at fixed texture features, and the true values."""
    x = np.random.default_rng(seed).uniform(-0.8, 0.8, (n_points, 3))
    means = np.stack([reg.predict(np.column_stack([np.tile(xi, (len(speeds), 1)), speeds])).mean for xi in x])
    return means, roughness(x)[:, None] * SPEED_EFFECT[effect](speeds)[None, :]


@pytest.fixture(scope="module")
def exact_fits():
    fits = {}
    for effect in SPEED_EFFECT:
        X, y = speed_data(300, effect=effect)
        for ard in (False, True):
            fits[effect, ard] = ExactGPRegressor(kernel=RbfKernel(ard=ard), speed_input=True).fit(X, y)
    return fits


def _rho(r, l_v):
    return np.exp(-0.5 * np.asarray(r) ** 2 / l_v**2)


def test_speed_kernel_matrix_equals_its_closed_form():
    # training speeds u in [-1, 1.5]; test rows inside, above and below that range
    rng = np.random.default_rng(0)
    A, B = rng.normal(size=(7, 3)), rng.normal(size=(5, 3))
    A[:, 2] = [-2.0, -1.2, -1.0, 0.0, 0.3, 1.5, 2.4]
    B[:, 2] = [-1.6, 0.5, 1.5, 1.9, 3.0]
    l_v, lo, hi = 0.9, -1.0, 1.5
    for ard, ell in ((False, [0.7]), (True, [0.5, 1.3])):
        ck = _built_kernel(RbfKernel(ard=ard), 3, speed_input=True, speeds=torch.tensor([0.2, lo, hi, 0.0]))
        assert isinstance(ck.base_kernel, SpeedProductKernel)
        assert ck.base_kernel.speed_range.tolist() == [lo, hi]
        _start_hypers(ck, 1.5, 1.0, speed_lengthscale=l_v)  # 1.5: exact in float32, as GPyTorch stores it
        with torch.no_grad():
            ck.base_kernel.texture.lengthscale = torch.tensor([ell], dtype=torch.float64)
            got = ck.forward(torch.as_tensor(A), torch.as_tensor(B)).numpy()
            diag = ck.forward(torch.as_tensor(A), torch.as_tensor(A), diag=True).numpy()
        ta, tb = A[:, :2] / np.array(ell), B[:, :2] / np.array(ell)
        k_tex = np.exp(-0.5 * ((ta[:, None, :] - tb[None, :, :]) ** 2).sum(-1))

        def k_v(u, w):  # clamped RBF plus, per edge, what the RBF process has left once the edge is known
            k = _rho(np.clip(u, lo, hi)[:, None] - np.clip(w, lo, hi)[None, :], l_v)
            for du, dw in (
                (np.maximum(u - hi, 0), np.maximum(w - hi, 0)),
                (np.maximum(lo - u, 0), np.maximum(lo - w, 0)),
            ):
                k = k + _rho(du[:, None] - dw[None, :], l_v) - _rho(du, l_v)[:, None] * _rho(dw, l_v)[None, :]
            return k

        np.testing.assert_allclose(got, 1.5 * k_tex * k_v(A[:, 2], B[:, 2]), rtol=1e-12, atol=1e-15)
        past = np.maximum(A[:, 2] - hi, 0) + np.maximum(lo - A[:, 2], 0)
        np.testing.assert_allclose(diag, 1.5 * (2.0 - _rho(past, l_v) ** 2), rtol=1e-12)  # 1 inside, up to 2 far out
        assert np.allclose(diag[2:6], 1.5)  # inside the training speeds: stationary, sigma^2


def test_speed_starts_are_data_driven():
    u = torch.linspace(-1.5, 2.5, 50, dtype=torch.float64)
    Xs = torch.column_stack([torch.zeros(50, dtype=torch.float64), u])
    line = _speed_start(Xs, 3 * u + 1)
    assert line["speed_lengthscale"] == pytest.approx(4.0) and line["slope"] == pytest.approx(3.0, rel=1e-12)
    assert _speed_start(Xs, -u)["slope"] == SLOPE_FLOOR  # a falling line: the floor
    ys = u + torch.as_tensor(np.random.default_rng(1).normal(0, 1.2, 50))
    assert _speed_start(Xs, ys)["slope"] == pytest.approx(np.polyfit(u.numpy(), ys.numpy(), 1)[0], rel=1e-10)
    assert _speed_start(Xs[:1], ys[:1]) == {"speed_lengthscale": 1.0, "slope": SLOPE_FLOOR}


@pytest.mark.parametrize("effect", list(SPEED_EFFECT))
@pytest.mark.parametrize("ard", [False, True], ids=["isotropic", "ard"])
def test_exact_gp_mean_rises_past_the_training_maximum(exact_fits, ard, effect):
    reg = exact_fits[effect, ard]
    info = reg.info()
    assert info["converged"] and info["n_features"] == 4
    assert info["speed_slope"] > SLOPE_FLOOR
    assert info["speed_slope_per_mps"] == pytest.approx(info["speed_slope"] * reg._y_std / reg._x_std[-1])
    assert info["speed_lengthscale_mps"] == pytest.approx(info["speed_lengthscale"] * reg._x_std[-1])
    v_max = reg._X[:, -1].max()
    speeds = np.linspace(V_LO, 1.25 * V_HI, 41)  # 0.01 m/s steps from the training minimum to 1.25 x maximum
    means, truth = speed_sweep(reg, speeds, effect)
    assert np.all(np.diff(means, axis=1) > 0)
    inside = speeds <= V_HI
    assert np.abs(means[:, inside] - truth[:, inside]).max() < 0.05  # noise sd 0.02; y from 0.3 to 2.4
    # past the fastest training window: the prediction there plus the mean's slope (the same for every texture)
    edge, _ = speed_sweep(reg, np.array([v_max]), effect)
    past = speeds > v_max
    np.testing.assert_allclose(means[:, past], edge + info["speed_slope_per_mps"] * (speeds[past] - v_max), rtol=1e-9)
    # that slope is the textures' average one near the top: the true rise from 0.4 to 0.5 m/s averaged over
    # r(x) (E r = 1.1), 0.11 linear and 0.41 curved; measured 0.13-0.16 and 0.31-0.41 (seeds 0 and 3)
    true_rise = 1.1 * (SPEED_EFFECT[effect](0.5) - SPEED_EFFECT[effect](0.4))
    assert 2 / 3 < info["speed_slope_per_mps"] * 0.1 / true_rise < 1.5
    stds = [reg.predict(np.column_stack([np.zeros((len(speeds), 3)), speeds])).std_f]
    assert np.all(np.diff(stds[0][past]) > 0)  # less known the further past the data


@pytest.mark.parametrize("ard", [False, True], ids=["isotropic", "ard"])
def test_exact_gp_speed_length_scale_is_finite_where_the_speed_effect_curves(exact_fits, ard):
    curved, linear = exact_fits["curved", ard].info(), exact_fits["linear", ard].info()
    assert 0 < curved["speed_lengthscale"] < L_V_BOUND
    # no curvature: the mean's slope carries the effect (measured, seed 0: 16.1 against 5.4 isotropic,
    # 13.8 against 6.5 ARD)
    assert linear["speed_lengthscale"] > 1.5 * curved["speed_lengthscale"]


def test_svgp_speed_aware_mean_rises_past_the_training_maximum():
    X, y = speed_data(600, seed=1)
    reg = SvgpRegressor(num_inducing=64, batch_size=200, epochs=20, lr=0.05, seed=0, speed_input=True).fit(X, y)
    info = reg.info()
    assert 0 < info["speed_lengthscale"] < L_V_BOUND and info["speed_slope"] > SLOPE_FLOOR
    # 0.05 m/s steps: 64 inducing points and 60 steps fit the mean to about 0.03, and the rise per 0.01 m/s
    # is about 0.01, so a finer grid would test the SVGP's small wiggles, not the trend
    speeds = np.linspace(V_LO, 1.25 * V_HI, 9)
    means, truth = speed_sweep(reg, speeds)
    assert np.all(np.diff(means, axis=1) > 0)
    assert np.abs(means[:, speeds <= V_HI] - truth[:, speeds <= V_HI]).max() < 0.08
    edge, _ = speed_sweep(reg, np.array([X[:, -1].max()]))
    past = speeds > X[:, -1].max()
    np.testing.assert_allclose(
        means[:, past], edge + info["speed_slope_per_mps"] * (speeds[past] - X[:, -1].max()), rtol=1e-9
    )


def test_states_keep_speed_input(exact_fits):
    X, _ = speed_data(40, seed=5)
    reg = exact_fits["linear", False]
    again = ExactGPRegressor.from_state(reg.get_state())
    assert again.speed_input and reg.get_state()["config"]["speed_input"] is True
    np.testing.assert_allclose(again.predict(X).mean, reg.predict(X).mean, rtol=1e-10)
    assert again.info()["speed_lengthscale"] == reg.info()["speed_lengthscale"]
    Xs, ys = speed_data(200, seed=2)
    svgp = SvgpRegressor(num_inducing=16, batch_size=100, epochs=2, speed_input=True).fit(Xs, ys)
    back = SvgpRegressor.from_state(svgp.get_state())
    assert back.speed_input
    np.testing.assert_array_equal(back.predict(X).mean, svgp.predict(X).mean)


def test_a_state_saved_before_speed_input_loads_speed_blind():
    X, y = speed_data(60, seed=3)
    reg = ExactGPRegressor(max_iter=30).fit(X, y)
    state = reg.get_state()
    del state["config"]["speed_input"]  # what a tcp before issue 17 wrote
    old = ExactGPRegressor.from_state(state)
    assert not old.speed_input
    np.testing.assert_array_equal(old.predict(X).mean, reg.predict(X).mean)


def test_speed_blind_fit_is_todays_isotropic_fast_path(monkeypatch):
    X, y = speed_data(80, seed=4)
    calls = []
    real = RbfKernel.train_distances
    monkeypatch.setattr(RbfKernel, "train_distances", lambda self, Xs: calls.append(1) or real(self, Xs))
    blind = ExactGPRegressor(max_iter=30).fit(X, y)
    assert calls and "speed_lengthscale" not in blind.info()
    calls.clear()
    applied = []
    real_apply = _SpeedProductLML.apply
    monkeypatch.setattr(_SpeedProductLML, "apply", lambda *a: applied.append(1) or real_apply(*a))
    ExactGPRegressor(max_iter=30, speed_input=True).fit(X, y)
    # the speed kernel: its own blocked analytic path (issue 28) on the texture columns' training distances
    assert len(calls) == 1 and applied


def test_configs_carry_speed_input_and_bad_speeds_are_refused():
    assert ExactGPConfig().speed_input is False and SvgpConfig().speed_input is False
    X, y = speed_data(30, seed=6)
    X[4, -1] = 0.0
    with pytest.raises(ValueError, match=r"last column \(window speed, m/s\) must be > 0.*row 4"):
        ExactGPRegressor(speed_input=True).fit(X, y)
    with pytest.raises(ValueError, match="speed_input=True needs"):
        ExactGPRegressor(speed_input=True).fit(X[:, -1:], y)
    X, y = speed_data(30, seed=6)
    reg = ExactGPRegressor(speed_input=True, max_iter=20).fit(X, y)
    with pytest.raises(ValueError, match="must be > 0"):
        reg.predict(np.array([[0.0, 0.0, 0.0, -0.2]]))


def test_the_fitted_lml_is_gpytorchs_and_restarts_keep_the_speed_starts(exact_fits):
    import gpytorch

    reg = exact_fits["curved", False]
    Xs, ys = reg._standardised()
    model, likelihood = reg._model, reg._likelihood
    model.train()
    likelihood.train()
    try:
        with torch.no_grad(), reg._settings():
            mll = gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, model)
            expected = float(mll(model(Xs), ys)) * ys.shape[0]
    finally:
        model.eval()
        likelihood.eval()
    assert reg.info()["lml"] == pytest.approx(expected, rel=1e-9)
    X, y = speed_data(120, seed=8, effect="curved")
    a = ExactGPRegressor(speed_input=True, restarts=2, seed=1, max_iter=40).fit(X, y)
    b = ExactGPRegressor(speed_input=True, restarts=2, seed=1, max_iter=40).fit(X, y)
    assert a.info()["lml"] == b.info()["lml"] and math.isfinite(a.info()["speed_lengthscale"])
    assert a.info()["lml"] >= ExactGPRegressor(speed_input=True, max_iter=40).fit(X, y).info()["lml"] - 1e-9


def test_at_one_training_speed_the_speed_kernel_is_the_texture_kernel():
    # every window at 0.2 m/s (experiment=thesis): u = 0 on every row, so k = sigma^2 k_tex (1 + 0): the
    # speed-aware fit must find the speed-blind fit's optimum on the texture columns (through the other path)
    X, y = speed_data(150, seed=9)
    X[:, -1] = 0.2
    aware = ExactGPRegressor(speed_input=True).fit(X, y)
    blind = ExactGPRegressor().fit(X[:, :-1], y)
    assert aware.info()["lml"] == pytest.approx(blind.info()["lml"], abs=1e-6)
    np.testing.assert_allclose(aware.predict(X).mean, blind.predict(X[:, :-1]).mean, rtol=1e-4, atol=1e-6)
    assert aware._x_std[-1] == SPEED_SD_MIN  # 150 copies of 0.2 have a std of ~5e-16: one speed
    assert aware.info()["speed_one_speed"]
    # asked at 0.4 m/s the model knows nothing of speed: the prediction at 0.2 m/s plus the floor slope's rise
    # (u = 20, in units of 0.01 m/s), the same for every row, not one 4e14 standard deviations away
    at_04 = aware.predict(np.column_stack([X[:, :-1], np.full(len(X), 0.4)])).mean
    slope = aware.info()["speed_slope"]
    assert slope == pytest.approx(SLOPE_FLOOR)  # the gradient in it is 0 at u = 0: it stays at its start
    np.testing.assert_allclose(at_04 - aware.predict(X).mean, slope * aware._y_std * 0.2 / SPEED_SD_MIN, rtol=1e-9)


def test_odometry_noise_about_one_speed_is_one_speed():
    # one commanded speed seen through odometry noise (sd 0.0003 m/s, as on the default data): every training
    # row's standardised speed is 0, so the fit cannot use the noise (unlike y, which depends on it here)
    X, y = speed_data(150, seed=10)
    X[:, -1] = 0.2 + 0.0003 * np.random.default_rng(10).standard_normal(150)
    y = y + 300 * (X[:, -1] - 0.2)  # +-0.1: a spurious in-sample speed effect of 300 per m/s
    reg = ExactGPRegressor(speed_input=True).fit(X, y)
    info = reg.info()
    assert (
        reg._x_std[-1] == SPEED_SD_MIN and info["speed_one_speed"] and info["speed_slope"] == pytest.approx(SLOPE_FLOOR)
    )
    at_04 = reg.predict(np.column_stack([X[:, :-1], np.full(len(X), 0.4)])).mean
    v_mean = X[:, -1].mean()
    np.testing.assert_allclose(
        at_04 - reg.predict(np.column_stack([X[:, :-1], np.full(len(X), v_mean)])).mean,
        info["speed_slope"] * reg._y_std * (0.4 - v_mean) / SPEED_SD_MIN,
        rtol=1e-9,
    )
    spread = X.copy()
    spread[:, -1] = np.random.default_rng(11).uniform(0.15, 0.25, 150)  # sd 0.029 m/s: a speed feature
    assert not ExactGPRegressor(speed_input=True, max_iter=20).fit(spread, y).info()["speed_one_speed"]
    svgp = SvgpRegressor(num_inducing=16, batch_size=100, epochs=2, speed_input=True).fit(X, y)
    assert svgp.info()["speed_one_speed"] and svgp._x_std[-1] == SPEED_SD_MIN


def test_the_speed_aware_lml_gradient_equals_finite_differences():
    # every hyperparameter, the mean's slope among them (its gradient flows through _GaussianLML's y), and
    # checked against GPyTorch's own marginal likelihood away from the optimum, where the gradient is not ~0
    import gpytorch

    X, y = speed_data(80, seed=12, effect="curved")
    reg = ExactGPRegressor(speed_input=True, max_iter=3).fit(X, y)
    Xs, ys = reg._standardised()
    model, likelihood = reg._model, reg._likelihood
    model.train()
    likelihood.train()
    with torch.no_grad():
        model.mean_module.slope = 0.3
        model.covar_module.base_kernel.speed.lengthscale = torch.tensor([[1.7]], dtype=torch.float64)
    params = [p for p in model.parameters() if p.requires_grad]
    assert any(p is model.mean_module.raw_slope for p in params)
    for p in params:
        p.grad = None
    lml = reg._lml(model, likelihood, Xs, ys)
    lml.backward()
    with torch.no_grad(), reg._settings():
        expected = float(gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, model)(model(Xs), ys)) * len(ys)
    assert float(lml) == pytest.approx(expected, rel=1e-10)
    eps = 1e-6
    for p in params:
        for i in range(p.numel()):
            with torch.no_grad():
                flat = p.view(-1)
                flat[i] += eps
                up = float(reg._lml(model, likelihood, Xs, ys))
                flat[i] -= 2 * eps
                down = float(reg._lml(model, likelihood, Xs, ys))
                flat[i] += eps
            assert p.grad.view(-1)[i].item() == pytest.approx((up - down) / (2 * eps), rel=1e-5, abs=1e-6)


def test_the_cached_posterior_is_gpytorchs_inside_and_past_the_training_speeds(exact_fits):
    # the cached path adds the mean's a u itself; GPyTorch's own predictive distribution goes through the
    # mean module and the kernel's edge terms: the two must agree at speeds inside, above and below the data
    reg = exact_fits["curved", True]
    x = np.random.default_rng(13).uniform(-0.8, 0.8, (5, 3))
    for v in (0.05, 0.1, 0.25, 0.4, 0.45, 0.6):
        X = np.column_stack([x, np.full(5, v)])
        mean, var = reg.latent(X)
        ref_mean, ref_var = reg.latent_gpytorch(X)
        np.testing.assert_allclose(mean, ref_mean, rtol=1e-7, atol=1e-9, err_msg=str(v))
        np.testing.assert_allclose(var, ref_var, rtol=1e-5, atol=1e-9, err_msg=str(v))
