"""Learning while driving (issue 32, items 2-3): the online learner's GPs equal batch GPs on what they were
given, refits swap in with the rows that came meanwhile, snapshots are model files, and the engine with
``learn`` learns every frame the offline data set labels, with the data set's rows and targets."""

from concurrent.futures import Future

import numpy as np
import pytest

from tcp.core.errors import InputError
from tcp.data.runlog import read_runlog
from tcp.gp.exact import ExactGPRegressor
from tcp.model.gated import CLASSES, POOLED, GatedModel
from tcp.online.learner import LearnConfig, OnlineLearner, Refitter, held_out_error, refit_state
from tcp.online.learning import EngineLearning, model_pairing, validation_rows
from tcp.online.predictor import Predictor
from tcp.online.stream import StreamEngine, StreamResult


def toy(n=60, d=4, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d))
    y = 1.0 + np.sin(X[:, 0]) + 0.3 * X[:, 1] + 0.05 * rng.normal(size=n)
    nu = X[:, 2] > 0.3
    return X, y, nu


def fitted(X, y, nu, min_class=5):
    return GatedModel(lambda: ExactGPRegressor(max_iter=8), min_class_samples=min_class).fit(X, y, nu)


class HeldRefitter(Refitter):
    """Refits that finish only when the test says so (the rows that come meanwhile must not be lost)."""

    def __init__(self):
        super().__init__(inline=True)
        self.jobs = []

    def submit(self, template, X, y, warm):
        f = Future()
        self.jobs.append((f, template, X.copy(), y.copy(), warm))
        return f

    def finish_all(self):
        for f, template, X, y, warm in self.jobs:
            if not f.done():
                f.set_result(refit_state(template, X, y, warm))


def batch_equal(gp, X):
    """The incremental GP's prediction at X against a batch exact GP on its own state."""
    ref = ExactGPRegressor.from_state(gp.get_state()).predict(X)
    got = gp.predict(X)
    for f in ("mean", "std_f", "std_y"):
        np.testing.assert_allclose(getattr(got, f), getattr(ref, f), rtol=1e-8, atol=1e-10)


def test_rows_go_to_the_pooled_gp_and_to_their_class():
    X, y, nu = toy()
    model = fitted(X[:40], y[:40], nu[:40])
    learner = OnlineLearner(model, LearnConfig(refit_every=0, snapshot_every=0), Refitter(inline=True))
    n0 = {k: gp.n for k, gp in model.regressors.items()}
    for i in range(40, 60, 2):
        learner.observe(X[i : i + 2], y[i], nu[i : i + 2])
    new_nu = nu[40:60]
    assert model.regressors[POOLED].n == n0[POOLED] + 20
    for k, name in enumerate(CLASSES):
        assert model.regressors[name].n == n0[name] + int((new_nu == k).sum())
    state = model.regressors[POOLED].get_state()
    np.testing.assert_array_equal(state["X_train"][-20:], X[40:60])
    np.testing.assert_array_equal(state["y_train"][-20:], np.repeat(y[40:60:2], 2))  # a frame's target, both rows
    for gp in model.regressors.values():
        batch_equal(gp, X[:10])
    assert learner.frames == 10 and learner.rows == 20


def test_a_refit_swaps_in_with_the_rows_that_came_meanwhile():
    X, y, nu = toy(90)
    model = fitted(X[:30], y[:30], nu[:30])
    refitter = HeldRefitter()
    learner = OnlineLearner(
        model, LearnConfig(refit_every=10, refit_growth=10, snapshot_every=0, min_refit_samples=5), refitter
    )
    before = model.regressors[POOLED].get_state()["params"]
    for i in range(30, 40, 2):
        learner.observe(X[i : i + 2], y[i], nu[i : i + 2])
    assert POOLED in learner.state()["refits_running"]
    for i in range(40, 50, 2):  # these come while the refit runs
        learner.observe(X[i : i + 2], y[i], nu[i : i + 2])
    assert learner.poll() == [] and model.regressors[POOLED].n == 50
    refitter.finish_all()
    learner.wait()
    gp = model.regressors[POOLED]
    assert gp.n == 50 and learner.refits >= 1
    state = gp.get_state()
    np.testing.assert_array_equal(state["X_train"], X[:50])  # the refit's 40 rows, then the 10 that came meanwhile
    job = refitter.jobs[0]
    assert job[2].shape[0] == 40  # the refit saw the rows up to its start
    assert any(not np.array_equal(state["params"][k], before[k]) for k in before)
    refitted = refit_state(job[1], job[2], job[3], job[4])
    for k, v in refitted["params"].items():
        np.testing.assert_array_equal(state["params"][k], v)  # the refit's hyperparameters, swapped in as they are
    np.testing.assert_allclose(state["x_mean"], X[:40].mean(0))  # constants of the refit's data, then frozen
    batch_equal(gp, X[50:60])


def test_refits_come_as_the_samples_grow_by_a_quarter_then_every_refit_every_rows():
    X, y, nu = toy(120)
    model = GatedModel(lambda: ExactGPRegressor(max_iter=8), min_class_samples=5, gated=False).fit(
        X[:40], y[:40], nu[:40]
    )
    refitter = HeldRefitter()
    cfg = LearnConfig(refit_every=12, refit_growth=0.25, min_refit_samples=5, snapshot_every=0)
    learner = OnlineLearner(model, cfg, refitter)
    starts = []
    for i in range(40, 120):
        learner.observe(X[i : i + 1], y[i], nu[i : i + 1])
        if len(refitter.jobs) > len(starts):
            starts.append(model.regressors[POOLED].n)
            refitter.finish_all()
            learner.wait()
    # fitted on 40: due after 10 rows (a quarter); on 50: 12 (a quarter, 12.5, capped by refit_every = 12) ...
    assert starts[:3] == [50, 62, 74] and all(b - a == 12 for a, b in zip(starts[1:], starts[2:]))


def test_a_class_without_its_own_gp_gets_one_once_it_has_rows():
    X, y, nu = toy(120)
    first = np.flatnonzero(~nu)[:20]  # uniform rows only: the model has no non-uniform GP
    model = fitted(X[first], y[first], nu[first])
    assert "non_uniform" not in model.regressors
    learner = OnlineLearner(
        model, LearnConfig(refit_every=1000, snapshot_every=0, min_refit_samples=5), Refitter(inline=True)
    )
    rows = np.flatnonzero(nu)[:12]
    for i in rows:
        learner.observe(X[i : i + 1], y[i], nu[i : i + 1])
    learner.wait()
    assert "non_uniform" in model.regressors and "non_uniform" not in model.fallbacks
    assert model.regressors["non_uniform"].n >= model.min_class_samples
    np.testing.assert_array_equal(model.regressors["non_uniform"].get_state()["X_train"][-2:], X[rows[-2:]])


def test_a_failed_refit_is_counted_and_the_gp_goes_on():
    X, y, nu = toy()
    model = fitted(X[:40], y[:40], nu[:40])
    refitter = HeldRefitter()
    learner = OnlineLearner(model, LearnConfig(refit_every=4, snapshot_every=0, min_refit_samples=5), refitter)
    for i in range(40, 44, 2):
        learner.observe(X[i : i + 2], y[i], nu[i : i + 2])
    for f, *_ in refitter.jobs:
        f.set_exception(RuntimeError("boom"))
    learner.poll()
    assert learner.refit_failures >= 1 and model.regressors[POOLED].n == 44
    batch_equal(model.regressors[POOLED], X[:5])


def test_a_snapshot_is_a_model_file_with_the_same_predictions(tmp_path):
    X, y, nu = toy()
    model = fitted(X[:40], y[:40], nu[:40])
    model.meta = {"note": "kept"}
    path = tmp_path / "online.npz"
    learner = OnlineLearner(
        model, LearnConfig(refit_every=0, snapshot_every=5, snapshot=str(path)), Refitter(inline=True)
    )
    for i in range(40, 60, 2):
        learner.observe(X[i : i + 2], y[i], nu[i : i + 2])
    assert learner.snapshots == 2 and path.is_file() and not list(tmp_path.glob("*.tmp*"))
    loaded = GatedModel.load(path)
    assert loaded.meta["note"] == "kept" and loaded.meta["online"]["frames"] == 10
    a, b = loaded.predict(X[:15], nu[:15]), learner.model.predict(X[:15], nu[:15])
    np.testing.assert_allclose(a.mean, b.mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(a.std_y, b.std_y, rtol=1e-8, atol=1e-10)
    assert loaded.n_train[POOLED] == 60


def test_from_empty_the_prior_then_a_snapshot_with_the_classes_learnt(tmp_path):
    X, y, nu = toy(40)
    model = fitted(X, y, nu)
    prior = model.regressors[POOLED].get_state()
    learner = OnlineLearner(model, LearnConfig(start="empty", refit_every=0, snapshot_every=0), Refitter(inline=True))
    assert all(gp.n == 0 for gp in model.regressors.values())
    pred = model.predict_pooled(X[:3])  # no sample: the prior, in target units
    scale = float(prior["y_std"])
    np.testing.assert_allclose(pred.mean, prior["y_mean"], rtol=1e-12)
    outputscale = float(ExactGPRegressor.from_state(prior).info()["outputscale"])
    np.testing.assert_allclose(pred.std_f, np.sqrt(outputscale) * scale, rtol=1e-10)
    uniform = np.flatnonzero(~nu)[:6]
    for i in uniform:
        learner.observe(X[i : i + 1], y[i], nu[i : i + 1])
    loaded = GatedModel.load(learner.snapshot(tmp_path / "s.npz"))
    assert set(loaded.regressors) == {POOLED, "uniform"} and "non_uniform" in loaded.fallbacks
    np.testing.assert_array_equal(loaded.regressors["uniform"].get_state()["X_train"], X[uniform])


def test_a_failed_snapshot_is_counted_and_the_learning_goes_on(tmp_path):
    X, y, nu = toy()
    model = fitted(X[:40], y[:40], nu[:40])
    (tmp_path / "file").write_text("not a folder")
    gone = tmp_path / "file" / "online.npz"  # its folder cannot be made: every write fails
    config = LearnConfig(refit_every=0, snapshot_every=2, snapshot=str(gone))
    learner = OnlineLearner(model, config, Refitter(inline=True))
    for i in range(40, 48, 2):
        learner.observe(X[i : i + 2], y[i], nu[i : i + 2])
    assert (learner.frames, learner.snapshots, learner.snapshot_failures) == (4, 0, 2)
    assert model.regressors[POOLED].n == 48 and learner.state()["snapshot_failures"] == 2 and not gone.exists()


def test_held_out_error_by_hand():
    X, y, nu = toy(30)
    model = fitted(X, y, nu)
    pred = model.predict(X[:20], nu[:20])
    lo, hi = pred.interval(0.95)
    e = held_out_error(model, X[:20], y[:20], nu[:20])
    assert e["rmse"] == pytest.approx(float(np.sqrt(np.mean((pred.mean - y[:20]) ** 2))))
    assert e["coverage"] == pytest.approx(float(np.mean((y[:20] >= lo) & (y[:20] <= hi))))
    assert e["n"] == 20


def test_the_background_process_refits_as_inline():
    X, y, nu = toy(20)
    template = fitted(X, y, nu).regressors[POOLED].get_state()
    refitter = Refitter()
    try:
        remote = refitter.submit(template, X[:15], y[:15], template["params"]).result(timeout=120)
    finally:
        refitter.close()
    local = refit_state(template, X[:15], y[:15], template["params"])
    for k, v in local["params"].items():
        np.testing.assert_allclose(remote["params"][k], v, rtol=1e-12)


@pytest.mark.parametrize(
    "field, value, needle",
    [
        ("budget", 1, "budget"),
        ("policy", "random", "policy"),
        ("start", "later", "start"),
        ("refit_every", -1, "refit"),
    ],
)
def test_bad_learn_config_is_named(field, value, needle):
    with pytest.raises(InputError, match=needle):
        LearnConfig(**{field: value})


def test_a_sparse_gp_is_refused():
    from tcp.gp.svgp import SvgpRegressor

    model = GatedModel(min_class_samples=5, gated=False)
    model.regressors = {POOLED: SvgpRegressor()}  # refused by its class, before anything is read from it
    with pytest.raises(InputError, match="exact GPs only"):
        OnlineLearner(model, LearnConfig(), Refitter(inline=True))


# ---- the engine with learning -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def run(trained):
    return read_runlog(trained["run"])


def feed(engine, run):
    events = [(float(t), 0, k) for k, t in enumerate(run.odom_t)]
    events += [(float(t), 1, k) for k, t in enumerate(run.imu_t)]
    events += [(float(t), 2, k) for k, t in enumerate(run.frame_t)]
    out = []
    for t, kind, k in sorted(events):
        if kind == 0:
            engine.submit_odometry(t, run.odom_z[k], run.odom_x[k], run.odom_heading[k], distance=run.odom_s[k])
        elif kind == 1:
            engine.submit_imu(t, run.imu_az[k])
        else:
            engine.submit_frame(t, run.image_path(k).read_bytes(), frame_id=int(run.frame_id[k]))
            out += engine.process_pending()
    return out + engine.process_pending(flush=True)


@pytest.mark.slow
def test_the_engine_learns_every_labelled_frame_with_the_data_sets_rows(trained, run):
    predictor = Predictor.load(trained["model_path"])
    validation = validation_rows(predictor, trained["run"])  # the same run here: its rows are the data set's
    np.testing.assert_allclose(validation[0], trained["samples"].X, rtol=1e-12)
    np.testing.assert_array_equal(validation[1], trained["samples"].y)
    np.testing.assert_array_equal(validation[2], trained["label"])
    learning = EngineLearning(
        predictor,
        LearnConfig(refit_every=0, snapshot_every=0),
        imu_rate=run.imu_rate,
        validation=validation,
        eval_every=2,
    )
    n0 = predictor.model.regressors[POOLED].n
    out = feed(StreamEngine(predictor, learning=learning), run)
    assert all(isinstance(r, StreamResult) for r in out)
    samples = trained["samples"]
    assert learning.learner.frames == np.unique(samples.frame_id).size > 0
    state = predictor.model.regressors[POOLED].get_state()
    learnt_X, learnt_y = state["X_train"][n0:], state["y_train"][n0:]
    np.testing.assert_allclose(learnt_X, samples.X, rtol=1e-12)  # the data set's rows, in frame order
    np.testing.assert_array_equal(learnt_y, samples.y)  # and its targets, bit for bit
    info = learning.state(now=engine_time(run))
    assert info["frames"] == learnt_y.size // 2 and info["pairing_skipped"] == {}
    assert [p["frames"] for p in learning.curve] == list(range(2, info["frames"] + 1, 2))
    last = held_out_error(predictor.model, *validation)
    if info["frames"] % 2 == 0:
        assert learning.curve[-1]["rmse"] == pytest.approx(last["rmse"], rel=1e-12)
    assert info["held_out"] == learning.curve[-1] and learning.curve[-1]["drive_seconds"] > 0
    learning.close()


def engine_time(run):
    return float(max(run.imu_t[-1], run.frame_t[-1], run.odom_t[-1]))


def test_model_pairing_defaults_and_overrides():
    assert model_pairing({}) == {"window": "wheels", "min_speed": 0.05, "max_imu_gap": 0.05}
    assert model_pairing({"pairing": {"window": "origin", "combine": "none"}})["window"] == "origin"
