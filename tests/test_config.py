"""Config composition: every option of every group composes, and every stage option instantiates."""

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from tcp.core import plugins
from tcp.cli import conf_dir
from tcp.core.errors import ConfigError
from tcp.stages import KINDS

CONF = conf_dir()
STAGES = plugins.register_stages(CONF)
YAML_GROUPS = ["data", "robot", "pairing", "features", "split", "tracking", "experiment", "debug", "sweep"]


def compose_train(overrides=()):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="train", overrides=list(overrides))


def yaml_options(group):
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


@pytest.mark.parametrize("group,option", [(g, o) for g in YAML_GROUPS for o in yaml_options(g)])
def test_every_yaml_option_composes(group, option):
    cfg = compose_train([f"{group}={option}"])
    OmegaConf.to_container(cfg, resolve=True)  # every interpolation resolves
    assert "tnud" in cfg and "regressor" in cfg


@pytest.mark.parametrize("stage", STAGES, ids=lambda r: f"{r.group}/{r.spec.name}")
def test_every_stage_option_composes_and_instantiates(stage):
    cfg = compose_train([f"{stage.group}={stage.spec.name}"])
    node = OmegaConf.select(cfg, stage.group.replace("/", "."))
    obj = plugins.instantiate(node)
    assert obj is not None


def test_default_composition_is_the_thesis_method():
    cfg = compose_train()
    assert cfg.tnud.cd_gate == 0.5 and cfg.tnud.pixel_gate == 0.01
    assert cfg.descriptor.n_thresholds == 8 and cfg.descriptor.variant == "thesis"
    assert cfg.pairing.window == "wheels" and cfg.split.test_fraction is None and cfg.split.folds == 1
    assert cfg.regressor.kernel._target_.endswith("RbfKernel")
    thesis = compose_train(["experiment=thesis"])
    assert thesis.pairing.window == "origin" and thesis.tnud.pyramid_space == "rgb"


def test_command_line_overrides_reach_the_config():
    cfg = compose_train(["tnud.cd_gate=0.45", "regressor/kernel=matern52"])
    assert cfg.tnud.cd_gate == 0.45
    assert cfg.regressor.kernel._target_.endswith("Matern52Kernel")


def test_unknown_stage_option_lists_what_exists():
    with pytest.raises(Exception, match=r"(?s)descriptor/nonexistent.*sfta"):
        compose_train(["descriptor=nonexistent"])


def test_config_typo_is_refused():
    with pytest.raises(Exception, match="cd_gaet"):
        compose_train(["tnud.cd_gaet=0.4"])


def test_every_kind_has_a_builtin_stage():
    kinds = {r.spec.kind for r in STAGES}
    assert kinds == set(KINDS)
    assert all(r.distribution == "tcp" for r in STAGES if r.spec.name in ("sfta", "exact_gp", "contrast_distance"))


def test_yaml_shadowing_a_stage_is_refused(tmp_path):
    (tmp_path / "descriptor").mkdir()
    (tmp_path / "descriptor" / "sfta.yaml").write_text("n_thresholds: 4\n")
    with pytest.raises(ConfigError, match=r"sfta\.yaml shadows the registered stage descriptor/sfta"):
        plugins.check_no_shadowing(STAGES, tmp_path)


def test_duplicate_stage_names_are_refused(monkeypatch):
    from tcp.stages.motion import stage_specs

    class FakeDist:
        def __init__(self, name):
            self.name = name

    class FakeEP:
        def __init__(self, dist):
            self.dist, self.name, self.value = FakeDist(dist), "motion", f"{dist}.mod:specs"

        def load(self):
            return stage_specs

    monkeypatch.setattr(plugins, "entry_points", lambda group: [FakeEP("first_pkg"), FakeEP("second_pkg")])
    with pytest.raises(ConfigError, match=r"motion/amplitude is provided twice: by 'first_pkg'.*and by 'second_pkg'"):
        plugins.discover_stages()
