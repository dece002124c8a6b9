"""Every size derived from a config or model-file value is bounded, and checked up front (issue 27, item 3).

``roi.resolution=1e-9`` once passed the config check and failed after the work had started, asking OpenCV
for 75 PB; the same value inside a model file did the same at predict time. Each size a config value sets
(ROI patch pixels, TNUD pyramid levels and block side, the simulator's frames, physics steps and heightfield
cells, costmap cells, the CNN's widths) has a named limit (:mod:`tcp.core.limits`), and a value past it is
refused at start-up in one line naming the key and the size it would give.
"""

import shutil
from pathlib import Path

import pytest

from tcp.core.errors import ConfigError, InputError, TcpError
from tests.helpers import rewrite_model

FIXTURE = Path(__file__).parent / "fixtures" / "models" / "tcp.gated_model-1-predictor.npz"


def compose_train(overrides=()):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from tcp.cli import conf_dir
    from tcp.core import plugins

    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return OmegaConf.to_container(compose(config_name="train", overrides=list(overrides)), resolve=True)


# ---- the ROI patch --------------------------------------------------------------------------------------------------


def test_a_tiny_roi_resolution_is_refused_by_the_config_check_naming_the_key_and_the_size():
    from tcp.experiment.config import settings

    cfg = compose_train(["data=sim_small", "tracking=none", "roi.resolution=1e-9"])
    with pytest.raises(ConfigError) as e:
        settings(cfg)  # before any data and any MLflow run
    message = str(e.value)
    assert message.startswith("roi.resolution=1e-09: the ROI patch would be 250000000"), message
    assert "pixels" in message and "allowed: at most" in message and "\n" not in message, message


def test_a_patch_too_large_for_the_robot_s_wheels_is_refused_by_the_config_check():
    """Each side within its limit, the patch (length x wheel width) past the pixel limit."""
    from tcp.experiment.config import settings

    cfg = compose_train(["data=sim_small", "tracking=none", "roi.resolution=0.00003", "robot.wheel_width=0.3"])
    with pytest.raises(
        ConfigError,
        match=r"^roi\.resolution=3e-05: the ROI patch would be 8333 x 10000 pixels "
        r"\(8\.3e\+07\) for robot\.wheel_width=0\.3; allowed: at most 1e\+07 pixels",
    ):
        settings(cfg)


def test_the_default_roi_and_a_fine_one_pass():
    from tcp.robot.geometry import RobotGeometry
    from tcp.stages.roi import WheelTrackRoi

    assert WheelTrackRoi().patch_shape(RobotGeometry()) == (250, 100)
    assert WheelTrackRoi(resolution=0.0001).patch_shape(RobotGeometry()) == (2500, 1000)


def test_the_roi_constructor_refuses_the_size_without_a_robot():
    from tcp.stages.roi import WheelTrackRoi

    with pytest.raises(ConfigError, match=r"^roi\.resolution=1e-09: the ROI patch would be 250000000 pixels long"):
        WheelTrackRoi(resolution=1e-9)


def test_a_model_file_with_a_tiny_roi_resolution_is_refused_at_load_in_one_line(tmp_path):
    from tcp.online.predict import Predictor

    def edit(doc):
        doc["meta"]["stages"]["roi"]["resolution"] = 1e-9

    crafted = rewrite_model(FIXTURE, tmp_path / "model.npz", edit)
    with pytest.raises(InputError) as e:
        Predictor.load(crafted)
    message = str(e.value)
    assert str(crafted) in message and "roi.resolution=1e-09" in message and "250000000" in message, message
    assert "\n" not in message, message


def test_a_model_file_whose_robot_makes_the_patch_too_large_is_refused_at_load(tmp_path):
    from tcp.online.predict import Predictor

    def edit(doc):
        doc["meta"]["stages"]["roi"]["resolution"] = 0.00003
        doc["meta"]["robot"]["wheel_width"] = 0.3

    crafted = rewrite_model(FIXTURE, tmp_path / "model.npz", edit)
    with pytest.raises(TcpError, match=r"roi\.resolution=3e-05: the ROI patch would be 8333 x 10000 pixels"):
        Predictor.load(crafted)


def test_the_unmodified_fixture_still_loads(tmp_path):
    from tcp.online.predict import Predictor

    assert Predictor.load(shutil.copy(FIXTURE, tmp_path / "model.npz")).stages["roi"].resolution == 0.001


# ---- TNUD -----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "options, message",
    [
        ({"scales": [1.0] * 9}, r"^tnud\.scales: 9 pyramid levels; allowed: at most 8"),
        (
            {"block": 10**6},
            r"^tnud\.block=1000000: a block of 1000000 x 1000000 pixels \(1e\+12\); allowed: at most 1024",
        ),
    ],
    ids=["levels", "block"],
)
def test_tnud_sizes_are_bounded(options, message):
    from tcp.stages.tnud import ContrastDistanceTnud

    with pytest.raises(ConfigError, match=message):
        ContrastDistanceTnud(**options)


def test_a_tnud_block_past_its_limit_is_refused_by_the_config_check():
    from tcp.experiment.config import settings

    with pytest.raises(ConfigError, match=r"^tnud\.block=5000: a block of 5000 x 5000 pixels"):
        settings(compose_train(["data=sim_small", "tracking=none", "tnud.block=5000"]))


# ---- the simulator --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "sim, message",
    [
        (
            {"n_runs": 1000, "frames_per_run": 10**4},
            r"^data\.sim\.n_runs x data\.sim\.frames_per_run = 1000 x 10000: the data set would be 1e\+07 frames; allowed: at most 1e\+06",
        ),
        (
            {"heightfield_resolution": 1e-6, "tile_length": 1.5},
            r"^data\.sim\.heightfield_resolution=1e-06: a terrain tile would be 5600001 x 1500000 heightfield cells \(8\.4e\+12\); "
            r"allowed: at most 2e\+07",
        ),
        (
            {"speed": 1e-6},
            r"^data\.sim: a run would take 3\.7e\+10 physics steps \(data\.sim\.physics_rate=1000 Hz x 3\.7e\+07 s\).*slowest "
            r"speed 1e-06 m/s.*allowed: at most 2e\+07",
        ),
        (
            {"physics_rate": 1e9},
            r"^data\.sim: a run would take 1\.9e\+11 physics steps \(data\.sim\.physics_rate=1e\+09 Hz x 1\.9e\+02 s\)",
        ),
    ],
    ids=["frames", "heightfield", "slow", "physics-rate"],
)
def test_simulator_sizes_are_bounded(sim, message):
    from tcp.sim.source import sim_config

    with pytest.raises(ConfigError, match=message):
        sim_config({"preset": "small", "sim": sim}).validate("data.sim")


def test_the_simulator_presets_pass():
    from tcp.sim.source import PRESETS

    for make in PRESETS.values():
        make().validate()


def test_a_simulator_size_past_its_limit_is_refused_by_the_config_check():
    from tcp.experiment.config import settings

    with pytest.raises(ConfigError, match=r"^data\.sim\.heightfield_resolution=1e-06: a terrain tile would be"):
        settings(compose_train(["data=sim_small", "tracking=none", "+data.sim.heightfield_resolution=1e-6"]))


# ---- the costmap ----------------------------------------------------------------------------------------------------


def test_a_costmap_resolution_finer_than_its_limit_is_refused_naming_the_option():
    from tcp.online.costmap import check_resolution

    with pytest.raises(InputError, match=r"^--resolution: 1e-09 m per cell is finer than the limit 0\.001 m"):
        check_resolution(1e-9, "--resolution")
    assert check_resolution(0.05, "--resolution") == 0.05


def test_a_costmap_grid_past_its_cell_limit_names_its_size():
    import numpy as np

    from tcp.online.costmap import rasterise

    square = np.array([[[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]]])
    with pytest.raises(
        InputError,
        match=r"a 10100\d x 10100\d grid \(1\.02e\+10 cells\) at 0\.001 m per cell; allowed: at most "
        r"5e\+07 cells",
    ):
        rasterise(square, [1.0], resolution=0.001)


# ---- the CNN descriptor ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "options, message",
    [
        ({"dim": 10**9}, r"^descriptor\.dim=1000000000: .*allowed: at most 4096"),
        ({"channels": [16, 10**6]}, r"^descriptor\.channels=\[16, 1000000\]: .*allowed: at most 4096"),
        ({"channels": [8] * 17}, r"^descriptor\.channels: 17 conv blocks; allowed: at most 16"),
        ({"cross_fit": 10**6}, r"^descriptor\.cross_fit=1000000: .*allowed: at most 64"),
    ],
    ids=["dim", "channel-width", "blocks", "networks"],
)
def test_cnn_sizes_are_bounded(options, message):
    pytest.importorskip("torch")
    from tcp_cnn.cnn import Cnn

    with pytest.raises(ConfigError, match=message):
        Cnn(**options)


# ---- the LBP descriptor ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "options, message",
    [
        (
            {"points": [8, 10**6], "radii": [1.0, 2.0]},
            r"^descriptor\.points=\[8, 1000000\]: 1000000 sampling points .*allowed: at most 64",
        ),
        ({"points": [8] * 17, "radii": [1.0] * 17}, r"^descriptor\.points: 17 scales; allowed: at most 16"),
    ],
    ids=["points", "scales"],
)
def test_lbp_sizes_are_bounded(options, message):
    from tcp_lbp.lbp import Lbp

    with pytest.raises(ConfigError, match=message):
        Lbp(**options)


# ---- sizes past the float range -------------------------------------------------------------------------------------


def test_a_size_past_the_float_range_is_refused_like_any_other():
    """0.25 / 1e-320 is inf: the refusal, not an OverflowError from round(inf)."""
    import numpy as np

    from tcp.online.costmap import rasterise
    from tcp.robot.geometry import RobotGeometry
    from tcp.stages.roi import WheelTrackRoi

    with pytest.raises(ConfigError, match=r"^roi\.resolution=1e-320: the ROI patch would be inf pixels long"):
        WheelTrackRoi(resolution=1e-320)
    with pytest.raises(ConfigError, match=r"^roi\.resolution=0\.001: the ROI patch would be 250 x inf pixels"):
        WheelTrackRoi().patch_shape(RobotGeometry(wheel_width=float("inf")))
    square = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]])
    with (
        np.errstate(over="ignore"),
        pytest.raises(InputError, match=r"a inf x inf grid \(inf cells\) at 1e-320 m per cell"),
    ):
        rasterise(square, [1.0], resolution=1e-320)
