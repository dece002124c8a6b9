"""Train/test splits over frames (SPEC §8): both ROIs of a frame always fall on the same side.

* ``random``  — the thesis protocol: a seeded random fraction of frames is held out.
* ``by_run``  — whole runs are held out (``test_runs``, or the last run when empty).
* ``blocked`` — contiguous blocks of travelled distance (``block_length`` metres) are held out, so test
  frames are not the immediate neighbours of training frames (random splits of adjacent samples leak).
* ``by_speed`` — the frames whose window speed lies in a band ``[lo, hi]`` m/s are held out, and those within
  ``buffer`` m/s of it are left out of training (:func:`by_speed_split`): a band above every training speed
  tests extrapolation in speed, one inside the training speeds interpolation (:func:`band_position`). One
  split (no folds, no seed).

Each kind is a partition of its own *units* (frames, runs, distance blocks). ``folds = k > 1`` turns the one
split into k-fold cross-validation over those units (:func:`make_folds`): every unit is tested exactly once
per repeat; ``repeats`` repeats with new seeds (not ``by_run``: it has no seed); ``by_run`` with
``folds: all`` is leave-one-run-out. ``blocked`` with ``buffer_m > 0`` drops the training frames within
that distance of a test block of the same run. ``validation_folds = v >= 2`` adds inner folds of the same
kind inside each outer training set (:func:`inner_folds`), for choosing settings without the test rows.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from tcp.core.errors import ConfigError

KINDS = ("random", "by_run", "blocked", "by_speed")


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v)


def check_split_config(split_cfg) -> None:
    """Check the values of a ``split`` config mapping before any data is read (its keys: :mod:`tcp.core.schema`).

    Raises
    ------
    ConfigError
        Naming the key, the bad value and what is allowed, e.g.
        ``split.test_fraction=1.5 is out of range; allowed: a number with 0 < test_fraction < 1``.
    """
    kind = split_cfg.get("kind")
    if kind not in KINDS:
        raise ConfigError(f"split.kind={kind!r} is unknown; allowed: {list(KINDS)}")
    if kind == "by_speed":
        _check_speed_band(split_cfg)
        return
    _check_held_out(split_cfg, kind)
    _check_folds(split_cfg, kind)
    if kind == "blocked":
        b = split_cfg.get("buffer_m", 0.0)
        if not (_is_number(b) and b >= 0):
            raise ConfigError(f"split.buffer_m={b!r} is out of range; allowed: a finite number >= 0 (metres)")


def _check_held_out(split_cfg, kind: str) -> None:
    """ConfigError unless the options that choose one split's test units are in range: ``test_fraction`` and
    ``seed`` (not ``by_run``), ``block_length`` (``blocked``), ``test_runs`` (a list of run names)."""
    if kind != "by_run":
        v = _test_fraction(split_cfg)
        if not (_is_number(v) and 0 < v < 1):
            raise ConfigError(
                f"split.test_fraction={v!r} is out of range; allowed: a number with 0 < test_fraction < 1"
            )
    if kind == "blocked":
        v = split_cfg.get("block_length", 10.0)
        if not (_is_number(v) and v > 0):
            raise ConfigError(f"split.block_length={v!r} is out of range; allowed: a finite number > 0 (metres)")
    if kind != "by_run":
        v = split_cfg.get("seed", 0)
        if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 0):
            raise ConfigError(f"split.seed={v!r} is not allowed; allowed: an integer >= 0")
    runs = split_cfg.get("test_runs") or []
    if not (isinstance(runs, (list, tuple)) and all(isinstance(r, str) for r in runs)):
        raise ConfigError(f"split.test_runs={runs!r} is not allowed; allowed: a list of run names")


def _check_folds(split_cfg, kind: str) -> None:
    """ConfigError unless the cross-validation options are in range: ``folds`` (an integer >= 1, or ``all``
    for ``by_run``; with folds, no ``test_fraction`` or ``test_runs``), ``repeats`` (1 for ``by_run``) and
    ``validation_folds`` (0 or >= 2)."""
    folds = split_cfg.get("folds", 1)
    if not ((_is_int(folds) and folds >= 1) or (kind == "by_run" and folds == "all")):
        allowed = "an integer >= 1" + (", or 'all' (leave one run out)" if kind == "by_run" else "")
        raise ConfigError(f"split.folds={folds!r} is not allowed; allowed: {allowed}")
    if folds != 1:
        for key in ("test_fraction", "test_runs"):
            if split_cfg.get(key) not in (None, []):
                raise ConfigError(
                    f"split.{key}={split_cfg[key]!r} is not allowed with split.folds={folds!r}: "
                    "each fold holds out 1/folds of the units; leave it null"
                )
    repeats = split_cfg.get("repeats", 1)
    if not (_is_int(repeats) and repeats >= 1):
        raise ConfigError(f"split.repeats={repeats!r} is out of range; allowed: an integer >= 1")
    if kind == "by_run" and repeats != 1:
        raise ConfigError(
            f"split.repeats={repeats!r} is not allowed with split.kind=by_run: its folds have no seed "
            "(repeating them gives the same folds); allowed: 1"
        )
    v = split_cfg.get("validation_folds", 0)
    if not (_is_int(v) and (v == 0 or v >= 2)):
        raise ConfigError(f"split.validation_folds={v!r} is not allowed; allowed: 0 (none) or an integer >= 2")


def _check_speed_band(split_cfg) -> None:
    """ConfigError unless ``split.lo``, ``split.hi`` (m/s, 0 <= lo < hi, finite) and ``split.buffer`` (m/s,
    finite, >= 0) are in range, and no fold option asks for more than the one split."""
    lo, hi, buffer = split_cfg.get("lo"), split_cfg.get("hi"), split_cfg.get("buffer", 0.0)
    if not (_is_number(lo) and lo >= 0):
        raise ConfigError(f"split.lo={lo!r} is out of range; allowed: a finite number >= 0 (m/s, the band's lower end)")
    if not (_is_number(hi) and hi > lo):
        raise ConfigError(
            f"split.hi={hi!r} is out of range; allowed: a finite number > split.lo={lo!r} (m/s, the band's upper end)"
        )
    if not (_is_number(buffer) and buffer >= 0):
        raise ConfigError(f"split.buffer={buffer!r} is out of range; allowed: a finite number >= 0 (m/s)")
    for key, one in (("folds", 1), ("repeats", 1), ("validation_folds", 0)):
        if split_cfg.get(key, one) != one:
            raise ConfigError(
                f"split.{key}={split_cfg[key]!r} is not allowed with split.kind=by_speed: it holds out "
                f"one band, once; allowed: {one}"
            )


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _test_fraction(split_cfg) -> float:
    """``split.test_fraction`` of a single split (null: the thesis's 0.1)."""
    v = split_cfg.get("test_fraction")
    return 0.1 if v is None else v


def _frames(group):
    keys, inverse = np.unique(np.asarray(group, dtype=str), return_inverse=True)
    return keys, inverse


def random_split(group, test_fraction=0.1, seed=0):
    """Boolean test mask (n,) holding out ``ceil(test_fraction * frames)`` random frames."""
    if not 0 < test_fraction < 1:
        raise ConfigError(f"split.test_fraction must be in (0, 1), got {test_fraction}")
    keys, inv = _frames(group)
    rng = np.random.default_rng(seed)
    n_test = int(np.ceil(test_fraction * keys.size))
    test_frames = np.zeros(keys.size, bool)
    test_frames[rng.permutation(keys.size)[:n_test]] = True
    return test_frames[inv]


def by_run_split(run, test_runs=()):
    runs = np.asarray(run, dtype=str)
    names = sorted(set(runs.tolist()))
    if len(names) < 2:
        raise ConfigError(f"split=by_run needs at least two runs, the data has {len(names)}: {names}")
    test_runs = list(test_runs) or [names[-1]]
    unknown = sorted(set(test_runs) - set(names))
    if unknown:
        raise ConfigError(f"split.test_runs names unknown run(s) {unknown}; runs are {names}")
    return np.isin(runs, test_runs)


def blocked_split(run, s, test_fraction=0.1, block_length=10.0, seed=0):
    if block_length <= 0:
        raise ConfigError(f"split.block_length must be > 0 metres, got {block_length}")
    run = np.asarray(run, dtype=str)
    block = np.floor(np.asarray(s, float) / block_length).astype(np.int64)
    keys = np.array([f"{r}#{b}" for r, b in zip(run, block)])
    uniq, inv = np.unique(keys, return_inverse=True)
    rng = np.random.default_rng(seed)
    n_test = max(1, int(round(test_fraction * uniq.size)))
    test_blocks = np.zeros(uniq.size, bool)
    test_blocks[rng.permutation(uniq.size)[:n_test]] = True
    return test_blocks[inv]


def frame_speed(group, speed) -> np.ndarray:
    """(n,) float64: every row's frame mean of ``speed`` (NaN rows ignored; NaN where the whole frame is), so
    both ROIs of a frame always fall on the same side of a speed split (the pairing gives one speed per
    frame, which its ROIs share; the frame mean makes the frame the unit whatever a data source does)."""
    keys, inv = _frames(group)
    speed = np.asarray(speed, dtype=np.float64)
    known = np.isfinite(speed)
    total = np.bincount(inv, weights=np.where(known, speed, 0.0), minlength=keys.size)
    count = np.bincount(inv, weights=known.astype(np.float64), minlength=keys.size)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)[inv]


def by_speed_split(group, speed, lo: float, hi: float, buffer: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Hold out a band of window speeds.

    Parameters
    ----------
    group : (n,) array_like of str
        Each row's frame key.
    speed : (n,) array_like of float
        Each row's window speed, m/s (``Samples.speed``; NaN where unknown).
    lo, hi : float
        The held-out band ``[lo, hi]``, m/s, ``0 <= lo < hi``.
    buffer : float
        m/s, >= 0: frames with a speed in ``[lo - buffer, lo)`` or ``(hi, hi + buffer]`` are in neither set.

    Returns
    -------
    test, train : (n,) ndarray of bool
        By the frame's speed (:func:`frame_speed`): test where it lies in ``[lo, hi]``, train where it lies
        outside the band and its buffers. Frames of unknown speed are in neither set.

    Raises
    ------
    ConfigError
        Naming the key: a band without samples (saying the samples' speed range), no training sample left,
        or no sample with a known speed.
    """
    _check_speed_band({"lo": lo, "hi": hi, "buffer": buffer})
    v = frame_speed(group, speed)
    known = np.isfinite(v)
    if not known.any():
        raise ConfigError(
            f"split.kind=by_speed needs the window speeds, and none of the {v.size} samples has one "
            "(Samples.speed is NaN: a per-run cache written before speeds were recorded?)"
        )
    span = f"the samples' speeds span {np.nanmin(v):.3g}-{np.nanmax(v):.3g} m/s"
    test = known & (v >= lo) & (v <= hi)
    if not test.any():
        raise ConfigError(f"split.lo={lo!r}, split.hi={hi!r}: the band [{lo:g}, {hi:g}] m/s holds no sample; {span}")
    train = known & ((v < lo - buffer) | (v > hi + buffer))
    if not train.any():
        raise ConfigError(
            f"split.buffer={buffer!r}: the band [{lo:g}, {hi:g}] m/s and its buffers leave no training sample; {span}"
        )
    return test, train


def band_position(speed, test, train) -> str:
    """Where a held-out speed band lies against the training speeds: ``"extrapolation"`` (every test speed
    above the fastest training speed, or below the slowest), ``"interpolation"`` (every test speed within the
    training range) or ``"partial"`` (the band straddles an end of the range). NaN speeds are ignored."""
    speed = np.asarray(speed, dtype=np.float64)
    t, r = speed[np.asarray(test, bool)], speed[np.asarray(train, bool)]
    t, r = t[np.isfinite(t)], r[np.isfinite(r)]
    if t.size == 0 or r.size == 0:
        raise ValueError("band_position needs test and training rows with a known speed")
    if t.min() > r.max() or t.max() < r.min():
        return "extrapolation"
    if t.min() >= r.min() and t.max() <= r.max():
        return "interpolation"
    return "partial"


# -- cross-validation: folds over the split kind's own units --------------------------------------------


@dataclass(frozen=True)
class Fold:
    """One train/test partition of the samples: ``test`` and ``train`` are (n,) bool masks (disjoint; the
    training rows may be fewer than ``~test`` when a buffer drops some). ``step = repeat * k + index``."""

    repeat: int
    index: int
    step: int
    test: np.ndarray
    train: np.ndarray


def split_units(kind: str, group, run, s, block_length: float = 10.0) -> tuple[np.ndarray, int]:
    """The units a split kind holds out whole: frames (``random``), runs (``by_run``, in sorted order) or
    distance blocks of ``block_length`` metres within a run (``blocked``). Returns the unit index of every
    row (n,) int64 and the number of units. Both rows of a frame always share a unit."""
    if kind == "random":
        keys = np.asarray(group, dtype=str)
    elif kind == "by_run":
        keys = np.asarray(run, dtype=str)
    elif kind == "blocked":
        block = np.floor(np.asarray(s, float) / block_length).astype(np.int64)
        keys = np.array([f"{r}#{b:09d}" for r, b in zip(np.asarray(run, dtype=str), block)], dtype=str)
    else:
        raise ConfigError(f"split.kind={kind!r} is unknown; allowed: {list(KINDS)}")
    uniq, inv = np.unique(keys, return_inverse=True)
    return inv.astype(np.int64), int(uniq.size)


def n_folds(split_cfg: dict, n_runs: int) -> int:
    """The number of folds per repeat: ``split.folds`` (``all``: one per run)."""
    folds = split_cfg.get("folds", 1)
    return int(n_runs) if folds == "all" else int(folds)


def buffer_drop(run, s, test, block_length: float, buffer_m: float) -> np.ndarray:
    """(n,) bool: the non-test rows within ``buffer_m`` metres of a held-out block of their own run.

    A held-out block is the interval ``[b L, (b + 1) L)`` of travelled distance of a block ``b`` with a test
    row; a training row at distance ``s`` is dropped when its distance to such an interval is <= ``buffer_m``.
    """
    run, s, test = np.asarray(run, dtype=str), np.asarray(s, float), np.asarray(test, bool)
    drop = np.zeros(s.size, dtype=bool)
    if buffer_m <= 0:
        return drop
    for r in np.unique(run[test]):
        in_run = run == r
        blocks = np.unique(np.floor(s[in_run & test] / block_length))
        lo, hi = blocks * block_length, (blocks + 1) * block_length
        rows = np.flatnonzero(in_run & ~test)
        d = np.maximum(np.maximum(lo[None, :] - s[rows, None], s[rows, None] - hi[None, :]), 0.0).min(axis=1)
        drop[rows[d <= buffer_m]] = True
    return drop


def folds_of(group, run, s, split_cfg: dict, speed=None) -> list[Fold]:
    """Every fold of a ``split`` config over rows given by their frame key, run name and distance (and window
    speed, m/s, which ``by_speed`` needs: its one fold is :func:`by_speed_split`'s).

    ``folds = 1``: the kind's single split (today's protocol), once per repeat (repeat 0 with ``seed``, repeat
    r with the seed sequence ``[seed, r]``). ``folds = k > 1``: the kind's units (:func:`split_units`) are
    permuted (seeded by ``[seed, repeat]``; runs in sorted order for ``by_run``) and dealt into k groups of
    (nearly) equal size, each the test set of one fold: every unit is tested once per repeat.

    Raises
    ------
    ConfigError
        More folds than units, or a single split that leaves one side empty.
    """
    check_split_config(split_cfg)
    kind = split_cfg["kind"]
    group, run, s = np.asarray(group, dtype=str), np.asarray(run, dtype=str), np.asarray(s, float)
    if kind == "by_speed":
        if speed is None:
            raise ConfigError("split.kind=by_speed needs the samples' window speeds; none were given")
        test, train = by_speed_split(
            group, speed, float(split_cfg["lo"]), float(split_cfg["hi"]), float(split_cfg.get("buffer", 0.0))
        )
        return [Fold(repeat=0, index=0, step=0, test=test, train=train)]
    block_length = float(split_cfg.get("block_length", 10.0))
    seed = int(split_cfg.get("seed", 0))
    repeats = int(split_cfg.get("repeats", 1))
    units, n_units = split_units(kind, group, run, s, block_length)
    k = n_folds(split_cfg, len(np.unique(run)))
    out = []
    for rep in range(repeats):
        if k == 1:
            rep_seed = seed if rep == 0 else [seed, rep]
            if kind == "random":
                tests = [random_split(group, _test_fraction(split_cfg), rep_seed)]
            elif kind == "by_run":
                tests = [by_run_split(run, split_cfg.get("test_runs") or ())]
            else:
                tests = [blocked_split(run, s, _test_fraction(split_cfg), block_length, rep_seed)]
        else:
            if k > n_units:
                what = {"random": "frames", "by_run": "runs", "blocked": f"{block_length:g} m blocks"}[kind]
                raise ConfigError(
                    f"split.folds={split_cfg.get('folds')!r}: the data has only {n_units} {what} "
                    f"to deal into {k} folds; allowed: at most {n_units}"
                )
            order = np.arange(n_units) if kind == "by_run" else np.random.default_rng([seed, rep]).permutation(n_units)
            tests = [np.isin(units, part) for part in np.array_split(order, k)]
        for i, test in enumerate(tests):
            if test.all() or not test.any():
                raise ConfigError(
                    f"split {kind} left {'no training' if test.all() else 'no test'} samples ({test.size} samples)"
                )
            train = ~test
            if kind == "blocked":
                train &= ~buffer_drop(run, s, test, block_length, float(split_cfg.get("buffer_m", 0.0)))
            if not train.any():
                raise ConfigError(
                    f"split.buffer_m={split_cfg.get('buffer_m')!r} drops every training frame of fold {i}"
                )
            out.append(Fold(repeat=rep, index=i, step=rep * len(tests) + i, test=test, train=train))
    return out


def make_folds(samples, split_cfg: dict) -> list[Fold]:
    """:func:`folds_of` for a :class:`tcp.data.samples.Samples`."""
    return folds_of(samples.group, samples.run, samples.s, split_cfg, getattr(samples, "speed", None))


def inner_folds(group, run, s, outer: Fold, split_cfg: dict) -> list[Fold]:
    """The ``split.validation_folds`` inner folds of one outer fold: the same kind over the outer training
    rows only (seeded by the outer step, so every job of a sweep draws the same ones). Masks are (n,) over
    all rows; an inner fold's rows are all outer training rows, so validation never sees an outer test row.

    Raises
    ------
    ConfigError
        The outer training set has fewer units (e.g. runs) than ``validation_folds``.
    """
    v = int(split_cfg.get("validation_folds", 0))
    if v < 2:
        return []
    rows = np.flatnonzero(outer.train)
    inner_cfg = {**split_cfg, "folds": v, "repeats": 1, "validation_folds": 0, "test_fraction": None, "test_runs": None}
    if "seed" in split_cfg:
        inner_cfg["seed"] = int(np.random.default_rng([int(split_cfg["seed"]), 7919, outer.step]).integers(2**31))
    g, r, d = (np.asarray(a)[rows] for a in (group, run, s))
    try:
        sub = folds_of(g, r, d, inner_cfg)
    except ConfigError as e:
        raise ConfigError(f"split.validation_folds={v}: in outer fold {outer.step}: {e}") from None
    out = []
    for f in sub:
        test, train = np.zeros(outer.test.size, bool), np.zeros(outer.test.size, bool)
        test[rows[f.test]], train[rows[f.train]] = True, True
        out.append(Fold(repeat=0, index=f.index, step=f.index, test=test, train=train))
    return out


def folds_digest(folds: list[Fold], group) -> str:
    """A short digest of which frames each fold tests (equal across jobs that share their outer folds)."""
    group = np.asarray(group, dtype=str)
    h = hashlib.sha256()
    for f in folds:
        h.update(f"{f.step}:".encode())
        h.update("\n".join(sorted(set(group[f.test].tolist()))).encode())
    return h.hexdigest()[:16]
