"""Train/test splits over frames (SPEC §8): both ROIs of a frame always fall on the same side.

* ``random``  — the thesis protocol: a seeded random fraction of frames is held out.
* ``by_run``  — whole runs are held out (``test_runs``, or the last run when empty).
* ``blocked`` — contiguous blocks of travelled distance (``block_length`` metres) are held out, so test
  frames are not the immediate neighbours of training frames (random splits of adjacent samples leak).
"""

from __future__ import annotations

import math

import numpy as np

from tcp.errors import ConfigError

KINDS = ("random", "by_run", "blocked")


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v)


def check_split_config(split_cfg) -> None:
    """Check the values of a ``split`` config mapping before any data is read (its keys: :mod:`tcp.schema`).

    Raises
    ------
    ConfigError
        Naming the key, the bad value and what is allowed, e.g.
        ``split.test_fraction=1.5 is out of range; allowed: a number with 0 < test_fraction < 1``.
    """
    kind = split_cfg.get("kind")
    if kind not in KINDS:
        raise ConfigError(f"split.kind={kind!r} is unknown; allowed: {list(KINDS)}")
    if kind != "by_run":
        v = split_cfg.get("test_fraction", 0.1)
        if not (_is_number(v) and 0 < v < 1):
            raise ConfigError(f"split.test_fraction={v!r} is out of range; allowed: a number with 0 < test_fraction < 1")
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


def make_split(samples, split_cfg: dict) -> np.ndarray:
    """Test mask for a :class:`tcp.data.dataset.Samples` from the ``split`` config."""
    check_split_config(split_cfg)
    kind = split_cfg.get("kind")
    if kind == "random":
        mask = random_split(samples.group, split_cfg.get("test_fraction", 0.1), split_cfg.get("seed", 0))
    elif kind == "by_run":
        mask = by_run_split(samples.run, split_cfg.get("test_runs") or ())
    elif kind == "blocked":
        mask = blocked_split(samples.run, samples.s, split_cfg.get("test_fraction", 0.1), split_cfg.get("block_length", 10.0), split_cfg.get("seed", 0))
    else:
        raise ConfigError(f"split.kind={kind!r} is unknown; allowed: {list(KINDS)}")
    if mask.all() or not mask.any():
        raise ConfigError(f"split {kind} left {'no training' if mask.all() else 'no test'} samples ({mask.size} samples)")
    return mask
