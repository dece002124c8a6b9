"""No write destroys what it did not create (issue 12): `tcp simulate` into a folder that holds data,
names from files as path parts (run names, MLflow tags), and training's figures beside the user's data."""

from __future__ import annotations

import dataclasses
import re
import shutil

import numpy as np
import pytest
import yaml

from tcp.cli import main
from tcp.data.runlog import read_runlog
from tcp.core.errors import InputError
from tcp.core.io import safe_name
from tcp.sim import sim_small_config, simulate_run
from tests.helpers import sim_small_pipeline

pytestmark = (
    pytest.mark.slow
)  # simulated runs written, overwritten and cached whole (tcp simulate, the caches, tcp compare)


def listing(root):
    """Every path under ``root`` (relative) with its bytes for files: a snapshot to compare."""
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))}


def simulate_args(out, seed, *extra):
    return ["simulate", "--out", str(out), "--runs", "1", "--frames", "2", "--seed", str(seed), *extra]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One simulated run log of three frames (with truth/)."""
    return simulate_run(dataclasses.replace(sim_small_config(), frames_per_run=3), 0, tmp_path_factory.mktemp("tiny"))


# ---- defect 2: tcp simulate --out into a folder that holds a run ----------------------------------------


def test_simulate_refuses_a_folder_with_a_run_and_overwrite_swaps_a_complete_run(tmp_path, capsys):
    out = tmp_path / "data"
    assert main(simulate_args(out, 1)) == 0
    note = out / "run_000" / "my_notes.txt"
    note.write_text("mine")
    before = listing(out)
    capsys.readouterr()
    assert main(simulate_args(out, 2)) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(out) in err and "--overwrite" in err, err
    assert listing(out) == before and note.read_text() == "mine"
    # --overwrite replaces the run tcp simulate wrote (the note inside it included), with the complete new one
    assert main(simulate_args(out, 2, "--overwrite")) == 0
    run = read_runlog(out / "run_000")
    assert run.meta["simulator"]["config"]["seed"] == 2 and run.frame_id.tolist() == [0, 1]
    assert not note.exists()
    assert sorted(p.name for p in out.iterdir()) == ["run_000"]  # nothing left aside, no .partial


# ---- defect 5: names from files as path parts -------------------------------------------------------------


@pytest.mark.parametrize("text", ["run_000", "a.b-c_D9", "..x", "-x"])
def test_safe_name_keeps_a_safe_name(text):
    assert safe_name(text) == text


@pytest.mark.parametrize(
    "text", ["", ".", "..", "../../escape", "/abs/escape", "a/b", "a\\b", "Gelände", "a b", "x" * 300, "nul\x00byte"]
)
def test_safe_name_makes_one_harmless_component(text):
    name = safe_name(text)
    assert name not in ("", ".", "..") and re.fullmatch(r"[A-Za-z0-9._-]+", name), name
    assert len(name) <= 64 + 9 and name != text
    assert name == safe_name(text)  # deterministic: cache file names are stable


def test_safe_name_keeps_distinct_names_distinct():
    names = ["a/b", "a b", "a_b-x", "a\\b", "a:b", "..", ".", "", "_"]
    assert len({safe_name(n) for n in names}) == len(names)
    assert safe_name("x" * 300) != safe_name("x" * 301)


@pytest.fixture(scope="module")
def stages():
    return sim_small_pipeline()


@pytest.mark.parametrize("hostile", ["../../../escape", "ABSOLUTE/escape"])
def test_a_run_name_writes_nothing_outside_the_feature_cache(tiny_run, stages, tmp_path, monkeypatch, hostile):
    from tcp.data.dataset import build_samples

    cache = tmp_path / "a" / "b" / "cache"
    monkeypatch.setenv("TCP_CACHE_DIR", str(cache))
    name = hostile.replace("ABSOLUTE", str(tmp_path / "outside"))
    run = tmp_path / "logs" / "run_x"
    shutil.copytree(tiny_run, run)
    meta = yaml.safe_load((run / "run.yaml").read_text())
    meta["name"] = name
    (run / "run.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    before = listing(tmp_path)
    built, cfgs, pairing = stages
    first = build_samples([run], built, cfgs, pairing, workers=1, progress=False)
    new = sorted(set(listing(tmp_path)) - set(before))
    allowed = (cache / "features", cache / "digests")  # the features, and the index of the input files' hashes
    outside = [
        p
        for p in new
        if not any(a.is_relative_to(tmp_path / p) or (tmp_path / p).resolve().is_relative_to(a) for a in allowed)
    ]
    assert outside == [], outside
    assert [p for p in new if p.endswith(".npz")], "the run's features are cached"
    assert {k: v for k, v in listing(tmp_path).items() if k in before} == before
    second = build_samples([run], built, cfgs, pairing, workers=1, progress=False)  # served from the cache
    assert second.report["cache"]["hits"] == 1 and (second.X == first.X).all()


def _store_with_hostile_descriptor(tmp_path, descriptor):
    from mlflow.tracking import MlflowClient

    d = tmp_path / "store"
    uri = f"sqlite:///{d / 'mlflow.db'}"
    d.mkdir()
    client = MlflowClient(tracking_uri=uri)
    exp = client.create_experiment("hostile", artifact_location=str(d / "artifacts"))
    run = client.create_run(exp, tags={"stage.descriptor": descriptor, "stage.kernel": "RBFKernel"}, run_name="r")
    rid = run.info.run_id
    client.log_param(rid, "tnud.cd_gate", "0.4")
    for k, v in {"tnud.all.rmse": 0.2, "pooled.all.rmse": 0.3, "n.train.uniform": 3}.items():
        client.log_metric(rid, k, v)
    client.log_text(rid, "\x89PNG not really", "texture_pca.png")
    client.set_terminated(rid)
    return uri


@pytest.mark.parametrize("descriptor", ["../../escape", "/escape", "sub/../../../escape"])
def test_compare_keeps_a_hostile_descriptor_tag_inside_its_folder(tmp_path, descriptor, capsys):
    from tcp.reporting import compare as cmp

    uri = _store_with_hostile_descriptor(tmp_path, descriptor)
    out = tmp_path / "work" / "cmp"
    (out / "texture_pca_sub").mkdir(parents=True)  # a folder of that name lets the tag climb out today
    before = listing(tmp_path)
    assert cmp.main(["hostile", "--tracking-uri", uri, "--out", str(out), "--no-log"]) == 0
    after = listing(tmp_path)
    new = [p for p in set(after) - set(before) if not p.startswith("store")]
    assert all((tmp_path / p).resolve().is_relative_to(out) for p in new), sorted(new)
    pca = [p for p in new if "texture_pca" in p and p.endswith(".png")]
    assert len(pca) == 1 and (tmp_path / pca[0]).parent == out, pca


# ---- training writes only under its output and cache folders ----------------------------------------------


def test_data_figures_leave_a_users_simulated_data_folder_unchanged(tiny_run, tmp_path, monkeypatch):
    from tcp.reporting import figures

    monkeypatch.setenv("TCP_CACHE_DIR", str(tmp_path / "cache"))
    data = tmp_path / "data"
    shutil.copytree(tiny_run, data / "run_000")
    before = listing(data)
    out = figures.write_data_figures([data / "run_000"], tmp_path / "out", per_type=1, cache_key="k")
    assert [p.name for p in out] == [figures.CONTACT_SHEET, figures.ACCELERATION_TRACE]
    assert all(p.is_file() for p in out)
    assert listing(data) == before
    assert [p.name for p in (tmp_path / "cache" / "figures").iterdir()][0].startswith("k-")


# ---- the writer's rules, on tiny logs ----------------------------------------------------------------------


def tiny_log(root, value=0, overwrite=False, close=True):
    from tcp.data.runlog import RunLogWriter
    from tcp.robot.camera import thesis_calibration
    from tcp.robot.geometry import RobotGeometry

    w = RunLogWriter(root, "unit", thesis_calibration(), RobotGeometry(), image_format="png", overwrite=overwrite)
    w.add_frame(1.0, np.full((4, 6, 3), value, dtype=np.uint8))
    t = np.arange(0, 3, 0.01)
    w.set_imu(t, np.ones(t.size), unit="g")
    w.set_wheels(t, np.ones(t.size), np.ones(t.size))
    return w.close() if close else w


def test_writer_never_replaces_what_it_was_not_told_to(tmp_path):
    from tcp.data.runlog import PARTIAL_MARKER

    root = tiny_log(tmp_path / "run")
    assert not (root / PARTIAL_MARKER).exists() and sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    (root / "mine.txt").write_text("mine")
    before = listing(tmp_path)
    with pytest.raises(InputError, match=r"run: exists already"):
        tiny_log(root, 1)
    other = tmp_path / "other"
    other.mkdir()
    (other / "x.txt").write_text("x")
    with pytest.raises(InputError, match=r"other: exists and is not a tcp run log"):
        tiny_log(other, 1, overwrite=True)
    stale = tmp_path / "run2.partial"  # not the writer's (no marker): left alone
    stale.mkdir()
    (stale / "y.txt").write_text("y")
    with pytest.raises(InputError, match=r"run2\.partial: exists and is not an unfinished run log"):
        tiny_log(tmp_path / "run2", 1)
    assert (stale / "y.txt").read_text() == "y" and (other / "x.txt").read_text() == "x"
    assert {k: v for k, v in listing(tmp_path).items() if k in before} == before
    # overwrite: the old log goes only when the new one is complete
    w = tiny_log(root, 7, overwrite=True, close=False)
    assert (root / "mine.txt").read_text() == "mine"
    w.close()
    assert read_runlog(root).load_image(0).max() == 7 and not (root / "mine.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other", "run", "run2.partial"]


def test_an_interrupted_write_leaves_a_partial_the_next_writer_removes(tmp_path):
    from tcp.data.runlog import PARTIAL_MARKER

    tiny_log(tmp_path / "run", 1, close=False)  # never closed: a crash
    partial = tmp_path / "run.partial"
    assert (partial / PARTIAL_MARKER).is_file() and not (tmp_path / "run").exists()
    root = tiny_log(tmp_path / "run", 2)
    assert read_runlog(root).load_image(0).max() == 2 and not partial.exists()


def test_replace_path_moves_the_old_entry_back_when_the_swap_fails(tmp_path):
    from tcp.core.io import replace_path

    dest = tmp_path / "dest"
    dest.mkdir()
    (dest / "a.txt").write_text("old")
    with pytest.raises(FileNotFoundError):
        replace_path(tmp_path / "missing", dest)
    assert (dest / "a.txt").read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["dest"]
    new = tmp_path / "new"
    new.mkdir()
    (new / "b.txt").write_text("new")
    replace_path(new, dest)
    assert sorted(p.name for p in dest.iterdir()) == ["b.txt"] and sorted(p.name for p in tmp_path.iterdir()) == [
        "dest"
    ]


def test_simulate_overwrite_refuses_a_run_folder_it_did_not_write(tmp_path, capsys):
    out = tmp_path / "data"
    (out / "run_000").mkdir(parents=True)
    (out / "run_000" / "notes.txt").write_text("mine")
    before = listing(out)
    assert main(simulate_args(out, 1, "--overwrite")) == 1
    err = capsys.readouterr().err
    assert "run_000: exists and is not what tcp simulate writes" in err and len(err.strip().splitlines()) == 1
    assert listing(out) == before


def test_a_failed_simulate_overwrite_keeps_the_old_run(tmp_path, monkeypatch, capsys):
    from tcp.sim import simulate_dataset
    from tcp.sim.render import Renderer

    cfg = dataclasses.replace(sim_small_config(), frames_per_run=2, n_runs=1)
    (old,) = simulate_dataset(cfg, tmp_path / "data", progress=False, workers=1)
    (old / "mine.txt").write_text("mine")
    (tmp_path / "data" / "notes.txt").write_text("kept")
    before = listing(tmp_path / "data")
    real = Renderer.render

    def render(self, *a, frame_key=0, **k):
        if frame_key == 1:
            raise RuntimeError("renderer failed")
        return real(self, *a, frame_key=frame_key, **k)

    monkeypatch.setattr(Renderer, "render", render)
    with pytest.raises(RuntimeError, match="renderer failed"):
        simulate_dataset(dataclasses.replace(cfg, seed=9), tmp_path / "data", progress=False, workers=1, overwrite=True)
    after = listing(tmp_path / "data")
    assert {k: v for k, v in after.items() if not k.startswith("run_000.partial")} == before
    monkeypatch.setattr(Renderer, "render", real)
    assert (
        main(
            ["simulate", "--out", str(tmp_path / "data"), "--runs", "1", "--frames", "2", "--seed", "9", "--overwrite"]
        )
        == 0
    )
    assert "also holds" not in capsys.readouterr().err
    assert read_runlog(old).meta["simulator"]["config"]["seed"] == 9 and not (old / "mine.txt").exists()
    assert sorted(p.name for p in (tmp_path / "data").iterdir()) == ["notes.txt", "run_000"]


def test_simulate_rosbag1_overwrite_replaces_the_bag_and_its_side_file(tmp_path, capsys):
    from tcp.data.rosbag.reader import read_rosbag

    out = tmp_path / "bags"
    assert main(simulate_args(out, 1, "--format", "rosbag1")) == 0
    (out / "mine.txt").write_text("mine")
    before = listing(out)
    capsys.readouterr()
    assert main(simulate_args(out, 2, "--format", "rosbag1")) == 1
    assert "--overwrite" in capsys.readouterr().err and listing(out) == before
    assert main(simulate_args(out, 2, "--format", "rosbag1", "--overwrite")) == 0
    assert sorted(p.name for p in out.iterdir()) == ["mine.txt", "run_000.bag", "run_000.tcp_extrinsics.yaml"]
    assert (out / "mine.txt").read_text() == "mine"
    assert listing(out)["run_000.bag"] != before["run_000.bag"]
    assert read_rosbag(out / "run_000.bag").frame_id.tolist() == [0, 1]
