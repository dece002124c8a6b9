"""The kit's machinery: what a stage under test is, the checks every stage passes, and how a check fails.

A check is a zero-argument callable that raises ``AssertionError`` when the stage fails it. The kit wraps
each one so that its message starts with the stage and the check: ``stage descriptor/lbp (dist tcp-lbp):
transform_shape_dtype: ...``; an unexpected exception inside a check fails it the same way, naming the
exception. pytest is not needed (nor imported): plain ``assert`` and :func:`raises`.
"""

from __future__ import annotations

import dataclasses
import pickle
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from tcp.core import plugins
from tcp.core.errors import ConfigError
from tcp.core.plugins import RegisteredStage, StageSpec

Check = tuple[str, Callable[[], None]]
"""A named check: ``(name, zero-argument callable raising AssertionError on failure)``."""


@dataclass(frozen=True)
class StageUnderTest:
    """A stage as the kit checks it.

    Attributes
    ----------
    kind : str
        Its stage kind (a key of :data:`tcp.core.plugins.KIND_SPECS`).
    label : str
        How failures name it: ``stage descriptor/lbp (dist tcp-lbp)``.
    make : callable
        ``make(**config_overrides)``: a fresh stage, built as tcp builds it (:func:`tcp.core.plugins.instantiate`
        of its default config with the overrides) or, for a stage handed over built, an unpickled copy.
    registered : RegisteredStage or None
        Its registration (None for a built stage whose class no installed entry point declares).
    """

    kind: str
    label: str
    make: Callable[..., Any]
    registered: RegisteredStage | None = None


def _registered_for(spec: StageSpec) -> RegisteredStage:
    for r in plugins.discover_stages():
        if r.spec.kind == spec.kind and r.spec.name == spec.name and r.spec.config is spec.config:
            return r
    raise AssertionError(
        f"stage {plugins.KINDS.get(spec.kind, spec.kind)}/{spec.name} is not registered: no installed "
        "distribution declares it in the entry-point group tcp.stages (pip install -e . first; "
        "`tcp plugins` lists the registered stages)"
    )


def _target(r: RegisteredStage) -> str:
    return next(str(f.default) for f in dataclasses.fields(r.spec.config) if f.name == "_target_")


def _of_instance(stage: object, kind: str | None) -> StageUnderTest:
    cls = type(stage)
    dotted = f"{cls.__module__}.{cls.__qualname__}"
    found = [r for r in plugins.discover_stages() if _target(r) == dotted and kind in (None, r.spec.kind)]
    if kind is None and not found:
        raise AssertionError(
            f"{dotted} is not the _target_ of a registered stage: pass its kind (check_stage(stage, kind='descriptor'))"
        )
    kind = kind or found[0].spec.kind
    label = (
        f"stage {found[0].group}/{found[0].spec.name} (dist {found[0].distribution})"
        if found
        else f"stage {plugins.KINDS.get(kind, kind)}/{cls.__qualname__} (not registered)"
    )
    frozen = pickle.dumps(stage)

    def make(**overrides: Any) -> Any:
        if overrides:
            raise AssertionError(f"{label}: handed over built, it cannot be rebuilt with the options {overrides}")
        return pickle.loads(frozen)

    return StageUnderTest(kind, label, make, found[0] if found else None)


def stage_under_test(stage: object, kind: str | None = None, overrides: dict[str, Any] | None = None) -> StageUnderTest:
    """The :class:`StageUnderTest` of a registered stage (``RegisteredStage``), a stage spec (``StageSpec``:
    it must be registered, i.e. its distribution installed), or a built stage (its ``kind`` given, or found
    by its class among the registered ``_target_``). ``overrides``: config options for every build of a
    spec (``{"cross_fit": 2}``)."""
    if isinstance(stage, StageUnderTest):
        return stage
    if isinstance(stage, StageSpec):
        stage = _registered_for(stage)
    if not isinstance(stage, RegisteredStage):
        if overrides:
            raise AssertionError("config overrides need a stage spec, not a built stage")
        return _of_instance(stage, kind)
    r, base = stage, dict(overrides or {})
    label = f"stage {r.group}/{r.spec.name} (dist {r.distribution})"

    def make(**more: Any) -> Any:
        from omegaconf import OmegaConf  # deferred: OmegaConf is heavy to import

        cfg = OmegaConf.structured(r.spec.config)
        for key, value in {**base, **more}.items():
            cfg[key] = value
        return plugins.instantiate(cfg, kind=r.spec.kind, source=f"the default config of {label}")

    return StageUnderTest(r.spec.kind, label, make, r)


# ---- failing a check ------------------------------------------------------------------------------


def raises(
    exception: type[BaseException], pattern: str | None, fn: Callable[..., object], *args: Any, **kwargs: Any
) -> BaseException:
    """Call ``fn(*args, **kwargs)``, which must raise ``exception`` whose message matches the regular
    expression ``pattern`` (``re.search``; None: any message). Returns the exception; AssertionError saying
    what happened instead."""
    try:
        fn(*args, **kwargs)
    except exception as e:
        if pattern is not None and not re.search(pattern, str(e)):
            raise AssertionError(
                f"{type(e).__name__} raised, but its message {str(e)!r} does not match {pattern!r}"
            ) from e
        return e
    except Exception as e:
        raise AssertionError(f"expected {exception.__name__} matching {pattern!r}, got {type(e).__name__}: {e}") from e
    raise AssertionError(f"expected {exception.__name__} matching {pattern!r}; nothing was raised")


def plain(value: object) -> bool:
    """True for what a saved state may hold: plain values, numpy arrays, and dicts / lists of them."""
    import numpy as np

    if isinstance(value, dict):
        return all(isinstance(k, str) and plain(v) for k, v in value.items())
    if isinstance(value, (list, tuple)):
        return all(plain(v) for v in value)
    return value is None or isinstance(value, (bool, int, float, str, np.ndarray, np.generic))


def labelled(label: str, name: str, fn: Callable[[], None]) -> Callable[[], None]:
    """``fn``, failing with ``AssertionError("<label>: <name>: <what failed>")`` (any exception it raises)."""

    def run() -> None:
        try:
            fn()
        except AssertionError as e:
            raise AssertionError(f"{label}: {name}: {e}") from e
        except Exception as e:
            raise AssertionError(f"{label}: {name}: raised {type(e).__name__}: {e}") from e

    run.__name__ = name
    return run


# ---- what every stage passes ----------------------------------------------------------------------


def common_checks(subject: StageUnderTest) -> list[Check]:
    """The checks of every stage: its registration's default config (registered stages only), its kind's
    protocol, and that it survives pickling (the feature workers receive their stages pickled)."""
    checks: list[Check] = []
    r = subject.registered
    if r is not None:
        checks.append(("default_config_is_complete_and_builds", lambda: _check_default_config(subject, r)))
    checks += [
        ("meets_its_protocol", lambda: _check_protocol(subject)),
        ("is_picklable", lambda: _check_picklable(subject)),
    ]
    return checks


def _check_default_config(subject: StageUnderTest, r: RegisteredStage) -> None:
    from omegaconf import OmegaConf  # deferred: OmegaConf is heavy to import

    cfg = OmegaConf.structured(r.spec.config)
    assert OmegaConf.missing_keys(cfg) == set(), (
        f"options without a default: {sorted(OmegaConf.missing_keys(cfg))} "
        "(every option needs one: options live beside the code)"
    )
    assert isinstance(cfg._target_, str) and "." in cfg._target_, f"_target_ {cfg._target_!r} is no dotted name"
    assert r.spec.description, "the spec has no description (tcp plugins shows a one-line description)"
    again = OmegaConf.create(OmegaConf.to_yaml(cfg))  # what a run saves and `tcp predict` reads back
    assert OmegaConf.to_container(again) == OmegaConf.to_container(cfg), "the config does not survive YAML"
    assert subject.make() is not None, "the default config built None"


def _check_protocol(subject: StageUnderTest) -> None:
    name, dist = (subject.registered.spec.name, subject.registered.distribution) if subject.registered else ("?", "?")
    stage = subject.make()
    try:
        plugins.check_stage_class(subject.kind, type(stage), name, dist)
        plugins.check_stage_object(subject.kind, stage, name, dist)
    except ConfigError as e:
        raise AssertionError(str(e)) from None


def _check_picklable(subject: StageUnderTest) -> None:
    stage = subject.make()
    try:
        copy = pickle.loads(pickle.dumps(stage))
    except Exception as e:
        raise AssertionError(f"a fresh stage does not survive pickle: {type(e).__name__}: {e}") from e
    assert type(copy) is type(stage), f"unpickled as {type(copy).__qualname__}, not {type(stage).__qualname__}"


def stage_checks(stage: object, kind: str | None = None, overrides: dict[str, Any] | None = None) -> list[Check]:
    """Every check of a stage, labelled: the common ones (:func:`common_checks`) and its kind's
    (:attr:`tcp.core.plugins.KindSpec.check`), for one test per check (``pytest.mark.parametrize``).

    Parameters
    ----------
    stage : RegisteredStage, StageSpec or a built stage
        See :func:`stage_under_test`.
    kind : str, optional
        The kind of a built stage whose class is not registered.
    overrides : dict, optional
        Config options for every build (a spec only).
    """
    subject = stage_under_test(stage, kind, overrides)
    kind_checks = plugins.kind_check(subject.kind)(subject.make)
    return [(name, labelled(subject.label, name, fn)) for name, fn in common_checks(subject) + list(kind_checks)]


def check_stage(stage: object, kind: str | None = None, overrides: dict[str, Any] | None = None) -> None:
    """Check a stage against the contract of its kind, the way tcp's own stages are checked.

    Runs :func:`stage_checks` in order and stops at the first failure: shapes, dtypes, determinism,
    picklability, the fitted-state round trip (where the kind has one) and the errors bad input raises.

    Raises
    ------
    AssertionError
        ``stage <group>/<name> (dist <distribution>): <check>: <what failed>``.
    """
    for _, check in stage_checks(stage, kind, overrides):
        check()
