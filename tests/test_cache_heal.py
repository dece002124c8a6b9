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
    assert any("damaged" in str(w.message) and "rebuil" in str(w.message) for w in caught), [
        str(w.message) for w in caught
    ]
    assert second.report["cache"] == {"hits": 0, "misses": 1}  # rebuilt, not read
    np.testing.assert_array_equal(second.X, first.X)
    np.testing.assert_array_equal(second.y, first.y)
    assert _feature_entries(cache) == [entry]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the rebuilt entry is whole: read without a word
        third = build_samples([tiny_run], stages, cfgs, pairing, workers=1, progress=False)
    assert third.report["cache"] == {"hits": 1, "misses": 0}
    np.testing.assert_array_equal(third.X, first.X)


def test_a_truncated_image_in_the_simulator_cache_is_reported_removed_and_simulated_again(tmp_path, monkeypatch):
    from tcp.sim import SimConfig
    from tcp.sim.source import simulated_runs

    monkeypatch.setenv("TCP_CACHE_DIR", str(tmp_path / "cache"))
    cfg = SimConfig(n_runs=1, frames_per_run=2, lateral_extent=2.6)
    (run,) = simulated_runs(cfg, progress=False)
    image = sorted((run / "images").iterdir())[1]
    whole = image.read_bytes()
    image.write_bytes(whole[:100])
    with pytest.warns(
        UserWarning, match=rf"simulator cache entry {re.escape(str(run.parent))} is damaged \(.*{image.name}.*\)"
    ):
        assert simulated_runs(cfg, progress=False) == [run]
    assert image.read_bytes() == whole
    assert sorted(p.name for p in (tmp_path / "cache" / "sim").iterdir()) == [
        run.parent.name
    ]  # no lock or build folder


def test_a_truncated_frame_in_the_bag_frame_cache_is_reported_removed_and_extracted_again(tiny_run, tmp_path):
    from tcp.data.rosbag.reader import read_rosbag
    from tcp.data.rosbag.writer import write_rosbag2
    from tcp.data.runlog import read_runlog

    bag = write_rosbag2(read_runlog(tiny_run), tmp_path / "bag")
    options = {"cache_dir": str(tmp_path / "cache")}
    first = read_rosbag(bag, options)
    image = first.image_path(1)
    whole = image.read_bytes()
    image.write_bytes(whole[:10])
    with pytest.warns(UserWarning, match=rf"bag frame cache {re.escape(str(first.root))} is damaged"):
        again = read_rosbag(bag, options)
    assert again.root == first.root and again.image_path(1).read_bytes() == whole
