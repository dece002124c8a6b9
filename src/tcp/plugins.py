"""Stage discovery: entry points of group ``tcp.stages`` -> Hydra's ConfigStore.

Every stage, built-in or third-party, is declared by a distribution's entry point in the group
``tcp.stages``; the entry point names a function returning a list of :class:`tcp.stages.StageSpec`.
:func:`register_stages` stores each spec's structured config in Hydra's ConfigStore under its kind's
group (``descriptor/sfta``), refusing a duplicate ``kind/name`` (ConfigStore itself would silently
overwrite it) and refusing a YAML file in ``conf/`` that would shadow a registered stage.

:func:`instantiate` is the only call site of ``hydra.utils.instantiate`` in tcp.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path

from tcp.errors import ConfigError
from tcp.stages import KINDS, StageSpec

GROUP = "tcp.stages"


@dataclass(frozen=True)
class RegisteredStage:
    spec: StageSpec
    distribution: str
    entry_point: str

    @property
    def group(self) -> str:
        return KINDS[self.spec.kind]


def discover_stages() -> list[RegisteredStage]:
    """Load every ``tcp.stages`` entry point; a duplicate kind/name raises ConfigError naming both providers."""
    found: dict[tuple[str, str], RegisteredStage] = {}
    for ep in sorted(entry_points(group=GROUP), key=lambda e: (e.dist.name if e.dist else "", e.name)):
        dist = ep.dist.name if ep.dist is not None else "?"
        try:
            specs = ep.load()()
        except Exception as e:  # a broken plugin must say which one it is
            raise ConfigError(f"stage plugin entry point '{ep.name} = {ep.value}' of distribution '{dist}' failed to load: {e}") from e
        for spec in specs:
            if not isinstance(spec, StageSpec):
                raise ConfigError(f"entry point '{ep.value}' ({dist}) returned {type(spec).__name__}, expected tcp.stages.StageSpec")
            key = (spec.kind, spec.name)
            if key in found:
                other = found[key]
                raise ConfigError(
                    f"stage {KINDS[spec.kind]}/{spec.name} is provided twice: by '{other.distribution}' "
                    f"({other.entry_point}) and by '{dist}' ({ep.value}); uninstall one of them"
                )
            found[key] = RegisteredStage(spec, dist, ep.value)
    return sorted(found.values(), key=lambda r: (list(KINDS).index(r.spec.kind), r.spec.name))


_registered: list[RegisteredStage] | None = None


def register_stages(conf_dir: Path | None = None) -> list[RegisteredStage]:
    """Discover stages and store their configs in Hydra's ConfigStore, with the other groups' schemas
    (:func:`tcp.schema.store_schemas`, which ``conf/`` extends); idempotent."""
    global _registered
    from hydra.core.config_store import ConfigStore

    from tcp.schema import store_schemas

    stages = discover_stages()
    if conf_dir is not None:
        check_no_shadowing(stages, Path(conf_dir))
    if _registered is None:
        cs = ConfigStore.instance()
        for r in stages:
            cs.store(group=r.group, name=r.spec.name, node=r.spec.config, provider=r.distribution)
        store_schemas(cs)
        _registered = stages
    return stages


def check_no_shadowing(stages, conf_dir: Path):
    """Refuse conf/<group>/<name>.yaml files that would shadow a registered stage's config."""
    for r in stages:
        for ext in (".yaml", ".yml"):
            f = conf_dir / r.group / (r.spec.name + ext)
            if f.exists():
                raise ConfigError(
                    f"{f} shadows the registered stage {r.group}/{r.spec.name} (from '{r.distribution}'); "
                    "stage options live in Python beside the stage. Rename or remove the YAML file."
                )


def stage_names(kind: str) -> list[str]:
    return [r.spec.name for r in discover_stages() if r.spec.kind == kind]


def instantiate(node, **kwargs):
    """Build a stage from its config node (the one call site of hydra.utils.instantiate)."""
    from hydra.utils import instantiate as _instantiate

    if node is None:
        raise ConfigError("cannot build a stage from an empty config node")
    if "_target_" not in node:
        raise ConfigError(f"config node has no _target_: {dict(node)}")
    try:
        return _instantiate(node, **kwargs)
    except Exception as e:
        raise ConfigError(f"could not build stage {node.get('_target_')}: {e}") from e


def format_stage_table(stages: list[RegisteredStage]) -> str:
    rows = [("kind", "name", "distribution", "description")]
    rows += [(r.group, r.spec.name, r.distribution, r.spec.description) for r in stages]
    widths = [max(len(row[i]) for row in rows) for i in range(3)]
    lines = []
    for j, row in enumerate(rows):
        lines.append("  ".join(c.ljust(widths[i]) for i, c in enumerate(row[:3])) + "  " + row[3])
        if j == 0:
            lines.append("  ".join("-" * w for w in widths) + "  " + "-" * 11)
    return "\n".join(lines)
