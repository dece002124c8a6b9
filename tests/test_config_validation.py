"""Every config value is checked before any data is touched, and a mistake is one line (issue 12, defect 6).

``tcp train`` composes the config, checks every value in one pass, and only then simulates or reads data;
each test here runs on a fresh, empty cache folder and asserts that nothing was simulated or processed
(no ``sim/`` or ``features/`` folder appeared) and that stderr is the single line
``tcp train: error: <message>`` naming the key and the bad value, without a traceback.
"""

import os
import shutil
import subprocess
import time

import numpy as np
import pytest
import yaml

from tcp.camera import Calibration, thesis_calibration
from tcp.data.runlog import RunLogWriter, read_runlog
from tcp.errors import InputError
from tcp.geometry import RobotGeometry

# (override, the key the message must name, the bad value it must show)
BAD_VALUES = [
    ("pairing.combine=mean", "pairing.combine", "mean"),
    ("split.kind=randm", "split.kind", "randm"),
    ("split.test_fraction=1.5", "split.test_fraction", "1.5"),
    ("min_class_samples=0", "min_class_samples", "0"),
    ("pairing.min_speed=-3", "pairing.min_speed", "-3"),
    ("pairing.window=both", "pairing.window", "both"),
    ("pairing.max_imu_gap=0", "pairing.max_imu_gap", "0"),
    ("pairing.foo=1", "pairing.foo", "foo"),  # Hydra's own error for a key the schema lacks
    ("+pairing.foo=1", "pairing.foo", "foo"),  # appended past the schema: the validation pass refuses it
    ("pairing.min_speed=fast", "pairing.min_speed", "fast"),  # a type error from the schema
    ("split=blocked split.block_length=-1", "split.block_length", "-1"),
    ("workers=0", "workers", "0"),
]


def train_fails(tcp_exe, tmp_path, *overrides, env=None):
    cache = tmp_path / "cache"
    cache.mkdir()
    extra, env = env or {}, {**os.environ, "TCP_CACHE_DIR": str(cache)}
    env.pop("HYDRA_FULL_ERROR", None)
    env.update(extra)
    t0 = time.perf_counter()
    try:
        r = subprocess.run([tcp_exe, "train", "data=sim_small", "+data.sim.frames_per_run=12", "tracking=none",
                            "progress=false", *overrides], cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=120)
    except subprocess.TimeoutExpired:
        pytest.fail(f"tcp train {' '.join(overrides)} ran for 120 s instead of failing at once")
    return r, time.perf_counter() - t0, cache


@pytest.mark.xfail(strict=True, reason="issue 12 defect 6: config values checked only after the data is processed")
@pytest.mark.parametrize("override,key,value", BAD_VALUES, ids=[b[0] for b in BAD_VALUES])
def test_bad_value_fails_before_any_data_in_one_line(tcp_exe, tmp_path, override, key, value):
    r, elapsed, cache = train_fails(tcp_exe, tmp_path, *override.split())
    assert r.returncode != 0, r.stdout[-2000:]
    assert not (cache / "sim").exists() and not (cache / "features").exists(), "data was simulated or processed"
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr[-3000:]
    assert lines[0].startswith("tcp train: error: ") and key in lines[0] and value in lines[0], lines[0]
    assert elapsed < 60  # start-up (imports, composition) only: nothing was simulated


@pytest.mark.xfail(strict=True, reason="issue 12 defect 6: a caught value error prints a Hydra traceback")
def test_full_error_keeps_the_traceback(tcp_exe, tmp_path):
    r, _, cache = train_fails(tcp_exe, tmp_path, "pairing.combine=mean", env={"HYDRA_FULL_ERROR": "1"})
    assert r.returncode != 0 and "Traceback" in r.stderr and "pairing.combine" in r.stderr
    assert not (cache / "sim").exists()


@pytest.mark.xfail(strict=True, reason="issue 12 defect 6: a typo in a YAML overlay is accepted silently")
def test_a_typo_in_a_yaml_overlay_is_refused_at_composition(tmp_path):
    from hydra import compose, initialize_config_dir

    from tcp import plugins
    from tcp.cli import conf_dir

    plugins.register_stages(conf_dir())
    conf = tmp_path / "conf"
    shutil.copytree(conf_dir(), conf)
    (conf / "experiment" / "typo.yaml").write_text("# @package _global_\npairing:\n  windw: origin\n")
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        with pytest.raises(Exception, match=r"windw"):
            compose(config_name="train", overrides=["experiment=typo"])


def small_log(root, extra_meta=None):
    w = RunLogWriter(root, "unit", thesis_calibration(), RobotGeometry(), image_format="png")
    w.add_frame(1.0, np.zeros((1080, 1920, 3), np.uint8))
    t = np.arange(0, 3, 0.01)
    w.set_imu(t, np.ones(t.size), unit="g")
    w.set_wheels(t, np.full(t.size, 2.0), np.full(t.size, 2.0))
    w.extra_meta.update(extra_meta or {})
    return w.close()


def edit_run_yaml(root, fn):
    p = root / "run.yaml"
    d = yaml.safe_load(p.read_text())
    fn(d)
    p.write_text(yaml.safe_dump(d, sort_keys=False))


@pytest.mark.xfail(strict=True, reason="issue 12 defect 6: an unknown key in run.yaml is accepted silently")
@pytest.mark.parametrize("edit,named", [
    (lambda d: d.__setitem__("colour", "red"), "'colour'"),
    (lambda d: d["frames"].__setitem__("time_ofset", 0.5), "'frames.time_ofset'"),
    (lambda d: d["imu"].__setitem__("units", "g"), "'imu.units'"),
    (lambda d: d["odometry"].__setitem__("kinds", "wheels"), "'odometry.kinds'"),
], ids=["top", "frames", "imu", "odometry"])
def test_unknown_run_yaml_key_is_refused(tmp_path, edit, named):
    root = small_log(tmp_path / "run", extra_meta={"simulator": {"version": 1}})
    read_runlog(root)  # what the writer (and the simulator's extra_meta) writes is read back
    edit_run_yaml(root, edit)
    with pytest.raises(InputError, match=rf"run\.yaml: unknown field {named}.*allowed"):
        read_runlog(root)


@pytest.mark.xfail(strict=True, reason="issue 12 defect 6: a misspelt camera.distorsion is accepted (distortion ignored)")
def test_misspelt_camera_field_is_refused():
    d = {**thesis_calibration().to_dict(), "distorsion": [0.1, 0.0, 0.0, 0.0]}
    d.pop("distortion")
    with pytest.raises(InputError, match=r"run\.yaml: unknown field 'camera\.distorsion'.*distortion"):
        Calibration.from_dict(d, source="run.yaml")


@pytest.mark.xfail(strict=True, reason="issue 12 defect 9: outside Hydra the outputs go to a fixed outputs/runs/latest")
def test_output_dir_outside_hydra_is_fresh_for_every_run(tmp_path, monkeypatch):
    from omegaconf import OmegaConf

    from tcp.experiment import output_dir

    monkeypatch.chdir(tmp_path)
    cfg = OmegaConf.create({"seed": 0})
    a, b = output_dir(cfg), output_dir(cfg)
    assert a != b and a.name != "latest" and b.name != "latest"
    assert a.is_dir() and b.is_dir() and not any(a.iterdir())
