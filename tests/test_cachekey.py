"""Cache keys that change when results would, and only then (issue 12 defect 8)."""

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.conftest import REPO


def _flip_byte(path: Path, offset: int = -5, keep_mtime: bool = False) -> None:
    """Change one byte of ``path`` in place (same size); optionally put the old mtime back."""
    st = path.stat()
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))
    if keep_mtime:
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert path.stat().st_size == st.st_size


def _run_folder(root: Path) -> Path:
    """A run-log folder as the fingerprint sees it: run.yaml, the tables, images and truth."""
    (root / "images").mkdir(parents=True)
    (root / "truth").mkdir()
    (root / "run.yaml").write_text("name: r0\n")
    (root / "frames.csv").write_text("frame_id,t,file\n0,0.0,images/000000.jpg\n1,0.1,images/000001.jpg\n")
    (root / "imu.csv").write_text("t,az\n0.0,1.0\n0.1,1.0\n")
    for i in range(2):
        (root / "images" / f"{i:06d}.jpg").write_bytes(bytes(range(256)) * 8)
    (root / "truth" / "frames.csv").write_text("frame_id,t,z_true\n0,0.0,0.0\n")
    return root


def _bag_folder(root: Path) -> Path:
    root.mkdir(parents=True)
    (root / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (root / "bag_0.db3").write_bytes(bytes(range(256)) * 16)
    return root


@pytest.mark.xfail(strict=True, reason="issue 12 defect 8: the run-log fingerprint hashes image names and sizes only")
@pytest.mark.parametrize("changed", ["images/000001.jpg", "truth/frames.csv"])
def test_rerecorded_run_of_the_same_sizes_gets_a_new_fingerprint(tmp_path, changed):
    from tcp.data.sources import fingerprint_runs

    run = _run_folder(tmp_path / "run_000")
    before = fingerprint_runs([run])
    _flip_byte(run / changed)
    assert fingerprint_runs([run]) != before


@pytest.mark.xfail(strict=True, reason="issue 12 defect 8: the bag fingerprint hashes file names and sizes only")
def test_rerecorded_bag_of_the_same_size_gets_a_new_fingerprint(tmp_path):
    from tcp.data.sources import fingerprint_runs

    bag = _bag_folder(tmp_path / "bag")
    before = fingerprint_runs([bag])
    _flip_byte(bag / "bag_0.db3", offset=100)
    assert fingerprint_runs([bag]) != before


@pytest.mark.xfail(strict=True, reason="issue 12 defect 8: the bag frame cache key uses file names, sizes and mtimes")
def test_bag_frame_cache_key_follows_content_with_the_mtime_put_back(tmp_path):
    from tcp.data.rosbag import _cache_key

    bag = _bag_folder(tmp_path / "bag")
    side = tmp_path / "none.yaml"
    before = _cache_key(bag, side, "/camera/image")
    _flip_byte(bag / "bag_0.db3", offset=100, keep_mtime=True)
    assert _cache_key(bag, side, "/camera/image") != before


KEYS_SCRIPT = textwrap.dedent(r'''
    import json, sys
    from pathlib import Path
    import numpy as np
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf
    import tcp
    from tcp import plugins
    from tcp.cli import conf_dir
    from tcp.data.dataset import _per_run_key, stage_key
    from tcp.data.sources import sim_cache_key
    from tcp.experiment import build_stages, container
    from tcp.model import FitCache
    from tcp.sim import sim_small_config

    pkg = Path(tcp.__file__).parent
    assert str(pkg).startswith(sys.argv[1]), pkg  # the copy is the tcp imported
    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=sim_small"])
    stages = build_stages(cfg)
    stage_cfgs = {k: container(cfg[k]) for k in ("tnud", "roi", "descriptor", "motion")}
    X, y = np.arange(6.0).reshape(3, 2), np.arange(3.0)

    def keys():
        return {"sim": sim_cache_key(sim_small_config()),
                "features": stage_key(_per_run_key(stages, stage_cfgs, container(cfg.pairing))),
                "fit": FitCache(Path(sys.argv[1]) / "fits", container(cfg.regressor)).key(X, y)}

    def edit(rel, text):
        with open(pkg / rel, "a") as f:
            f.write(text)

    out = {"start": keys()}
    edit("compare.py", "\n_CACHEKEY_TEST = 1\n")
    out["compare"] = keys()
    edit("stages/regressor.py", "\n# a comment changes no result\n")
    out["comment"] = keys()
    edit("stages/regressor.py", "\n_CACHEKEY_TEST = 1\n")
    out["regressor"] = keys()
    edit("stages/roi.py", "\n_CACHEKEY_TEST = 1\n")
    out["roi"] = keys()
    edit("sim/render.py", "\n_CACHEKEY_TEST = 1\n")
    out["render"] = keys()
    print(json.dumps(out))
''')


@pytest.fixture(scope="module")
def keys_after_edits(tmp_path_factory):
    """Cache keys computed by a copy of tcp's source, after each of a series of edits to the copy."""
    d = tmp_path_factory.mktemp("tcp-copy")
    shutil.copytree(REPO / "src" / "tcp", d / "src" / "tcp", ignore=shutil.ignore_patterns("__pycache__"))
    (d / "keys.py").write_text(KEYS_SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(d / "src"), "TCP_CONF_DIR": str(REPO / "conf"),
           "TCP_CACHE_DIR": str(d / "cache"), "PYTHONDONTWRITEBYTECODE": "1"}
    r = subprocess.run([sys.executable, str(d / "keys.py"), str(d)], env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_editing_compare_or_a_comment_leaves_every_cache_valid(keys_after_edits):
    k = keys_after_edits
    assert k["compare"] == k["start"]
    assert k["comment"] == k["start"]


@pytest.mark.xfail(strict=True, reason="issue 12 defect 8: cache keys do not follow the source of the code they depend on")
def test_a_code_change_that_alters_results_changes_its_caches_keys_only(keys_after_edits):
    k = keys_after_edits
    assert k["regressor"]["fit"] != k["comment"]["fit"]
    assert k["regressor"]["features"] == k["comment"]["features"] and k["regressor"]["sim"] == k["comment"]["sim"]
    assert k["roi"]["features"] != k["regressor"]["features"]
    assert k["roi"]["fit"] == k["regressor"]["fit"] and k["roi"]["sim"] == k["regressor"]["sim"]
    assert k["render"]["sim"] != k["roi"]["sim"]
    assert k["render"]["fit"] == k["roi"]["fit"]
