"""Speed as a model input (issue 17, items 4-5): the training speed record of a speed-aware model, the check of
a planned speed, the speed column the experiment appends, and how features.speed reaches the regressor."""

import dataclasses

import numpy as np
import pytest

from tcp.core.errors import ConfigError, InputError
from tcp.model.speed import META_KEY, SPEED_FEATURE, SpeedInput, append_speed, check_speed, planned_speed


def test_the_record_is_the_training_range_and_round_trips_through_the_metadata():
    rec = SpeedInput.from_speeds([0.31, 0.12, 0.2, 0.4])
    assert (rec.low, rec.high, rec.n) == (0.12, 0.4, 4)
    meta = {META_KEY: rec.to_meta()}
    assert meta[META_KEY] == {"feature": "speed", "unit": "m/s", "train_min": 0.12, "train_max": 0.4, "n_train": 4}
    assert SpeedInput.from_meta(meta, "m.npz") == rec
    assert SpeedInput.from_meta({"stages": {}}, "m.npz") is None  # no record: a speed-blind model


@pytest.mark.parametrize(
    "speeds,message", [([], "no training speed"), ([0.2, np.nan], "nan"), ([0.2, 0.0], "0.0"), ([-0.1], "-0.1")]
)
def test_the_record_refuses_a_training_speed_that_is_no_speed(speeds, message):
    with pytest.raises(ValueError, match=message):
        SpeedInput.from_speeds(speeds)


@pytest.mark.parametrize(
    "rec,message",
    [
        ("fast", r"must be a mapping"),
        ({"feature": "velocity", "unit": "m/s", "train_min": 0.1, "train_max": 0.2, "n_train": 3}, r"feature 'speed'"),
        ({"feature": "speed", "unit": "km/h", "train_min": 0.1, "train_max": 0.2, "n_train": 3}, r"unit 'm/s'"),
        ({"feature": "speed", "unit": "m/s", "train_min": 0.1, "n_train": 3}, r"lacks a valid 'train_max'"),
        ({"feature": "speed", "unit": "m/s", "train_min": 0.3, "train_max": 0.2, "n_train": 3}, r"\[0\.3, 0\.2\]"),
    ],
)
def test_a_damaged_record_is_an_input_error_naming_the_model(rec, message):
    with pytest.raises(InputError, match=rf"^m\.npz: model metadata 'speed_input'.*{message}"):
        SpeedInput.from_meta({META_KEY: rec}, "m.npz")


def test_extrapolation_is_outside_the_training_range_only():
    rec = SpeedInput(low=0.15, high=0.25, n=10)
    assert [rec.extrapolates(v) for v in (0.15, 0.2, 0.25)] == [False, False, False]  # the ends are inside
    assert [rec.extrapolates(v) for v in (0.1499, 0.2501, 0.4, 0.05)] == [True, True, True, True]


def test_check_speed_answers_each_case():
    rec = SpeedInput(low=0.15, high=0.25, n=10)
    assert check_speed(rec, 0.2, "m.npz") == (0.2, False)
    assert check_speed(rec, 0.4, "m.npz") == (0.4, True)
    assert check_speed(rec, np.float32(0.5), "m.npz") == (pytest.approx(0.5), True)
    assert check_speed(rec, 1, "m.npz") == (1.0, True)  # an integer speed is a speed
    assert check_speed(None, None, "m.npz") == (None, None)  # speed-blind, none given
    with pytest.raises(
        InputError,
        match=r"^m\.npz: this model takes the planned speed as an input "
        r".*0\.15-0\.25 m/s\): give it with --speed \(m/s\)$",
    ):
        check_speed(rec, None, "m.npz", "--speed")
    with pytest.raises(
        InputError,
        match=r"^request row 2: column 'speed' was given \(0\.4\) but this model was "
        r"trained without speed \(features\.speed=false\)",
    ):
        check_speed(None, 0.4, "request row 2", "column 'speed'")


@pytest.mark.parametrize("value", [0, -0.2, float("nan"), float("inf"), True, "0.4", None])
def test_a_planned_speed_is_a_finite_number_above_zero(value):
    with pytest.raises(InputError, match=r"^x: speed= must be a finite speed > 0 in m/s, got "):
        planned_speed(value, "x")


def test_append_speed_puts_the_speed_last():
    X = np.arange(6.0).reshape(3, 2)
    np.testing.assert_array_equal(append_speed(X, 0.4), [[0, 1, 0.4], [2, 3, 0.4], [4, 5, 0.4]])
    np.testing.assert_array_equal(append_speed(X, [0.1, 0.2, 0.3])[:, -1], [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(append_speed(X, [0.1, 0.2, 0.3])[:, :2], X)
    with pytest.raises(ValueError):
        append_speed(X, [0.1, 0.2])


# ---- the experiment's side ---------------------------------------------------------------------------


def samples_with(speed):
    from tcp.data.samples import Samples

    n = len(speed)
    return Samples(
        X=np.arange(2.0 * n).reshape(n, 2),
        y=np.ones(n),
        run=np.array(["run_a"] * n, dtype=object),
        frame_id=np.arange(10, 10 + n),
        side=np.zeros(n, np.int64),
        s=np.arange(n, dtype=float),
        top_cd=np.zeros((n, 2, 1), np.float32),
        roi_pixels=np.ones((n, 2), np.int64),
        truth_artifact=np.zeros(n, bool),
        truth_terrain=np.array([""] * n, dtype=object),
        has_truth=False,
        feature_names=["f0", "f1"],
        speed=np.asarray(speed, dtype=float),
    )


def test_with_speed_appends_the_window_speed_as_the_last_named_column():
    from tcp.experiment import with_speed

    s = samples_with([0.2, 0.3, 0.25])
    out = with_speed(s)
    assert out.feature_names == ["f0", "f1", SPEED_FEATURE]
    np.testing.assert_array_equal(out.X, np.column_stack([s.X, s.speed]))
    assert s.X.shape == (3, 2) and s.feature_names == ["f0", "f1"]  # the input is left as it was


def test_with_speed_names_the_run_and_frame_of_a_sample_without_a_speed():
    from tcp.experiment import with_speed

    with pytest.raises(
        InputError,
        match=r"^run_a: frame 11: the window speed is nan .*1 of 3 samples without a speed "
        r"> 0; features\.speed=true needs every sample's speed",
    ):
        with_speed(samples_with([0.2, np.nan, 0.25]))


def train_config(**features):
    return {
        "features": {"speed": False, **features},
        "regressor": {"_target_": "tcp.gp.exact.ExactGPRegressor", "kernel": None, "max_iter": 20},
    }


@dataclasses.dataclass
class SpeedAwareConfig:
    _target_: str = "tcp.gp.exact.ExactGPRegressor"
    kernel: object = None
    max_iter: int = 200
    speed_input: bool = False


def test_the_regressor_is_told_of_the_speed_only_where_it_has_the_option(monkeypatch):
    from tcp import experiment
    from tcp.core import plugins

    # today's regressors have no speed_input option: the node is unchanged, the speed is one more column
    exact = plugins.registered_configs("regressor")["tcp.gp.exact.ExactGPRegressor"]
    have = "speed_input" in exact.__dataclass_fields__
    node = experiment.regressor_node(train_config(speed=True))
    assert node.get("speed_input") is (True if have else None)
    assert experiment.regressor_node(train_config(speed=False)) == train_config()["regressor"]
    # a regressor whose config has the option (helper B1's kernels): features.speed=true sets it
    monkeypatch.setattr(
        plugins, "registered_configs", lambda kind, stages=None: {"tcp.gp.exact.ExactGPRegressor": SpeedAwareConfig}
    )
    assert experiment.takes_speed_input(train_config()["regressor"])
    assert experiment.regressor_node(train_config(speed=True)) == {**train_config()["regressor"], "speed_input": True}
    assert "speed_input" not in experiment.regressor_node(train_config(speed=False))


def test_a_speed_input_without_the_speed_column_is_refused():
    from tcp.experiment import check_features

    check_features({"speed": True}, {"speed_input": True})
    check_features({"speed": False}, {"speed_input": False})
    with pytest.raises(ConfigError, match=r"^regressor\.speed_input=True needs features\.speed=true"):
        check_features({"speed": False}, {"speed_input": True})


def test_the_saved_model_is_fitted_on_the_single_splits_training_rows_or_on_every_row():
    from tcp.experiment import final_training_rows

    class Fold:
        train = np.array([True, False, True])

    np.testing.assert_array_equal(final_training_rows([Fold()], 3), [True, False, True])
    np.testing.assert_array_equal(final_training_rows([Fold(), Fold()], 3), [True, True, True])


def test_the_speed_line_says_when_the_gps_took_the_training_speeds_as_one():
    from tcp.experiment import speed_line

    rec, reg = (
        SpeedInput(low=0.1993, high=0.2001, n=40),
        {"_target_": "tcp.gp.exact.ExactGPRegressor", "speed_input": True},
    )
    plain = speed_line(rec, reg, {"pooled.speed_one_speed": False, "uniform.speed_one_speed": False})
    assert plain.startswith("speed input (features.speed=true): ") and "0.1993-0.2001 m/s" in plain
    assert "\n" not in plain and "ExactGPRegressor: speed_input=True" in plain
    one = speed_line(rec, reg, {"pooled.speed_one_speed": True, "uniform.speed_lml": -3.0})
    assert one.startswith(plain + "\n  the training speeds' sd is below 0.01 m/s: the GPs take them as one speed")
    assert speed_line(rec, reg) == plain
