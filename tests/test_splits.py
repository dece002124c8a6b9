import numpy as np
import pytest

from tcp.data.splits import blocked_split, by_run_split, random_split
from tcp.core.errors import ConfigError


def test_random_split_keeps_frames_together_and_is_seeded():
    group = np.repeat([f"r/{i}" for i in range(200)], 2)  # two ROIs per frame
    m = random_split(group, 0.1, seed=3)
    assert m.sum() == 2 * 20
    assert np.all(m[0::2] == m[1::2])
    assert np.array_equal(m, random_split(group, 0.1, seed=3))
    assert not np.array_equal(m, random_split(group, 0.1, seed=4))


def test_by_run_and_blocked():
    run = np.repeat(["a", "b", "c"], 10)
    assert by_run_split(run).tolist() == [False] * 20 + [True] * 10
    with pytest.raises(ConfigError, match=r"unknown run\(s\) \['z'\]"):
        by_run_split(run, ["z"])
    s = np.tile(np.arange(10) * 5.0, 3)  # 5 m apart: blocks of 10 m hold two frames each
    m = blocked_split(run, s, 0.2, block_length=10.0, seed=0)
    blocks = np.array([f"{r}{int(x // 10)}" for r, x in zip(run, s)])
    for b in np.unique(blocks):
        assert len(set(m[blocks == b])) == 1  # a block is never split
    assert m.sum() == 2 * 3  # 20% of 15 blocks


# -- cross-validation folds --------------------------------------------------------------------------

from tcp.data.splits import buffer_drop, folds_digest, folds_of, inner_folds  # noqa: E402


def _rows(n_runs=4, frames=60, spacing=0.5):
    """Two rows per frame (both ROIs), frames every ``spacing`` m along each run."""
    run = np.repeat([f"run_{r:03d}" for r in range(n_runs)], 2 * frames)
    fid = np.tile(np.repeat(np.arange(frames), 2), n_runs)
    group = np.array([f"{r}/{f}" for r, f in zip(run, fid)])
    s = fid * spacing + 1.0
    return group, run, s


@pytest.mark.parametrize(
    "cfg",
    [
        {"kind": "random", "folds": 5, "repeats": 2, "seed": 3},
        {"kind": "blocked", "folds": 4, "repeats": 3, "block_length": 10.0, "seed": 1},
        {"kind": "by_run", "folds": "all"},
        {"kind": "by_run", "folds": 2},
    ],
)
def test_folds_partition_the_units_once_per_repeat_and_never_split_a_frame(cfg):
    group, run, s = _rows()
    folds = folds_of(group, run, s, cfg)
    k = 4 if cfg["folds"] == "all" else cfg["folds"]
    repeats = cfg.get("repeats", 1)
    assert len(folds) == k * repeats and [f.step for f in folds] == list(range(k * repeats))
    for rep in range(repeats):
        tested = np.sum([f.test for f in folds if f.repeat == rep], axis=0)
        assert np.all(tested == 1)  # every row tested exactly once per repeat
    for f in folds:
        assert not (f.test & f.train).any() and np.array_equal(f.train, ~f.test)
        for g in np.unique(group):
            assert len(set(f.test[group == g])) == 1  # both ROIs of a frame on one side
        if cfg["kind"] == "by_run":
            assert all(len(set(f.test[run == r])) == 1 for r in np.unique(run))
        if cfg["kind"] == "blocked":
            blocks = np.array([f"{r}#{int(x // 10)}" for r, x in zip(run, s)])
            assert all(len(set(f.test[blocks == b])) == 1 for b in np.unique(blocks))
    if cfg["kind"] == "by_run" and cfg["folds"] == "all":  # leave one run out, in sorted order
        assert [sorted(set(run[f.test])) for f in folds] == [[r] for r in sorted(set(run))]


def test_repeats_draw_new_folds_and_the_same_seed_the_same_ones():
    group, run, s = _rows()
    a = folds_of(group, run, s, {"kind": "random", "folds": 5, "repeats": 2, "seed": 0})
    b = folds_of(group, run, s, {"kind": "random", "folds": 5, "repeats": 2, "seed": 0})
    assert folds_digest(a, group) == folds_digest(b, group)
    assert not np.array_equal(a[0].test, a[5].test)  # repeat 1 is a new permutation
    c = folds_of(group, run, s, {"kind": "random", "folds": 5, "repeats": 2, "seed": 1})
    assert folds_digest(a, group) != folds_digest(c, group)


def test_a_single_split_is_todays_split():
    group, run, s = _rows()
    (f,) = folds_of(group, run, s, {"kind": "random", "test_fraction": None, "seed": 3})
    assert np.array_equal(f.test, random_split(group, 0.1, seed=3))
    (f,) = folds_of(group, run, s, {"kind": "blocked", "test_fraction": 0.2, "block_length": 10.0, "seed": 2})
    assert np.array_equal(f.test, blocked_split(run, s, 0.2, 10.0, seed=2))


def test_buffer_drops_training_frames_near_a_held_out_block():
    run = np.array(["a"] * 8 + ["b"] * 4)
    s = np.array([1.0, 8.0, 9.5, 10.5, 15.0, 19.0, 21.0, 29.0, 9.5, 10.5, 12.0, 25.0])
    test = np.array(
        [False, False, False, True, True, True, False, False, False, False, False, False]
    )  # block [10, 20) of run a
    drop = buffer_drop(run, s, test, 10.0, 1.5)
    # run a: 9.5 (0.5 m before) and 21.0 (1.0 m after) are dropped, 8.0 (2 m) kept; run b is untouched
    assert drop.tolist() == [False, False, True, False, False, False, True, False, False, False, False, False]
    assert not buffer_drop(run, s, test, 10.0, 0.0).any()
    group, runs, dist = _rows(n_runs=2)
    for f in folds_of(group, runs, dist, {"kind": "blocked", "folds": 3, "buffer_m": 2.0, "seed": 0}):
        near = buffer_drop(runs, dist, f.test, 10.0, 2.0)
        assert np.array_equal(f.train, ~f.test & ~near) and near.any()


def test_inner_folds_stay_inside_the_outer_training_set():
    group, run, s = _rows(n_runs=5)
    for cfg in (
        {"kind": "random", "folds": 4, "validation_folds": 3, "seed": 0},
        {"kind": "by_run", "folds": "all", "validation_folds": 2},
        {"kind": "blocked", "folds": 3, "validation_folds": 3, "buffer_m": 1.0, "seed": 0},
    ):
        for outer in folds_of(group, run, s, cfg):
            inner = inner_folds(group, run, s, outer, cfg)
            assert len(inner) == cfg["validation_folds"]
            assert np.all(np.sum([f.test for f in inner], axis=0) == outer.train)  # each training row validated once
            for f in inner:
                assert not (f.test & outer.test).any() and not (f.train & outer.test).any()
                assert not (f.train & f.test).any()
    with pytest.raises(
        ConfigError, match=r"validation_folds=3: in outer fold 0: split.folds=3: the data has only 2 runs"
    ):
        inner_folds(
            *_rows(n_runs=3),
            folds_of(*_rows(n_runs=3), {"kind": "by_run", "folds": "all"})[0],
            {"kind": "by_run", "folds": "all", "validation_folds": 3},
        )


@pytest.mark.parametrize(
    "cfg,message",
    [
        (
            {"kind": "random", "folds": 5, "test_fraction": 0.2, "seed": 0},
            r"split.test_fraction=0.2 is not allowed with split.folds=5",
        ),
        (
            {"kind": "by_run", "folds": "all", "test_runs": ["run_001"]},
            r"split.test_runs=\['run_001'\] is not allowed with split.folds='all'",
        ),
        ({"kind": "random", "folds": "all", "seed": 0}, r"split.folds='all' is not allowed; allowed: an integer >= 1$"),
        ({"kind": "by_run", "folds": 0}, r"split.folds=0 is not allowed; allowed: an integer >= 1, or 'all'"),
        ({"kind": "by_run", "folds": 2, "repeats": 2}, r"split.repeats=2 is not allowed with split.kind=by_run"),
        ({"kind": "random", "folds": 2, "validation_folds": 1, "seed": 0}, r"split.validation_folds=1 is not allowed"),
        ({"kind": "blocked", "folds": 2, "buffer_m": -1.0, "seed": 0}, r"split.buffer_m=-1.0 is out of range"),
        ({"kind": "by_run", "folds": 9}, r"split.folds=9: the data has only 4 runs to deal into 9 folds"),
    ],
)
def test_fold_config_errors_name_the_key(cfg, message):
    with pytest.raises(ConfigError, match=message):
        folds_of(*_rows(), cfg)


# -- split=by_speed ---------------------------------------------------------------------------------------

from tcp.data.splits import band_position, by_speed_split, check_split_config, frame_speed  # noqa: E402


def _speed_rows(n_frames=200, seed=0):
    """Two rows per frame sharing a speed drawn in 0.1-0.5 m/s; one frame's second ROI with no speed."""
    group, run, s = _rows(n_runs=2, frames=n_frames // 2)
    v = np.repeat(np.random.default_rng(seed).uniform(0.1, 0.5, n_frames), 2)
    v[7] = np.nan  # frame 3's right ROI: the frame keeps its left ROI's speed
    return group, run, s, v


def test_by_speed_holds_out_the_band_drops_the_buffer_and_keeps_frames_together():
    group, run, s, v = _speed_rows()
    test, train = by_speed_split(group, v, 0.3, 0.35, buffer=0.02)
    vf = frame_speed(group, v)
    assert vf[7] == v[6] and np.all(vf[0::2] == vf[1::2])
    assert np.array_equal(test, (vf >= 0.3) & (vf <= 0.35))
    assert np.array_equal(train, (vf < 0.28) | (vf > 0.37))
    buffer = ~test & ~train
    assert buffer.any() and np.all((vf[buffer] >= 0.28) & (vf[buffer] <= 0.37))
    assert np.all(test[0::2] == test[1::2]) and np.all(train[0::2] == train[1::2])
    (fold,) = folds_of(group, run, s, {"kind": "by_speed", "lo": 0.3, "hi": 0.35, "buffer": 0.02}, speed=v)
    assert np.array_equal(fold.test, test) and np.array_equal(fold.train, train)
    assert band_position(v, test, train) == "interpolation"
    test, train = by_speed_split(group, v, 0.45, 0.6, buffer=0.05)  # above every training speed
    assert band_position(v, test, train) == "extrapolation" and vf[train].max() < 0.4
    assert band_position(v, *by_speed_split(group, v, 0.0, 0.3)) == "extrapolation"  # below
    assert band_position(v, vf >= 0.4, vf < 0.45) == "partial"  # the band straddles the fastest training speed


def test_by_speed_leaves_frames_of_unknown_speed_out_of_both_sets():
    group, run, s, v = _speed_rows()
    v[20:24] = np.nan  # frames 10 and 11 have no speed at all
    test, train = by_speed_split(group, v, 0.3, 0.4)
    assert not test[20:24].any() and not train[20:24].any()
    assert (test | train).sum() == v.size - 4  # buffer 0: every other row is on a side


@pytest.mark.parametrize(
    "band,message",
    [
        (
            {"lo": 0.55, "hi": 0.6},
            r"split.lo=0.55, split.hi=0.6: the band \[0.55, 0.6\] m/s holds no sample; the samples' "
            r"speeds span 0\.1\d*-0\.\d+ m/s",
        ),
        (
            {"lo": 0.1, "hi": 0.5, "buffer": 0.0},
            r"split.buffer=0.0: the band \[0.1, 0.5\] m/s and its buffers leave no training",
        ),
        ({"lo": 0.2, "hi": 0.4, "buffer": 0.2}, r"split.buffer=0.2: .* leave no training sample"),
        ({"lo": 0.4, "hi": 0.3}, r"split.hi=0.3 is out of range; allowed: a finite number > split.lo=0.4"),
        ({"lo": -0.1, "hi": 0.3}, r"split.lo=-0.1 is out of range"),
        ({"lo": "fast", "hi": 0.3}, r"split.lo='fast' is out of range"),
        ({"lo": 0.1, "hi": float("inf")}, r"split.hi=inf is out of range"),
        ({"lo": 0.1, "hi": 0.3, "buffer": -0.01}, r"split.buffer=-0.01 is out of range"),
        ({"lo": 0.1, "hi": 0.3, "folds": 3}, r"split.folds=3 is not allowed with split.kind=by_speed"),
        (
            {"lo": 0.1, "hi": 0.3, "validation_folds": 2},
            r"split.validation_folds=2 is not allowed with split.kind=by_speed",
        ),
    ],
)
def test_by_speed_config_errors_name_the_key(band, message):
    group, run, s, v = _speed_rows()
    with pytest.raises(ConfigError, match=message):
        folds_of(group, run, s, {"kind": "by_speed", **band}, speed=v)


def test_by_speed_without_speeds_is_a_config_error():
    group, run, s, v = _speed_rows()
    check_split_config({"kind": "by_speed", "lo": 0.3, "hi": 0.4})  # the values alone are fine
    with pytest.raises(ConfigError, match="by_speed needs the samples' window speeds"):
        folds_of(group, run, s, {"kind": "by_speed", "lo": 0.3, "hi": 0.4})
    with pytest.raises(ConfigError, match="none of the 200 samples has one"):
        by_speed_split(group[:200], np.full(200, np.nan), 0.3, 0.4)


def test_the_report_names_the_speed_band():
    from tcp.experiment import split_text

    assert (
        split_text({"kind": "by_speed", "lo": 0.3, "hi": 0.4, "buffer": 0.02}, 1)
        == "split=by_speed, band 0.3-0.4 m/s, buffer 0.02 m/s"
    )
