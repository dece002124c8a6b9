"""The speed-aware exact GP's analytic LML on the blocked path (issue 28, item 3: tcp.gp.speed_lml).

Oracles: GPyTorch's kernel matrix with autograd (the path the speed-aware fit took before, still what a
kernel without a torch formula takes), central finite differences, and the LML in closed form in numpy.
The fit from the same start reaches the autograd fit's optimum, and predicts the same.
"""

import math

import gpytorch
import numpy as np
import pytest
import torch

import tcp.gp.exact as exact_module
import tcp.gp.lml as lml_module
from tcp.gp.exact import ExactGPRegressor
from tcp.gp.kernels import (
    SLOPE_FLOOR,
    Matern12Kernel,
    Matern32Kernel,
    Matern52Kernel,
    RationalQuadraticKernel,
    RbfKernel,
    ScaledKernel,
    _speed_start,
)
from tcp.gp.optimise import _ABOVE_MIN, _NegativeLml
from tcp.gp.speed_lml import _SpeedProductLML, speed_train_data
from tests.test_speed_gp import speed_data

KERNELS = {
    "rbf": lambda: RbfKernel(),
    "rbf-ard": lambda: RbfKernel(ard=True),
    "matern52": lambda: Matern52Kernel(),
    "matern32-ard": lambda: Matern32Kernel(ard=True),
    "rq": lambda: RationalQuadraticKernel(),
    "rq-ard": lambda: RationalQuadraticKernel(ard=True),
}
"""The kernels checked against GPyTorch's autograd. Matern 1/2 is left out of that comparison: with its
length scale in the graph GPyTorch does not zero the diagonal of its squared distances, and the square
root of their rounding residue (~1e-15) is ~4e-8, so its own diagonal is 1 - 4e-8 and its LML off by about
1e-8 (measured); it is checked against the closed form and finite differences instead."""


@pytest.fixture
def small_blocks(monkeypatch):
    """Row blocks of about 600 entries: a 90-row matrix is then 9 blocks, so block edges are exercised."""
    monkeypatch.setattr(lml_module, "_BLOCK_ELEMENTS", 600)
    assert len(lml_module._row_blocks(90)) > 5


def _model_at(kernel, n=90, seed=12):
    """A speed-aware regressor (3 L-BFGS iterations on curved data) set to a point away from its optimum,
    where no gradient component is near 0; its model and likelihood in training mode."""
    X, y = speed_data(n, seed=seed, effect="curved")
    reg = ExactGPRegressor(kernel=kernel, speed_input=True, max_iter=3).fit(X, y)
    model, likelihood = reg._model, reg._likelihood
    model.train()
    likelihood.train()
    base = model.covar_module.base_kernel
    with torch.no_grad():
        model.covar_module.outputscale = 0.8
        model.mean_module.slope = 0.3
        likelihood.noise = 0.05
        base.speed.lengthscale = torch.tensor([[1.7]], dtype=torch.float64)
        ell = base.texture.lengthscale
        base.texture.lengthscale = torch.linspace(0.8, 1.6, ell.numel(), dtype=torch.float64).reshape(ell.shape)
        if hasattr(base.texture, "alpha"):
            base.texture.alpha = torch.tensor([0.7], dtype=torch.float64)
    return reg, model, likelihood


def _lml_and_grad(reg, model, likelihood, data):
    """The LML (float) and its gradient in every trainable raw parameter (one flat array, GPyTorch's order)."""
    Xs, ys = reg._standardised()
    params = [p for p in model.parameters() if p.requires_grad]
    for p in params:
        p.grad = None
    value = reg._lml(model, likelihood, Xs, ys, data)
    value.backward()
    return float(value.detach()), torch.cat([p.grad.reshape(-1) for p in params]).numpy().copy()


def _closed_form_lml(reg, model, likelihood) -> float:
    """``log N(y - a u | 0, s k_tex k_v + sigma_n^2 I)`` in numpy from the hyperparameters' values, the
    texture distances by explicit differences (no expansion)."""
    Xs, ys = (t.numpy() for t in reg._standardised())
    base = model.covar_module.base_kernel
    ell = base.texture.lengthscale.detach().numpy().reshape(-1)
    T = Xs[:, :-1] / ell
    r2 = ((T[:, None, :] - T[None, :, :]) ** 2).sum(-1)
    shape = {k: float(v.detach()) for k, v in reg.kernel.shape_params(base.texture).items()}
    rho = reg.kernel.formula(r2, np.sqrt(r2) if reg.kernel.uses_r else None, **shape)
    u = Xs[:, -1]
    lv = float(base.speed.lengthscale.detach())
    K = float(model.covar_module.outputscale.detach()) * rho * np.exp(-0.5 * (u[:, None] - u[None, :]) ** 2 / lv**2)
    K += float(likelihood.noise.detach()) * np.eye(len(u))
    resid = ys - float(model.mean_module.slope.detach()) * u
    L = np.linalg.cholesky(K)
    z = np.linalg.solve(L, resid)
    return float(-0.5 * z @ z - np.log(np.diag(L)).sum() - 0.5 * len(u) * math.log(2 * math.pi))


@pytest.mark.parametrize("name", list(KERNELS))
def test_the_lml_and_every_gradient_component_equal_gpytorch_autograd(name, small_blocks):
    reg, model, likelihood = _model_at(KERNELS[name]())
    data = reg._train_data(model, reg._standardised()[0])
    assert data is not None and ("T" in data) == reg.kernel.ard
    value, grad = _lml_and_grad(reg, model, likelihood, data)
    ref_value, ref_grad = _lml_and_grad(reg, model, likelihood, None)  # GPyTorch's matrix and autograd
    assert value == pytest.approx(ref_value, rel=1e-12)
    assert value == pytest.approx(_closed_form_lml(reg, model, likelihood), rel=1e-12)
    # outputscale, texture length scale(s), (alpha), speed length scale, slope, noise: each well away from 0
    assert grad.size == ref_grad.size >= 5 and np.abs(ref_grad).min() > 1e-3 * np.abs(ref_grad).max()
    np.testing.assert_allclose(grad, ref_grad, rtol=1e-8, atol=0)


@pytest.mark.parametrize("name", ["rbf-ard", "matern12", "matern12-ard", "rq"])
def test_the_gradient_equals_finite_differences(name, small_blocks):
    kernels = {**KERNELS, "matern12": lambda: Matern12Kernel(), "matern12-ard": lambda: Matern12Kernel(ard=True)}
    reg, model, likelihood = _model_at(kernels[name]())
    Xs, ys = reg._standardised()
    data = reg._train_data(model, Xs)
    value, grad = _lml_and_grad(reg, model, likelihood, data)
    assert value == pytest.approx(_closed_form_lml(reg, model, likelihood), rel=1e-12)
    eps, k = 1e-6, 0
    for p in [p for p in model.parameters() if p.requires_grad]:
        for i in range(p.numel()):
            with torch.no_grad():
                flat = p.view(-1)
                flat[i] += eps
                up = float(reg._lml(model, likelihood, Xs, ys, data))
                flat[i] -= 2 * eps
                down = float(reg._lml(model, likelihood, Xs, ys, data))
                flat[i] += eps
            assert grad[k] == pytest.approx((up - down) / (2 * eps), rel=1e-6, abs=1e-7), (p.shape, i)
            k += 1
    assert k == grad.size


def _todays_fit(monkeypatch, make, X, y):
    """The speed-aware fit as before issue 28: GPyTorch's kernel matrix and autograd at every evaluation, and
    the slope in the log of its distance to its floor (no box)."""
    real = exact_module.minimise_negative_lml

    def unboxed(*args, above=(), **kw):
        return real(*args, **kw)

    with monkeypatch.context() as m:
        m.setattr(ExactGPRegressor, "_train_data", lambda self, model, Xs: None)
        m.setattr(exact_module, "minimise_negative_lml", unboxed)
        return make().fit(X, y)


@pytest.mark.parametrize("name", ["rbf", "rbf-ard", "rq"])
def test_the_fit_reaches_todays_optimum_and_predicts_alike(name, monkeypatch):
    X, y = speed_data(200, seed=22, effect="curved")
    if name == "rq":  # a second, short scale: RQ's alpha then has a finite optimum (0.12; on the plain data
        # it runs off towards the RBF limit, a flat direction where two optimisers stop where they may)
        X[:, 2] = np.sin(3 * X[:, 2])
        y = y + 0.3 * np.sin(6 * X[:, 2])
    applied = []
    real = _SpeedProductLML.apply
    monkeypatch.setattr(_SpeedProductLML, "apply", lambda *a: applied.append(1) or real(*a))
    fast = ExactGPRegressor(kernel=KERNELS[name](), speed_input=True).fit(X, y)
    assert applied  # the analytic path, at every evaluation
    assert len(applied) == fast.info()["evaluations"]  # the end point's LML is its last evaluation's
    applied.clear()
    slow = _todays_fit(monkeypatch, lambda: ExactGPRegressor(kernel=KERNELS[name](), speed_input=True), X, y)
    assert not applied
    a, b = fast.info(), slow.info()
    assert a["converged"] and b["converged"]
    assert abs(a["lml"] - b["lml"]) / len(y) < 1e-6
    for key in ("outputscale", "lengthscale", "speed_lengthscale", "speed_slope", "noise", "rq_alpha"):
        if key not in a:
            continue
        assert a[key] == pytest.approx(b[key], rel=1e-3), key
    Xt = np.column_stack([np.random.default_rng(3).uniform(-1, 1, (40, 3)), np.linspace(0.05, 0.55, 40)])
    pa, pb = fast.predict(Xt), slow.predict(Xt)
    np.testing.assert_allclose(pa.mean, pb.mean, rtol=0, atol=1e-4 * float(np.std(y)))
    np.testing.assert_allclose(pa.std_y, pb.std_y, rtol=1e-3)
    # and the fitted state loads into the same posterior (the saved format is unchanged)
    again = ExactGPRegressor.from_state(fast.get_state())
    np.testing.assert_allclose(again.predict(Xt).mean, pa.mean, rtol=1e-10)


def _speed_scaled(seed):
    """``y = r(x) v / 0.25 + noise`` (roughness scaled by speed, no trend of its own): whether the mean's slope
    ends on its floor, and whether it starts there (its least-squares start), depends on the draw."""
    X, _ = speed_data(300, seed=seed)
    rng = np.random.default_rng(seed)
    return X, (np.sin(3 * X[:, 0]) + X[:, 1]) * X[:, -1] / 0.25 + 0.3 * rng.normal(size=300)


def test_a_slope_that_ends_on_its_floor_is_held_on_the_box_in_fewer_evaluations(monkeypatch):
    # seed 37: the slope starts at 0.063 and ends on its floor. Today's fit chased the log of its distance to
    # the floor towards -inf, an evaluation or two per unit of the log (40 evaluations, measured); on the
    # box L-BFGS-B steps onto the bound (14)
    X, y = _speed_scaled(37)
    fast = ExactGPRegressor(speed_input=True).fit(X, y)
    slow = _todays_fit(monkeypatch, lambda: ExactGPRegressor(speed_input=True), X, y)
    a, b = fast.info(), slow.info()
    assert a["converged"] and b["converged"]
    floor = float(fast._model.mean_module.raw_slope_constraint.lower_bound)  # SLOPE_FLOOR, stored in float32
    assert floor == pytest.approx(SLOPE_FLOOR, rel=1e-7)
    assert a["speed_slope"] == pytest.approx(floor * (1 + _ABOVE_MIN), rel=1e-12)  # on the bound
    assert floor < b["speed_slope"] < 1.001 * floor
    assert abs(a["lml"] - b["lml"]) / len(y) < 1e-6
    assert a["evaluations"] < 0.5 * b["evaluations"]


def test_a_slope_that_starts_on_its_floor_can_leave_it(monkeypatch):
    # seed 32: the least-squares slope is below the floor, so the slope starts on it. In the log of its distance
    # to the floor (1e-8 there) its gradient is 1e-8 times the slope's and today's fit never moved it; on the
    # box the fit finds the optimum at a slope of 0.09, 0.2 nats (0.0007 per point) higher (measured)
    X, y = _speed_scaled(32)
    fast = ExactGPRegressor(speed_input=True).fit(X, y)
    assert _speed_start(*fast._standardised())["slope"] == SLOPE_FLOOR
    slow = _todays_fit(monkeypatch, lambda: ExactGPRegressor(speed_input=True), X, y)
    a, b = fast.info(), slow.info()
    assert a["converged"] and b["converged"]
    assert b["speed_slope"] < 1.001 * SLOPE_FLOOR < 5 * SLOPE_FLOOR < a["speed_slope"]
    assert a["lml"] > b["lml"] + 0.1


def test_the_blocked_path_steps_aside_where_it_does_not_hold():
    X, _ = speed_data(60, seed=30)
    reg = ExactGPRegressor(speed_input=True)
    reg._x_mean, reg._x_std = X.mean(0), X.std(0)
    Xs = torch.as_tensor((X - reg._x_mean) / reg._x_std)
    model, _ = reg._build(Xs, torch.zeros(60, dtype=torch.float64))
    assert speed_train_data(RbfKernel(), model.covar_module, Xs) is not None
    # a training speed past the kernel's range: its edge brackets would not vanish
    model.covar_module.base_kernel.set_training_speeds(Xs[:30, -1])
    assert speed_train_data(RbfKernel(), model.covar_module, Xs) is None

    class Formulaless(ScaledKernel):  # a plugin's kernel with no torch formula: GPyTorch's matrix and autograd
        name = "formulaless"

        def base(self, d):
            return gpytorch.kernels.RBFKernel()

    assert not Formulaless().has_formula_grad() and RbfKernel().has_formula_grad()
    assert speed_train_data(Formulaless(), model.covar_module, Xs) is None
    # a speed-blind kernel module is not the speed path's
    assert speed_train_data(RbfKernel(), RbfKernel().build(4), Xs) is None


def test_a_variable_above_its_bound_round_trips_and_its_gradient_is_the_finite_difference():
    slope = torch.nn.Parameter(torch.tensor([0.4], dtype=torch.float64))
    noise = torch.nn.Parameter(torch.tensor([-1.0], dtype=torch.float64))
    c_slope, c_noise = gpytorch.constraints.GreaterThan(SLOPE_FLOOR), gpytorch.constraints.GreaterThan(1e-6)
    named = [(noise, c_noise), (slope, c_slope)]

    def lml():  # smooth in both values, its maximum at slope 0.3, noise 0.05
        a, s = c_slope.transform(slope), c_noise.transform(noise)
        return -((a - 0.3) ** 2).sum() * 50 - (torch.log(s / 0.05) ** 2).sum() * 50

    objective = _NegativeLml(named, lml, 50, True, above=[slope])
    floor = float(c_slope.lower_bound)
    assert objective.bounds() == [(None, None), (_ABOVE_MIN * floor, None)]
    x0 = objective.start()
    assert x0[1] == pytest.approx(float(c_slope.transform(slope)) - floor, rel=1e-12)  # the value above the floor
    assert x0[0] == pytest.approx(math.log(float(c_noise.transform(noise)) - float(c_noise.lower_bound)), rel=1e-12)
    raw = objective.assign(x0)
    np.testing.assert_allclose(raw, [-1.0, 0.4], rtol=1e-12)
    for x in (x0, np.array([-2.5, 1e-6]), np.array([0.3, 2.0])):
        _, g = objective(x)
        eps = np.minimum(1e-6, 0.1 * np.abs(x))
        for i in range(2):
            up, down = x.copy(), x.copy()
            up[i] += eps[i]
            down[i] -= eps[i]
            assert g[i] == pytest.approx((objective(up)[0] - objective(down)[0]) / (2 * eps[i]), rel=1e-5, abs=1e-8)
    assert _NegativeLml(named, lml, 50, True).bounds() is None  # no box without above: the fit as before
    with pytest.raises(ValueError, match="softplus above a bound > 0"):
        _NegativeLml([(slope, gpytorch.constraints.Positive())], lml, 50, True, above=[slope])
