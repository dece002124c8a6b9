import numpy as np
import pytest

from tcp.data.splits import blocked_split, by_run_split, random_split
from tcp.errors import ConfigError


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
