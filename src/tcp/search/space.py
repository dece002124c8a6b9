"""A search space in Hydra's own sweep syntax, as Optuna distributions.

``hydra.sweeper.params`` (a ``conf/search/`` file, or the command line) maps a config key -- any option, a config
group too -- to a sweep: ``choice(a,b,...)`` is categorical, ``range(start,stop[,step])`` an integer grid,
``interval(low,high)`` a float range, ``tag(log, interval(...))`` on a log scale and ``tag(int, interval(...))``
an integer range. A plain value (``data=sim_small``) is fixed: every trial gets it. :func:`parse_space` reads
them (with Hydra's own override parser), :func:`trial_overrides` writes a trial's values back as overrides, and
:func:`describe` names a trial by what it changes (``tnud.cd_gate=0.41 regressor/kernel=matern52``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from tcp.core.errors import ConfigError

FIXED_BY_THE_SPLIT = ("seed", "split", "data")
"""Keys a search may not vary: they change the rows each trial is validated on (a search compares settings on the
same validation folds)."""


@dataclass(frozen=True)
class Space:
    """The searched keys with their Optuna distributions, and the fixed overrides every trial gets."""

    distributions: dict[str, Any]  # key -> optuna.distributions.BaseDistribution
    fixed: tuple[str, ...]  # overrides, as given

    def as_text(self) -> dict[str, str]:
        """Key -> the distribution in words (the parent run's ``search.space.<key>`` params)."""
        return {k: _words(d) for k, d in self.distributions.items()}


def _words(d: Any) -> str:
    from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

    if isinstance(d, CategoricalDistribution):
        return f"choice({', '.join(map(str, d.choices))})"
    if isinstance(d, (FloatDistribution, IntDistribution)):
        kind = "int " if isinstance(d, IntDistribution) else ""
        scale = "log " if d.log else ""
        step = f", step {d.step}" if d.step not in (None, 1) else ""
        return f"{scale}{kind}interval({d.low}, {d.high}{step})"
    return repr(d)


def parse_space(params: Mapping[str, Any] | None, arguments: Iterable[str], config_loader: Any) -> Space:
    """The space of ``params`` (``hydra.sweeper.params``) and of the command line's ``arguments`` (a sweep there is
    searched too; the rest are fixed). A key of :data:`FIXED_BY_THE_SPLIT`, or a sweep no distribution fits, is a
    :class:`ConfigError` naming it."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    given = [f"{k}={v}" for k, v in (params or {}).items()] + list(arguments)
    parser = OverridesParser.create(config_loader=config_loader)
    distributions: dict[str, Any] = {}
    fixed: list[str] = []
    for text, override in zip(given, parser.parse_overrides(given)):
        key = override.get_key_element()
        if not override.is_sweep_override():
            fixed.append(text)
            continue
        bare = key.lstrip("+~").split("@", 1)[0]
        if bare.split(".", 1)[0].split("/", 1)[0] in FIXED_BY_THE_SPLIT:
            raise ConfigError(
                f"hydra.sweeper.params: {key} is searched, but a search compares its trials on the same "
                f"validation folds: {', '.join(FIXED_BY_THE_SPLIT)} (and what is under them) stay fixed"
            )
        distributions[key] = distribution(key, override.value())
    if not distributions:
        raise ConfigError(
            "hydra.sweeper.params: nothing to search; name a search space (search=tnud_kernel) or give a sweep "
            "such as 'tnud.cd_gate=interval(0.3,0.6)'"
        )
    return Space(distributions=distributions, fixed=tuple(fixed))


def distribution(key: str, sweep: Any) -> Any:
    """The Optuna distribution of one Hydra sweep (``choice``, ``range``, ``interval``, with the tags ``log`` and
    ``int``)."""
    from hydra.core.override_parser.types import ChoiceSweep, IntervalSweep, RangeSweep
    from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

    tags = set(sweep.tags)
    log = "log" in tags
    if isinstance(sweep, ChoiceSweep):
        if log:
            raise ConfigError(f"hydra.sweeper.params.{key}: tag(log, ...) needs an interval or a range, not a choice")
        return CategoricalDistribution([_plain(v, key) for v in sweep.list])
    if isinstance(sweep, RangeSweep):
        start, stop, step = float(sweep.start or 0), float(sweep.stop or 0), float(sweep.step or 1)
        if not all(float(v).is_integer() for v in (start, stop, step)):
            return CategoricalDistribution([float(v) for v in _frange(start, stop, step)])
        last = int(start) + (len(range(int(start), int(stop), int(step))) - 1) * int(step)
        return IntDistribution(int(start), last, log=log, step=1 if log else int(step))
    if isinstance(sweep, IntervalSweep):
        low, high = float(sweep.start or 0), float(sweep.end or 0)
        if not low < high:
            raise ConfigError(f"hydra.sweeper.params.{key}: interval({low}, {high}): expected low < high")
        if log and low <= 0:
            raise ConfigError(f"hydra.sweeper.params.{key}: tag(log, interval({low}, {high})): expected low > 0")
        if "int" in tags:
            return IntDistribution(int(low), int(high), log=log)
        return FloatDistribution(low, high, log=log)
    raise ConfigError(f"hydra.sweeper.params.{key}: {sweep!r}: expected choice(...), range(...) or interval(...)")


def _frange(start: float, stop: float, step: float) -> list[float]:
    n = int((stop - start) / step + 1e-9)
    return [start + i * step for i in range(max(n, 0))]


def _plain(value: Any, key: str) -> Any:
    """A choice's value as Optuna keeps it (None, bool, int, float or str)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise ConfigError(f"hydra.sweeper.params.{key}: choice value {value!r}: expected a number, a string or null")


def override_value(value: Any) -> str:
    """A sampled value as Hydra's override grammar reads it back (``null``, ``true``, ``0.41``, ``matern52``)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def trial_overrides(space: Space, params: Mapping[str, Any]) -> list[str]:
    """The overrides of one trial: the fixed ones, then each searched key at its sampled value."""
    return [*space.fixed, *(f"{k}={override_value(params[k])}" for k in space.distributions)]


def describe(params: Mapping[str, Any]) -> str:
    """A trial in words, by what it changes: ``tnud.cd_gate=0.41 regressor/kernel=matern52`` (floats to 4
    significant digits)."""
    return " ".join(f"{k}={f'{v:.4g}' if isinstance(v, float) else override_value(v)}" for k, v in params.items())
