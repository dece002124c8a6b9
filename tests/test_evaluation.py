"""The scoring of out-of-fold predictions (tcp.model.evaluation): baselines, pooling, intervals, per-frame losses."""

import numpy as np
import pytest

from tcp.gp.predictive import Prediction
from tcp.model import evaluation
from tcp.model.intervals import BlockBootstrap
from tcp.model.metrics import regression_metrics


def _pred(mean, std=0.3):
    mean = np.asarray(mean, float)
    return Prediction(mean=mean, std_f=np.zeros_like(mean), std_y=np.full_like(mean, std))


def test_constant_baselines_are_training_means():
    y = np.array([1.0, 2.0, 3.0, 10.0])
    lab = np.array([False, False, False, True])
    c = evaluation.constant_prediction(y, 3)
    assert np.allclose(c.mean, 4.0) and np.allclose(c.std_y, np.std(y, ddof=1))
    cc = evaluation.class_constant_prediction(y, lab, np.array([True, False, True]))
    assert cc.mean.tolist() == [10.0, 2.0, 10.0]
    assert cc.std_y[1] == pytest.approx(1.0) and cc.std_y[0] == 0.0  # one training sample: no spread
    # a class with no training sample gets the overall mean
    only_u = evaluation.class_constant_prediction(y[:3], lab[:3], np.array([True]))
    assert only_u.mean.tolist() == [2.0]


def test_persistence_falls_back_to_the_training_mean_and_counts_it():
    p, n = evaluation.persistence_prediction([0.5, np.nan, 0.7], [1.0, 3.0])
    assert p.mean.tolist() == [0.5, 2.0, 0.7] and n == 1


def test_out_of_fold_pools_folds_in_order_and_checks_lengths():
    oof = evaluation.OutOfFold()
    oof.add(0, 0, [3, 4], {"pooled": _pred([1.0, 2.0])})
    oof.add(1, 0, [0, 1, 2], {"pooled": _pred([3.0, 4.0, 5.0])})
    rows, step, rep, preds = oof.pooled()
    assert rows.tolist() == [3, 4, 0, 1, 2] and step.tolist() == [0, 0, 1, 1, 1] and rep.tolist() == [0] * 5
    assert preds["pooled"].mean.tolist() == [1.0, 2.0, 3.0, 4.0, 5.0]
    with pytest.raises(ValueError, match="predicts 1 rows, the fold tests 2"):
        oof.add(2, 0, [5, 6], {"pooled": _pred([1.0])})
    with pytest.raises(ValueError, match="predicts models"):
        oof.add(2, 0, [5], {"tnud": _pred([1.0])})


def _data(seed=0, frames=200, runs=4):
    rng = np.random.default_rng(seed)
    run = np.repeat([f"r{i}" for i in range(runs)], 2 * frames // runs)
    fid = np.tile(np.repeat(np.arange(frames // runs), 2), runs)
    s = 0.5 * fid
    y = np.repeat(rng.gamma(4.0, 0.15, frames), 2)
    label = rng.random(2 * frames) < 0.3
    return run, fid, s, y, label, rng


def test_interval_metrics_centre_on_the_row_metrics_and_bracket_them():
    run, fid, s, y, label, rng = _data()
    preds = {
        "tnud": _pred(y + rng.normal(0, 0.2, y.size)),
        "pooled": _pred(y + rng.normal(0, 0.25, y.size)),
        "constant": _pred(np.full(y.size, y.mean())),
    }
    boot = BlockBootstrap.from_rows(run, s, 10.0, replicates=500, seed=1)
    point = evaluation.model_metrics(y, label, preds)
    iv = evaluation.interval_metrics(y, label, preds, boot)
    for name in ("tnud", "pooled"):
        for cls, m in evaluation.class_masks(label).items():
            ref = regression_metrics(y[m], preds[name].mean[m], preds[name].std_y[m])
            assert point[f"{name}.{cls}.rmse"] == pytest.approx(ref["rmse"])
            assert iv[f"{name}.{cls}.rmse.ci95_low"] <= ref["rmse"] <= iv[f"{name}.{cls}.rmse.ci95_high"]
            assert iv[f"{name}.{cls}.nlpd.ci95_low"] <= ref["nlpd"] <= iv[f"{name}.{cls}.nlpd.ci95_high"]
            mse, mse0 = ref["rmse"] ** 2, np.mean((y[m] - y.mean()) ** 2)
            assert iv[f"{name}.{cls}.skill"] == pytest.approx(1 - mse / mse0)
    diff = iv["diff.tnud_minus_pooled.all.rmse"]
    assert diff == pytest.approx(point["tnud.all.rmse"] - point["pooled.all.rmse"])
    assert iv["diff.tnud_minus_pooled.all.rmse.ci95_low"] < diff < iv["diff.tnud_minus_pooled.all.rmse.ci95_high"]
    assert "constant.all.skill" not in iv and "constant.all.rmse.ci95_low" in iv


def test_noise_floor_is_half_the_mean_squared_difference_of_two_draws():
    run, fid, s, y, label, rng = _data()
    noise = 0.05
    truth = y - rng.normal(0, noise, y.size)
    y1, y2 = truth + rng.normal(0, noise, y.size), truth + rng.normal(0, noise, y.size)
    y2[:4] = np.nan  # runs without a second draw: left out
    boot = BlockBootstrap.from_rows(run, s, 10.0, replicates=300, seed=0)
    iv = evaluation.interval_metrics(y1, label, {"pooled": _pred(truth)}, boot, y_repeat=y2)
    ok = np.isfinite(y2)
    assert iv["floor.rmse"] == pytest.approx(np.sqrt(np.mean((y1[ok] - y2[ok]) ** 2) / 2))
    assert iv["floor.n"] == ok.sum() and iv["floor.rmse.ci95_low"] < iv["floor.rmse"] < iv["floor.rmse.ci95_high"]
    assert abs(iv["floor.rmse"] - noise) < 0.01  # the closed form: the floor estimates the noise std


def test_per_frame_loss_is_the_mean_over_a_frames_rows():
    run, fid, s, y, label, rng = _data(frames=40)
    mean = y + rng.normal(0, 0.2, y.size)
    group = np.array([f"{r}/{f}" for r, f in zip(run, fid)])
    args = {"block_length": 10.0, "replicates": 200, "seed": 0, "level": 0.95}
    out = evaluation.per_frame_metrics(y, {"pooled": _pred(mean)}, group, np.zeros(y.size, int), run, s, args)
    frame_loss = ((y - mean) ** 2).reshape(-1, 2).mean(axis=1)  # rows of a frame are adjacent here
    assert out["n.per_frame"] == 40
    assert out["pooled.per_frame.rmse"] == pytest.approx(np.sqrt(frame_loss.mean()))
    # a per-frame sample (one row per frame) with the frame's mean squared error scores the same
    one = evaluation.per_frame_metrics(
        y[::2], {"pooled": _pred(y[::2] + np.sqrt(frame_loss))}, group[::2], np.zeros(40, int), run[::2], s[::2], args
    )
    assert one["pooled.per_frame.rmse"] == pytest.approx(out["pooled.per_frame.rmse"])
