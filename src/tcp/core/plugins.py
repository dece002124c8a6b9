"""The stage registry: stage kinds, discovery of the ``tcp.stages`` entry points, and what may be imported.

The stage kinds are a registry of :class:`KindSpec` (:data:`KIND_SPECS`; :data:`KINDS` maps each kind to
its Hydra group; :func:`register_kind` adds one): a kind's group, its contract (a ``typing.Protocol``), the
sub-protocols its capability flags select (``trainable``) and the plugin kit's checks of it (:mod:`tcp.testing`).
:class:`KindSpec`, :data:`KINDS` and :class:`StageSpec` are re-exported by :mod:`tcp.stages`, where plugins
import them. Every stage, built-in or third-party, is declared by a distribution's entry point in the
group ``tcp.stages``; the entry point names a function returning a list of :class:`StageSpec`.

Capabilities are declared, not probed: :func:`discover_stages` imports each stage's ``_target_`` and refuses a
class that lacks a method of its kind's protocol (:func:`check_stage_class`), and :func:`instantiate` refuses a
built stage that lacks any member, data members set by ``__init__`` included (:func:`check_stage_object`),
each with one line naming the stage, its distribution and the member. The inspection itself is
:mod:`tcp.core.protocols`; everywhere else tcp uses a stage's declared members directly.
:func:`register_stages` stores each spec's structured config in Hydra's ConfigStore under its kind's
group (``descriptor/sfta``), refusing a duplicate ``kind/name`` (ConfigStore itself would silently
overwrite it) and refusing a YAML file in ``conf/`` that would shadow a registered stage.

:func:`instantiate` is the only call site of ``hydra.utils.instantiate`` in tcp, and it builds only what
:func:`check_stage_node` lets through: a registered stage's ``_target_`` with its config's own options, at
every depth, and none of Hydra's special keys (:data:`HYDRA_SPECIAL_KEYS`). A model file, a run's saved
config or a tracking server's artifact therefore never chooses the code that runs. :func:`resolve_class`
imports a class named by a saved state (a model file's regressor and kernel) only when it is a registered
stage's ``_target_``.

Names that moved: a model or fit-cache entry written by an earlier tcp names the ``_target_`` a class had
then (``tcp.stages.regressor.RbfKernel``). :data:`LEGACY_TARGETS` maps each such name, explicitly, to the
class's current target; :func:`check_stage_node`, :func:`instantiate` and :func:`resolve_class` map a
legacy name before their check, so the node checked and built carries the current name. Nothing else is
accepted: a name neither registered nor in the table is refused as before.

This module imports nothing of tcp but :mod:`tcp.core.errors` and :mod:`tcp.core.protocols` (and
:mod:`tcp.core.schema` when registering); the protocols and kit checks of the kinds it names as strings.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Collection
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tcp.core.errors import ConfigError, TcpError
from tcp.core.protocols import class_member, declared_on_class, object_member, problems

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

GROUP = "tcp.stages"


@dataclass(frozen=True)
class KindSpec:
    """One stage kind: its Hydra group, its contract and the check of tcp's plugin kit.

    Attributes
    ----------
    name : str
        The kind (``descriptor``): what a :class:`StageSpec` names.
    group : str
        Its Hydra config group (``descriptor``; ``regressor/kernel`` nests under ``regressor``).
    protocol : str or type
        The kind's contract, a ``typing.Protocol`` class or ``"module:Name"`` (imported when first needed, so
        this registry imports no stage module): every registered stage of the kind has each of its members
        (:func:`tcp.core.protocols.protocol_members`), checked by :func:`check_stage_class` and :func:`check_stage_object`.
    capabilities : tuple of (str, str or type)
        ``(flag, sub-protocol)`` pairs: a stage whose boolean member ``flag`` is True meets ``sub-protocol``
        too (a trainable descriptor: ``("trainable", "tcp.stages.descriptor:TrainableDescriptor")``).
    check : str or callable, optional
        The plugin kit's checks of this kind (``"module:function"`` or the function): called with ``make``, a
        factory of fresh stages (``make(**config_overrides)``), it returns ``[(check name, zero-argument
        callable), ...]``, each raising AssertionError when the stage fails it; :func:`tcp.testing.check_stage`
        dispatches to it.
    """

    name: str
    group: str
    protocol: str | type
    capabilities: tuple = ()
    check: str | Callable | None = None


KIND_SPECS: dict[str, KindSpec] = {}
"""kind -> :class:`KindSpec`: the stage kinds (:func:`register_kind` adds one)."""

KINDS: dict[str, str] = {}
"""kind -> Hydra config group, kept by :func:`register_kind` beside :data:`KIND_SPECS` (what most callers need)."""


def register_kind(spec: KindSpec) -> KindSpec:
    """Add a stage kind to the registry (:data:`KIND_SPECS`, :data:`KINDS`); ``ValueError`` for a name or group
    already taken by another kind. Re-registering an equal spec is a no-op."""
    known = KIND_SPECS.get(spec.name)
    if known is not None and known != spec:
        raise ValueError(f"stage kind {spec.name!r} is registered already (group {known.group!r})")
    clash = next((k for k, g in KINDS.items() if g == spec.group and k != spec.name), None)
    if clash is not None:
        raise ValueError(f"stage kind {spec.name!r}: Hydra group {spec.group!r} belongs to the kind {clash!r}")
    KIND_SPECS[spec.name] = spec
    KINDS[spec.name] = spec.group
    return spec


def unregister_kind(name: str) -> None:
    """Remove a stage kind added by :func:`register_kind` (a test's toy kind); unknown names are ignored."""
    KIND_SPECS.pop(name, None)
    KINDS.pop(name, None)


for _spec in (
    KindSpec("tnud", "tnud", "tcp.stages.tnud:Tnud", check="tcp.testing.stages:tnud_checks"),
    KindSpec("roi", "roi", "tcp.stages.roi:Roi", check="tcp.testing.stages:roi_checks"),
    KindSpec(
        "descriptor",
        "descriptor",
        "tcp.stages.descriptor:Descriptor",
        capabilities=(("trainable", "tcp.stages.descriptor:TrainableDescriptor"),),
        check="tcp.testing.stages:descriptor_checks",
    ),
    KindSpec("motion", "motion", "tcp.stages.motion:Motion", check="tcp.testing.stages:motion_checks"),
    KindSpec("regressor", "regressor", "tcp.stages.regressor:Regressor", check="tcp.testing.stages:regressor_checks"),
    KindSpec("kernel", "regressor/kernel", "tcp.gp.kernels:Kernel", check="tcp.testing.stages:kernel_checks"),
):
    register_kind(_spec)


@dataclass(frozen=True)
class StageSpec:
    """What a plugin declares for one stage.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    name : str
        The option name in its Hydra group (``descriptor=<name>``).
    config : type
        A dataclass: the stage's structured config. Its ``_target_`` field names the class or function
        that builds the stage from the other fields. Defaults live here, beside the code.
    description : str
        One line shown by ``tcp plugins``.
    """

    kind: str
    name: str
    config: type[DataclassInstance]
    description: str = ""

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"stage kind {self.kind!r} is unknown; allowed kinds: {sorted(KINDS)}")
        if not self.name or not self.name.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"stage name {self.name!r} must be a non-empty identifier (letters, digits, _ or -)")
        if "_target_" not in getattr(self.config, "__dataclass_fields__", {}):
            raise ValueError(
                f"stage {self.kind}/{self.name}: config {self.config!r} must be a dataclass with a _target_ field"
            )

    @property
    def target(self) -> str:
        """The ``_target_`` of the config: the dotted name of the stage's class or function."""
        return str(self.config.__dataclass_fields__["_target_"].default)


# ---- the contract check: a stage meets its kind's protocol (tcp.core.protocols) ----------------------


def _resolve(ref, what: str):
    """A protocol or function given as an object or as ``"module:Name"``."""
    if not isinstance(ref, str):
        return ref
    module, _, attr = ref.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"{what} {ref!r} cannot be imported: {e}") from None


def kind_protocol(kind: str) -> type:
    """The Protocol class of stage kind ``kind`` (:attr:`KindSpec.protocol`)."""
    return _resolve(KIND_SPECS[kind].protocol, f"the protocol of stage kind {kind!r}")


def kind_check(kind: str) -> Callable:
    """The plugin kit's check of stage kind ``kind`` (:attr:`KindSpec.check`); ConfigError where it has none."""
    ref = KIND_SPECS[kind].check
    if ref is None:
        raise ConfigError(f"stage kind {kind!r} declares no contract check (KindSpec.check)")
    return _resolve(ref, f"the contract check of stage kind {kind!r}")


def _capability_protocols(kind: str, lookup) -> list[type]:
    """The kind's protocol and each sub-protocol whose capability flag the stage sets True."""
    spec = KIND_SPECS[kind]
    out = [kind_protocol(kind)]
    for flag, sub in spec.capabilities:
        found, value = lookup(flag)
        if found and value is True:
            out.append(_resolve(sub, f"the {flag} protocol of stage kind {kind!r}"))
    return out


def _stage_label(kind: str, name: str, distribution: str) -> str:
    return f"stage {KINDS.get(kind, kind)}/{name} (dist {distribution})"


_checked_classes: dict[tuple[str, type], None] = {}


def check_stage_class(kind: str, cls, name: str = "?", distribution: str = "?") -> None:
    """Refuse a stage class that lacks a method of its kind's protocol (:attr:`KindSpec.protocol`, and the
    sub-protocol of each capability it sets on the class, e.g. ``trainable = True``), or whose method cannot
    be called as the protocol calls it (a missing named option such as ``groups=``). Data members set by
    ``__init__`` are checked on the built stage (:func:`check_stage_object`). A ``_target_`` that is a
    function, not a class, is checked on what it builds only. Called by :func:`discover_stages`.

    Raises
    ------
    ConfigError
        One line: ``stage descriptor/foo (dist bar): missing member 'transform' of the Descriptor protocol``.
    """
    if not isinstance(cls, type) or (kind, cls) in _checked_classes:
        return

    def lookup(member):
        found, value = class_member(cls, member)
        return (found, value) if found else (declared_on_class(cls, member), None)

    lacking = [p for protocol in _capability_protocols(kind, lookup) for p in problems(protocol, lookup, on_class=True)]
    if lacking:
        raise ConfigError(f"{_stage_label(kind, name, distribution)}: {'; '.join(lacking)}")
    _checked_classes[(kind, cls)] = None


def check_stage_object(kind: str, stage, name: str = "?", distribution: str = "?") -> None:
    """Refuse a built stage that lacks a member (data or method) of its kind's protocol or of the
    sub-protocol of a capability it sets (:func:`check_stage_class`, on the instance). Called by
    :func:`instantiate` on every stage it builds.

    Raises
    ------
    ConfigError
        One line naming the stage, its distribution and each missing member.
    """

    def lookup(member):
        return object_member(stage, member)

    lacking = [
        p for protocol in _capability_protocols(kind, lookup) for p in problems(protocol, lookup, on_class=False)
    ]
    if lacking:
        raise ConfigError(f"{_stage_label(kind, name, distribution)}: {'; '.join(lacking)}")


def _target_class(spec: "StageSpec", distribution: str):
    """The object a spec's ``_target_`` names, imported (its module is loaded already where the entry point
    lives beside it)."""
    module, _, attr = spec.target.rpartition(".")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ConfigError(
            f"{_stage_label(spec.kind, spec.name, distribution)}: its _target_ {spec.target!r} cannot be imported: {e}"
        ) from None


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
            raise ConfigError(
                f"stage plugin entry point '{ep.name} = {ep.value}' of distribution '{dist}' failed to load: {e}"
            ) from e
        for spec in specs:
            if not isinstance(spec, StageSpec):
                raise ConfigError(
                    f"entry point '{ep.value}' ({dist}) returned {type(spec).__name__}, expected tcp.stages.StageSpec"
                )
            key = (spec.kind, spec.name)
            if key in found:
                other = found[key]
                raise ConfigError(
                    f"stage {KINDS[spec.kind]}/{spec.name} is provided twice: by '{other.distribution}' "
                    f"({other.entry_point}) and by '{dist}' ({ep.value}); uninstall one of them"
                )
            check_stage_class(spec.kind, _target_class(spec, dist), spec.name, dist)
            found[key] = RegisteredStage(spec, dist, ep.value)
    return sorted(found.values(), key=lambda r: (list(KINDS).index(r.spec.kind), r.spec.name))


_registered: list[RegisteredStage] | None = None


def register_stages(conf_dir: Path | None = None) -> list[RegisteredStage]:
    """Discover stages and store their configs in Hydra's ConfigStore, with the other groups' schemas
    (:func:`tcp.core.schema.store_schemas`, which ``conf/`` extends); idempotent."""
    global _registered
    from hydra.core.config_store import ConfigStore  # deferred: Hydra is heavy to import

    # deferred: tcp.core.schema imports OmegaConf, which `import tcp.stages` must not pull in
    from tcp.core.schema import store_schemas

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


# ---- only registered code runs ---------------------------------------------------------------------

HYDRA_SPECIAL_KEYS = ("_partial_", "_args_", "_recursive_", "_convert_")
"""Hydra instantiation keys a stage node never carries: each makes a node run other code than its stage's
constructor with its own options (a partial, positional arguments, unchecked children)."""


def registered_configs(kind: str, stages: list[RegisteredStage] | None = None) -> dict[str, type]:
    """``_target_`` -> config dataclass of every registered stage of ``kind`` (entry points of ``tcp.stages``).

    Parameters
    ----------
    kind : str
        One of :data:`tcp.stages.KINDS`.
    stages : list of RegisteredStage, optional
        What :func:`discover_stages` returned (default: discovered now).

    Raises
    ------
    ConfigError
        ``kind`` is unknown, or a plugin fails to load (naming it: see :func:`discover_stages`).
    """
    if kind not in KINDS:
        raise ConfigError(f"stage kind {kind!r} is unknown; allowed kinds: {sorted(KINDS)}")
    stages = discover_stages() if stages is None else stages
    return {r.spec.target: r.spec.config for r in stages if r.spec.kind == kind}


def nested_kind(kind: str, key: str) -> str | None:
    """The stage kind of option ``key`` of a ``kind`` node when it is a stage node itself (``regressor.kernel``
    -> ``kernel``: its Hydra group ``regressor/kernel`` nests under ``regressor``), else None."""
    group = f"{KINDS[kind]}/{key}"
    return next((k for k, g in KINDS.items() if g == group), None)


def check_stage_node(
    kind: str, node, source, stages: list[RegisteredStage] | None = None, where: str | None = None
) -> None:
    """Refuse a stage config node that would run anything but a registered stage of ``kind``.

    Checked before anything is imported or built, at every depth, lists included: the node is a mapping
    whose ``_target_`` is that of a stage registered for ``kind`` (an installed ``tcp.stages`` entry point);
    its keys are fields of that stage's config dataclass; an option that is a stage node itself
    (:func:`nested_kind`, e.g. ``regressor.kernel``) is checked the same way for its kind; no other value
    holds a ``_target_``; no mapping anywhere holds one of :data:`HYDRA_SPECIAL_KEYS`; and no string holds
    an OmegaConf interpolation (``${...}``: ``oc.env`` reads the environment, ``oc.decode`` makes nodes).
    A composed ``DictConfig`` is resolved first (its interpolations are the user's own config).

    Parameters
    ----------
    kind : str
        One of :data:`tcp.stages.KINDS`.
    node : mapping or omegaconf.DictConfig
    source : str or Path
        Where the node comes from (a model file, "the composed config"): the error names it.
    stages : list of RegisteredStage, optional
        Registered stages (default: :func:`discover_stages`).
    where : str, optional
        The node's path in its document (default ``kind``), e.g. ``meta.stages.descriptor``.

    Returns
    -------
    dict
        The checked node as a plain container, a legacy ``_target_`` (:data:`LEGACY_TARGETS`) replaced by
        its current name.

    Raises
    ------
    ConfigError
        One line: ``<source>: <where>: <what was refused>; <what is allowed>``.
    """
    return _checked(kind, node, source, stages, where)[1]


def _checked(kind, node, source, stages, where):
    """:func:`check_stage_node`: ``(plain, current)``, the node as a plain container and that container with
    its legacy targets mapped (:func:`_with_current_targets`; ``plain`` itself where it names none)."""
    from omegaconf import DictConfig, ListConfig, OmegaConf  # deferred: OmegaConf is heavy to import

    if isinstance(node, (DictConfig, ListConfig)):  # a composed config: its own interpolations are resolved first
        try:
            node = OmegaConf.to_container(node, resolve=True)
        except Exception as e:  # an interpolation that does not resolve, a missing value
            raise ConfigError(f"{source}: {where or kind}: {type(e).__name__}: {e}".splitlines()[0]) from None
    stages = discover_stages() if stages is None else stages
    current = _with_current_targets(kind, node, stages)
    _check_node(kind, current, str(source), where or kind, stages)
    return node, current


def _with_current_targets(kind, node, stages):
    """``node`` with the legacy ``_target_`` of each stage node in it (its own, and that of an option that is
    a stage node itself: :func:`nested_kind`, e.g. ``regressor.kernel``) replaced by the current one
    (:func:`current_target` against that kind's registered stages). A copy where anything was replaced (the
    caller's node is left as it is), else ``node`` itself. Nothing else is touched: a ``_target_`` anywhere
    else stays, to be refused."""
    if not isinstance(node, dict) or kind not in KINDS:
        return node
    out = node
    target = node.get("_target_")
    current = current_target(target, registered_configs(kind, stages))
    if current != target:
        out = {**node, "_target_": current}
    for key, value in node.items():
        sub = nested_kind(kind, key) if key != "_target_" else None
        if sub is not None and value is not None:
            new = _with_current_targets(sub, value, stages)
            if new is not value:
                out = dict(node) if out is node else out
                out[key] = new
    return out


def _check_node(kind, node, source, where, stages):
    if not isinstance(node, dict):
        raise ConfigError(
            f"{source}: {where}: expected a {KINDS[kind]} stage node (a mapping with _target_), "
            f"got {type(node).__name__}"
        )
    _refuse_special_keys(node, source, where)
    target = node.get("_target_")
    configs = registered_configs(kind, stages)
    if not isinstance(target, str) or target not in configs:
        raise ConfigError(
            f"{source}: {where}._target_ {target!r} is not a registered {KINDS[kind]} stage "
            f"(registered: {sorted(configs)}; is the plugin that provides it installed?)"
        )
    fields = [f for f in configs[target].__dataclass_fields__ if f != "_target_"]
    unknown = [k for k in node if k != "_target_" and k not in fields]
    if unknown:
        raise ConfigError(
            f"{source}: {where}: unknown option(s) {unknown} of {KINDS[kind]} stage {target}; allowed: {fields}"
        )
    for key, value in node.items():
        if key == "_target_":
            continue
        sub = nested_kind(kind, key)
        if sub is not None and value is not None:
            _check_node(sub, value, source, f"{where}.{key}", stages)
        else:
            check_plain_value(value, source, f"{where}.{key}")


def _refuse_special_keys(node: dict, source, where):
    bad = [k for k in HYDRA_SPECIAL_KEYS if k in node]
    if bad:
        raise ConfigError(
            f"{source}: {where}: the key {bad[0]} is refused (no stage node carries {', '.join(HYDRA_SPECIAL_KEYS)})"
        )


def check_plain_value(value, source, where) -> None:
    """Refuse a ``_target_``, a Hydra special key or an interpolation anywhere inside ``value`` (a stage
    option, metadata).

    Raises
    ------
    ConfigError
        One line naming ``source``, the path of the refused key and the target it names.
    """
    if isinstance(value, dict):
        _refuse_special_keys(value, source, where)
        if "_target_" in value:
            raise ConfigError(
                f"{source}: {where}: the _target_ {value['_target_']!r} is refused here (only a stage "
                "node, at its place in the config, names a target)"
            )
        for k, v in value.items():
            check_plain_value(v, source, f"{where}.{k}")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            check_plain_value(v, source, f"{where}[{i}]")
    elif isinstance(value, str) and "${" in value:
        raise ConfigError(
            f"{source}: {where}: the interpolation {value!r} is refused (a file's values are data: "
            "OmegaConf would resolve it when the stage is built)"
        )


def instantiate(node, kind: str | None = None, source="config", **kwargs):
    """Build a stage from its config node (the one call site of hydra.utils.instantiate).

    The node is first checked by :func:`check_stage_node` against ``kind`` (default: the kind whose
    registered stages include its ``_target_``): only a registered stage is built, with known options, no
    Hydra special keys at any depth. Nothing is imported before that check. A node naming a legacy target
    (:data:`LEGACY_TARGETS`) is built from the checked node, which names the current one.

    Raises
    ------
    ConfigError
        The node is refused (naming ``source``), or the stage's constructor failed.
    """
    from hydra.utils import instantiate as _instantiate  # deferred: Hydra is heavy to import

    if node is None:
        raise ConfigError("cannot build a stage from an empty config node")
    if "_target_" not in node:
        raise ConfigError(f"config node has no _target_: {dict(node)}")
    target = node.get("_target_")
    stages = discover_stages()
    if kind is None:
        current = current_target(target)
        kind = next((k for k in KINDS if isinstance(current, str) and current in registered_configs(k, stages)), None)
        if kind is None:
            module = str(target).rpartition(".")[0]
            raise ConfigError(
                f"could not build stage {target}: it is not the _target_ of any registered stage; is the "
                f"plugin that provides module {module!r} installed? (`tcp plugins` lists the registered stages)"
            )
    plain, current = _checked(kind, node, source, stages, None)
    if current is not plain:  # it named a legacy target: build the checked node, which names the current one
        node, target = current, current["_target_"]
    try:
        stage = _instantiate(node, **kwargs)
    except Exception as e:
        own = (
            e.__cause__ if isinstance(e.__cause__, TcpError) else e
        )  # the stage's own refusal: one line, not Hydra's wrapping
        raise ConfigError(f"could not build stage {target}: {own}") from e
    r = next(r for r in stages if r.spec.kind == kind and r.spec.target == target)
    check_stage_object(kind, stage, r.spec.name, r.distribution)
    return stage


# ---- classes named by a saved state ---------------------------------------------------------------

LEGACY_TARGETS: dict[str, str] = {
    "tcp.stages.regressor.ExactGPRegressor": "tcp.gp.exact.ExactGPRegressor",
    "tcp.stages.regressor.SvgpRegressor": "tcp.gp.svgp.SvgpRegressor",
    "tcp.stages.regressor.RbfKernel": "tcp.gp.kernels.RbfKernel",
    "tcp.stages.regressor.Matern12Kernel": "tcp.gp.kernels.Matern12Kernel",
    "tcp.stages.regressor.Matern32Kernel": "tcp.gp.kernels.Matern32Kernel",
    "tcp.stages.regressor.Matern52Kernel": "tcp.gp.kernels.Matern52Kernel",
    "tcp.stages.regressor.RationalQuadraticKernel": "tcp.gp.kernels.RationalQuadraticKernel",
}
"""Old ``_target_`` -> current ``_target_`` of every tcp stage whose class moved: the GP regressors and
kernels, registered as ``tcp.stages.regressor.<Name>`` until they moved to :mod:`tcp.gp`. Model files,
fit-cache entries and saved run configs written before name the old targets (the stage node's
``_target_``, the regressor entry's ``class``, ``state["kernel"]["class"]``). Only these names are mapped;
the old paths still import the same class objects (:mod:`tcp.stages.regressor` re-exports them)."""


def current_target(dotted: Any, registered: Collection[str] | None = None) -> Any:
    """The current ``_target_`` for a legacy one (:data:`LEGACY_TARGETS`), else ``dotted`` itself (any value:
    the check that follows refuses what is not a registered target). With ``registered`` (the targets of the
    kind being checked), a legacy name is mapped only when its current target is one of them, so that a
    refused name is refused under the name it was given."""
    if not isinstance(dotted, str) or dotted not in LEGACY_TARGETS:
        return dotted
    current = LEGACY_TARGETS[dotted]
    return current if registered is None or current in registered else dotted


def registered_targets(kind: str) -> set[str]:
    """The ``_target_`` of every registered stage of ``kind``: those of the installed ``tcp.stages`` entry
    points (tcp's own stages are declared through the same group).

    Raises
    ------
    tcp.core.errors.ConfigError
        An entry point fails to load (naming it and its distribution): a broken plugin is reported, not
        skipped.
    """
    return set(registered_configs(kind))


def resolve_class(dotted: str, kind: str, required: str):
    """Import the class named ``package.module.Name`` read from a saved state, after checking it.

    Only the ``_target_`` of a registered stage of ``kind`` is imported (:func:`registered_targets`; not
    any name under ``tcp.``): a state file must not make us import or call anything else. A legacy name
    (:data:`LEGACY_TARGETS`) is mapped to its current target before that check, and the current one is
    imported. The class must have the attribute ``required``.
    """
    dotted = str(dotted)
    allowed = registered_targets(kind)
    current = current_target(dotted, allowed)
    module, _, attr = current.rpartition(".")
    if current not in allowed:
        raise ValueError(f"{kind} class {dotted!r} is not a registered {kind} stage; registered: {sorted(allowed)}")
    try:
        obj = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"cannot import {kind} class {dotted!r}: {e}") from None
    found, member = class_member(obj, required) if isinstance(obj, type) else (False, None)
    if not (found and (callable(member) or isinstance(member, (classmethod, staticmethod)))):
        raise ValueError(f"{kind} class {dotted!r} has no {required}()")
    return obj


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
