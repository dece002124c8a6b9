"""Caches that heal (issue 27 item 5): a damaged cache entry is reported, removed and rebuilt, never trusted
and never a crash. A truncated feature-cache entry made every later train end in ``zipfile.BadZipFile``."""

from __future__ import annotations

import dataclasses
import re
import warnings

import numpy as np
import pytest

from tcp.sim import sim_small_config, simulate_run
from tests.helpers import sim_small_pipeline


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One simulated run log of three frames (the small preset)."""
    return simulate_run(dataclasses.replace(sim_small_config(), frames_per_run=3), 0, tmp_path_factory.mktemp("heal"))


@pytest.fixture(scope="module")
def pipeline():
    return sim_small_pipeline()


def _feature_entries(cache):
    return sorted((cache / "features").rglob("*.npz"))


def test_a_truncated_feature_cache_entry_is_reported_removed_and_rebuilt(tiny_run, pipeline, tmp_path, monkeypatch):
    from tcp.data.dataset import build_samples

    cache = tmp_path / "cache"
    monkeypatch.setenv("TCP_CACHE_DIR", str(cache))
    stages, cfgs, pairing = pipeline
    first = build_samples([tiny_run], stages, cfgs, pairing, workers=1, progress=False)
    assert first.report["cache"] == {"hits": 0, "misses": 1}
    (entry,) = _feature_entries(cache)
    entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 2])  # an interrupted copy, a full disk
    with pytest.warns(UserWarning, match=re.escape(str(entry))) as caught:
        second = build_samples([tiny_run], stages, cfgs, pairing, workers=1, progress=False)
    assert any("damaged" in str(w.message) and "rebuil" in str(w.message) for w in caught), [str(w.message) for w in caught]
    assert second.report["cache"] == {"hits": 0, "misses": 1}  # rebuilt, not read
    np.testing.assert_array_equal(second.X, first.X)
    np.testing.assert_array_equal(second.y, first.y)
    assert _feature_entries(cache) == [entry]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the rebuilt entry is whole: read without a word
        third = build_samples([tiny_run], stages, cfgs, pairing, workers=1, progress=False)
    assert third.report["cache"] == {"hits": 1, "misses": 0}
    np.testing.assert_array_equal(third.X, first.X)
