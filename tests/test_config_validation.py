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

from tcp.data.runlog import RunLogWriter, read_runlog
from tcp.core.errors import ConfigError, InputError
from tcp.robot.camera import Calibration, thesis_calibration
from tcp.robot.geometry import RobotGeometry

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
    # the regressor (once built only at fit time, after the data) and the simulator's overrides (their types)
    ("regressor.max_iter=0", "regressor.max_iter", "0"),
    ("regressor.max_iter=-3", "regressor.max_iter", "-3"),
    ("regressor=svgp regressor.lr=-1", "regressor.lr", "-1"),
    ("+regressor.kernel.lengthscale=1", "regressor.kernel", "lengthscale"),  # an option the kernel lacks
    ("regressor.kernel._target_=tcp.core.io.write_text_atomic", "regressor.kernel._target_", "write_text_atomic"),
    ("+data.sim.speed=fast", "data.sim.speed", "'fast'"),  # a str for a float
    ("+data.sim.speed=true", "data.sim.speed", "True"),  # a bool is not a number
    ("+data.sim.seed=x", "data.sim.seed", "'x'"),
    ("+data.sim.seed=1.5", "data.sim.seed", "1.5"),  # a float for an int
    ("+data.sim.terrain_types=3", "data.sim.terrain_types", "3"),  # a number for a list
    ("+data.sim.speed=0", "data.sim.speed", "0"),  # SimConfig.validate's range check names the data.sim key
    ("features.speed=fast", "features.speed", "fast"),  # the schema's bool
    ("+features.foo=1", "features.foo", "foo"),
    # sizes a value derives (issue 27 item 3): a 250,000,000 x 100,000,000 pixel ROI patch, refused before any data
    ("roi.resolution=1e-9", "roi.resolution=1e-09", "250000000"),
]


def train_fails(tcp_exe, tmp_path, *overrides, env=None):
    cache = tmp_path / "cache"
    cache.mkdir()
    extra, env = env or {}, {**os.environ, "TCP_CACHE_DIR": str(cache)}
    env.pop("HYDRA_FULL_ERROR", None)
    env.update(extra)
    t0 = time.perf_counter()
    try:
        r = subprocess.run(
            [tcp_exe, "train", *TRAIN_ARGS, *overrides],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"tcp train {' '.join(overrides)} ran for 120 s instead of failing at once")
    return r, time.perf_counter() - t0, cache


TRAIN_ARGS = ("data=sim_small", "+data.sim.frames_per_run=12", "tracking=none", "progress=false")

# One fresh Python process runs `tcp train` (tcp.cli.main, what the console script calls) once per bad value,
# each in its own folder with its own empty cache: the same check as a process per value, without paying the
# interpreter's start-up and imports 25 times. (tests/test_cli.py and the tests below still run the console
# script itself.)
BATCH = """
import io, json, os, sys, time, traceback
from pathlib import Path
from tcp.cli import main
root, overrides, train_args = Path(sys.argv[1]), json.loads(sys.argv[2]), json.loads(sys.argv[3])  # main() sets sys.argv
out = []
for i, override in enumerate(overrides):
    work = root / str(i)
    cache = work / "cache"
    cache.mkdir(parents=True)
    os.environ["TCP_CACHE_DIR"] = str(cache)
    os.chdir(work)
    err, stdout, stderr = io.StringIO(), sys.stdout, sys.stderr
    sys.stdout, sys.stderr = io.StringIO(), err
    t0 = time.perf_counter()
    try:
        code = main(["train", *train_args, *override.split()])
    except SystemExit as e:
        code = e.code
    except BaseException:
        code = "raised"
        err.write(traceback.format_exc())
    finally:
        sys.stdout, sys.stderr = stdout, stderr
    out.append({"code": code, "stderr": err.getvalue(), "elapsed": time.perf_counter() - t0,
                "touched": sorted(p.name for p in cache.iterdir() if p.name in ("sim", "features"))})
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def bad_value_runs(tmp_path_factory):
    import json
    import sys

    d = tmp_path_factory.mktemp("bad-values")
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    r = subprocess.run(
        [sys.executable, "-c", BATCH, str(d), json.dumps([b[0] for b in BAD_VALUES]), json.dumps(TRAIN_ARGS)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return dict(zip((b[0] for b in BAD_VALUES), json.loads(r.stdout.strip().splitlines()[-1])))


@pytest.mark.slow  # tcp train in a Python process, once per bad value
@pytest.mark.parametrize("override,key,value", BAD_VALUES, ids=[b[0] for b in BAD_VALUES])
def test_bad_value_fails_before_any_data_in_one_line(bad_value_runs, override, key, value):
    r = bad_value_runs[override]
    assert r["code"] not in (0, None), r["stderr"][-2000:]
    assert not r["touched"], f"data was simulated or processed: {r['touched']}"
    assert "Traceback" not in r["stderr"], r["stderr"][-3000:]
    lines = r["stderr"].strip().splitlines()
    assert len(lines) == 1, r["stderr"][-3000:]
    assert lines[0].startswith("tcp train: error: ") and key in lines[0] and value in lines[0], lines[0]
    assert r["elapsed"] < 60  # composition and the check only: nothing was simulated


def test_full_error_keeps_the_traceback(tcp_exe, tmp_path):
    r, _, cache = train_fails(tcp_exe, tmp_path, "pairing.combine=mean", env={"HYDRA_FULL_ERROR": "1"})
    assert r.returncode != 0 and "Traceback" in r.stderr and "pairing.combine" in r.stderr
    assert not (cache / "sim").exists()


def test_a_typo_in_a_yaml_overlay_is_refused_at_composition(tmp_path):
    from hydra import compose, initialize_config_dir

    from tcp.core import plugins
    from tcp.cli import conf_dir

    plugins.register_stages(conf_dir())
    conf = tmp_path / "conf"
    shutil.copytree(conf_dir(), conf)
    (conf / "experiment" / "typo.yaml").write_text("# @package _global_\npairing:\n  windw: origin\n")
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        with pytest.raises(Exception, match=r"windw"):
            compose(config_name="train", overrides=["experiment=typo"])


def test_a_typo_in_a_yaml_overlay_is_one_line_with_the_allowed_keys(tcp_exe, tmp_path):
    from tcp.cli import conf_dir

    conf = tmp_path / "conf"
    shutil.copytree(conf_dir(), conf)
    (conf / "experiment" / "typo.yaml").write_text("# @package _global_\npairing:\n  windw: origin\n")
    r, _, cache = train_fails(tcp_exe, tmp_path, "experiment=typo", env={"TCP_CONF_DIR": str(conf)})
    assert r.returncode != 0 and not (cache / "sim").exists()
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("tcp train: error: In 'experiment/typo'") and "pairing.windw" in line, line
    assert line.endswith("allowed: window, combine, min_speed, max_imu_gap"), line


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


@pytest.mark.parametrize(
    "edit,named",
    [
        (lambda d: d.__setitem__("colour", "red"), "'colour'"),
        (lambda d: d["frames"].__setitem__("time_ofset", 0.5), "'frames.time_ofset'"),
        (lambda d: d["imu"].__setitem__("units", "g"), "'imu.units'"),
        (lambda d: d["odometry"].__setitem__("kinds", "wheels"), "'odometry.kinds'"),
    ],
    ids=["top", "frames", "imu", "odometry"],
)
def test_unknown_run_yaml_key_is_refused(tmp_path, edit, named):
    root = small_log(tmp_path / "run", extra_meta={"simulator": {"version": 1}})
    read_runlog(root)  # what the writer (and the simulator's extra_meta) writes is read back
    edit_run_yaml(root, edit)
    with pytest.raises(InputError, match=rf"run\.yaml: unknown field {named}.*allowed"):
        read_runlog(root)


def test_misspelt_camera_field_is_refused():
    d = {**thesis_calibration().to_dict(), "distorsion": [0.1, 0.0, 0.0, 0.0]}
    d.pop("distortion")
    with pytest.raises(InputError, match=r"run\.yaml: unknown field 'camera\.distorsion'.*distortion"):
        Calibration.from_dict(d, source="run.yaml")


def test_output_dir_outside_hydra_is_fresh_for_every_run(tmp_path, monkeypatch):
    from tcp.core.jobplace import JobPlace

    monkeypatch.chdir(tmp_path)
    place = JobPlace.here()  # where tcp.experiment.run(cfg) runs without a place (outside Hydra)
    a, b = place.output(), place.output()
    assert a != b and a.name != "latest" and b.name != "latest"
    assert a.is_dir() and b.is_dir() and not any(a.iterdir())


# -- the schemas and the check, in process -------------------------------------------------------------


def compose_train(overrides=()):
    from hydra import compose, initialize_config_dir

    from tcp.core import plugins
    from tcp.cli import conf_dir

    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose(config_name="train", overrides=list(overrides))


def test_the_schemas_hold_the_code_s_sets():
    from tcp.core import schema
    from tcp.core import uri as tracking
    from tcp.data.sources import data_sources
    from tcp.data.splits import KINDS

    assert list(schema.SPLIT_SCHEMAS) == list(KINDS)
    assert all(node().kind == kind for kind, node in schema.SPLIT_SCHEMAS.items())
    assert sorted(data_sources()) == ["folder", "sim"]
    assert {k: v.keys for k, v in data_sources().items()} == {"folder": ("paths", "bag"), "sim": ("preset", "sim")}
    assert tuple(schema.field_names(schema.TrackingConfig)) == tracking._TRACKING_KEYS
    assert schema.TrackingConfig() == schema.TrackingConfig(**vars(tracking.TrackingSettings()))


@pytest.mark.parametrize(
    "group", ["data", "robot", "pairing", "features", "split", "tracking", "experiment", "debug", "sweep"]
)
def test_every_yaml_option_passes_the_check(group):
    from tcp.cli import conf_dir
    from tcp.experiment import check_config

    for option in sorted(p.stem for p in (conf_dir() / group).glob("*.yaml")):
        extra = ["data.paths=[/some/run]"] if (group, option) == ("data", "folder") else []
        check_config(compose_train([f"{group}={option}", *extra]))


def test_the_schemas_keep_the_composed_values():
    from omegaconf import OmegaConf

    from tcp.core import schema

    cfg = compose_train()
    assert OmegaConf.get_type(cfg) is schema.TrainConfig and OmegaConf.get_type(cfg.pairing) is schema.PairingConfig
    assert OmegaConf.to_container(cfg.pairing) == {
        "window": "wheels",
        "combine": "none",
        "min_speed": 0.05,
        "max_imu_gap": 0.05,
    }
    assert OmegaConf.to_container(compose_train(["split=blocked", "seed=4"]).split, resolve=True) == {
        "kind": "blocked",
        "test_fraction": None,
        "block_length": 10.0,
        "buffer_m": 0.0,
        "folds": 1,
        "repeats": 1,
        "validation_folds": 0,
        "seed": 4,
    }
    assert OmegaConf.to_container(compose_train(["tracking=none"]).tracking) == {
        "enabled": False,
        "uri": None,
        "experiment": "tcp",
        "run_name": None,
    }
    assert cfg.min_class_samples == 10 and list(cfg.report_cd_gates) == [0.35, 0.4, 0.45, 0.5] and cfg.workers is None


@pytest.mark.parametrize(
    "edit,message",
    [
        (
            lambda d: d["split"].__setitem__("block_length", 3.0),
            r"split\.block_length: unknown key 'block_length'.*allowed: kind, test_fraction, folds, repeats, validation_folds, seed",
        ),
        (lambda d: d["split"].__setitem__("kind", "by_run"), r"split\.test_fraction: unknown key"),
        (lambda d: d.__setitem__("report_cd_gates", [0.4, -1]), r"report_cd_gates=\[0\.4, -1\]: -1 is out of range"),
        (lambda d: d["robot"].__setitem__("wheel_radius", -1), r"robot.*wheel_radius.*> 0"),
        (lambda d: d["data"].__setitem__("paths", ["/x"]), r"data\.paths: unknown key for data\.source='sim'"),
        (
            lambda d: d["data"].__setitem__("sim", {"frames_per_run": 0}),
            r"sim\.frames_per_run: must be an integer >= 1",
        ),
        (lambda d: d["tracking"].__setitem__("experiment", ""), r"tracking\.experiment"),
        (lambda d: d["tracking"].__setitem__("url", "x"), r"tracking\.url: unknown key 'url'.*allowed: enabled, uri"),
        (lambda d: d.pop("pairing"), r"pairing: missing"),
        (lambda d: d.__setitem__("seed", -2), r"seed=-2 is not allowed"),
        (lambda d: d["split"].__setitem__("seed", "x"), r"split\.seed='x'"),
        (lambda d: d["regressor"].__setitem__("max_iter", 0), r"regressor\.max_iter=0: must be >= 1"),
        (
            lambda d: d["regressor"]["kernel"].__setitem__("scale", 2.0),
            r"regressor\.kernel: unknown option\(s\) \['scale'\]",
        ),
        (
            lambda d: d["data"].__setitem__("sim", {"speed": "fast"}),
            r"data\.sim\.speed='fast': expected a number \(float\)",
        ),
        (
            lambda d: d["features"].__setitem__("speed", "yes"),
            r"^features\.speed='yes' is not allowed; allowed: true or false$",
        ),
        (
            lambda d: d["features"].__setitem__("sped", True),
            r"^features\.sped: unknown key 'sped' in features; allowed: speed$",
        ),
        (lambda d: d.pop("features"), r"^features: missing"),
    ],
    ids=[
        "split-key",
        "split-kind-keys",
        "cd-gates",
        "robot",
        "data-key",
        "sim",
        "tracking",
        "tracking-key",
        "missing",
        "seed",
        "split-seed-type",
        "regressor",
        "kernel-key",
        "sim-type",
        "features-type",
        "features-key",
        "features-missing",
    ],
)
def test_check_config_names_the_key(edit, message):
    from omegaconf import OmegaConf

    from tcp.core.errors import TcpError
    from tcp.experiment import check_config

    d = OmegaConf.to_container(compose_train(), resolve=True)
    edit(d)
    with pytest.raises(TcpError, match=message):
        check_config(d)


@pytest.mark.parametrize(
    "override,message",
    [
        ({"speed": "fast"}, r"^data\.sim\.speed='fast': expected a number \(float\), got str$"),
        ({"speed": True}, r"^data\.sim\.speed=True: expected a number \(float\), got bool$"),
        ({"seed": 1.5}, r"^data\.sim\.seed=1\.5: expected an integer, got float$"),
        ({"n_runs": False}, r"^data\.sim\.n_runs=False: expected an integer, got bool$"),
        ({"image_format": 3}, r"^data\.sim\.image_format=3: expected a string, got int$"),
        ({"terrain_types": "gravel"}, r"^data\.sim\.terrain_types='gravel': expected a list, got str$"),
        ({"terrain_types": ["gravel", 2]}, r"^data\.sim\.terrain_types\[1\]=2: expected a string, got int$"),
        ({"terrain_hurst": [0.5, "x"]}, r"^data\.sim\.terrain_hurst\[1\]='x': expected a number \(float\), got str$"),
        ({"sky_rgb": [1, 2, None]}, r"^data\.sim\.sky_rgb\[2\]=None: expected a number \(float\), got NoneType$"),
    ],
    ids=[
        "str-float",
        "bool-float",
        "float-int",
        "bool-int",
        "int-str",
        "str-list",
        "list-element",
        "list-number",
        "none",
    ],
)
def test_sim_overrides_are_type_checked(override, message):
    from tcp.sim.source import sim_config

    with pytest.raises(ConfigError, match=message):
        sim_config({"preset": "small", "sim": override})


def test_sim_overrides_of_the_right_type_are_kept():
    from tcp.sim import SimConfig
    from tcp.sim.source import sim_config

    cfg = sim_config(
        {
            "preset": "small",
            "sim": {"speed": 1, "seed": 3, "terrain_hurst": (1, 0.5, 1, 1, 1, 1, 1, 1), "image_format": "png"},
        }
    )
    assert cfg.speed == 1.0 and type(cfg.speed) is float  # an int for a float field, stored as the float it means
    assert cfg.seed == 3 and cfg.image_format == "png"
    assert cfg.terrain_hurst == [1.0, 0.5, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0] and type(cfg.terrain_hurst) is list
    with pytest.raises(ConfigError, match=r"^data\.sim\.frames_per_run: must be an integer >= 1, got 0$"):
        sim_config({"preset": "small", "sim": {"frames_per_run": 0}}).validate("data.sim")
    with pytest.raises(ConfigError, match=r"^sim\.speed: must be > 0, got -1\.0$"):  # outside train: the plain name
        SimConfig.from_dict({"speed": -1.0})
    with pytest.raises(ConfigError, match=r"^sim\.seed='x': expected an integer, got str$"):
        SimConfig.from_dict({"seed": "x"})


def test_pairing_refuses_a_negative_min_speed():
    from tcp.data.pairing import pair_frames

    t = np.linspace(0, 10, 101)
    with pytest.raises(ValueError, match=r"pairing\.min_speed must be a finite number >= 0"):
        pair_frames(t[::10], t, t, 0.2 * t, 0.4, 3.3, 0.27, min_speed=-3)
