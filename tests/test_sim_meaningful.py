"""Simulator v1 makes the method meaningful (issue 2): on data=sim_small, ROIs holding a stone ride
rougher and look less uniform than stone-free ROIs, measured through the real pipeline stages."""

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from tcp.core import plugins
from tcp.cli import conf_dir
from tcp.data.dataset import build_samples
from tcp.data.sources import resolve_runs
from tcp.experiment import STAGE_KINDS, build_stages

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def samples():
    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=sim_small"])
    stages = build_stages(cfg)
    runs = resolve_runs(OmegaConf.to_container(cfg.data, resolve=True), progress=False)
    cfgs = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in STAGE_KINDS}
    return cfg, build_samples(runs, stages, cfgs, OmegaConf.to_container(cfg.pairing), progress=False)


def test_stone_rois_ride_rougher_and_look_less_uniform(samples):
    cfg, s = samples
    assert s.has_truth
    stone = s.truth_artifact
    assert 10 <= stone.sum() <= len(s) - 10, "sim_small must hold both stone and stone-free ROIs"
    p2p_stone, p2p_free = np.median(s.y[stone]), np.median(s.y[~stone])
    own = s.top_cd[np.arange(len(s)), s.side]  # each ROI's own CD values
    count = (own > cfg.tnud.cd_gate).sum(axis=1)
    # the stored top values are enough to count every pixel above the gate up to K of them
    cnt_stone, cnt_free = np.median(count[stone]), np.median(count[~stone])
    print(f"\nsim_small: {stone.sum()} stone ROIs, {(~stone).sum()} stone-free ROIs")
    print(
        f"median peak-to-peak: stone {p2p_stone:.3f} g, stone-free {p2p_free:.3f} g, ratio {p2p_stone / p2p_free:.2f}"
    )
    ratio = cnt_stone / cnt_free if cnt_free else float("inf")
    print(
        f"median refined-map pixels above CD_gate={cfg.tnud.cd_gate}: stone {cnt_stone:.0f}, stone-free {cnt_free:.0f}, ratio {ratio:.2f}"
    )
    assert p2p_stone >= 2 * p2p_free
    assert cnt_stone > 0 and cnt_stone >= 2 * cnt_free
