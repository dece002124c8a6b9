"""What MLflow accepts: keys made valid, values cut to its limits, and a (Hydra) config flattened into params
with dotted keys (:func:`flatten_config`)."""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from tcp.core.errors import ConfigError

log = logging.getLogger(__name__)

# MLflow's limits (mlflow.utils.validation, MLflow 3.18).
MAX_PARAM_VALUE_LENGTH = 6000
MAX_TAG_VALUE_LENGTH = 8000
MAX_KEY_LENGTH = 250
MAX_PARAMS_TAGS_PER_BATCH = 100
MAX_METRICS_PER_BATCH = 1000

_INVALID_KEY_CHARS = re.compile(r"[^/\w.\- :]")


def sanitize_key(key: str) -> str:
    """A param/metric/tag key MLflow accepts: characters outside ``[/\\w.\\- :]`` become ``_``;
    at most 250 characters."""
    key = _INVALID_KEY_CHARS.sub("_", str(key))
    return key[:MAX_KEY_LENGTH] or "_"


def _truncate(value: Any, limit: int) -> str:
    text = str(value)
    return text if len(text) <= limit else text[:limit]


def _flatten(node: Any, prefix: str, out: dict[str, str]) -> None:
    if isinstance(node, Mapping) and node:
        for key, value in node.items():
            _flatten(value, f"{prefix}.{key}" if prefix else str(key), out)
        return
    key = sanitize_key(prefix)
    if key in out:
        log.warning("config keys %r and an earlier one both become param %r; keeping the first", prefix, key)
        return
    out[key] = _truncate(node, MAX_PARAM_VALUE_LENGTH)


def flatten_config(cfg: Mapping | DictConfig) -> dict[str, str]:
    """Flatten a (resolved) config into MLflow params with dotted keys.

    Parameters
    ----------
    cfg : Mapping or DictConfig
        The config. Interpolations are resolved; a top-level ``hydra`` node is left out.

    Returns
    -------
    dict of str to str
        ``{"a.b.c": "value"}``. Lists (and empty mappings) keep their string form, values are cut
        to MLflow's 6000-character limit and keys are made valid for MLflow (see
        :func:`sanitize_key`).

    Examples
    --------
    >>> flatten_config({"a": {"b": 1, "c": [1, 2]}, "hydra": {"run": 1}})
    {'a.b': '1', 'a.c': '[1, 2]'}
    """
    if isinstance(cfg, DictConfig):
        container = {}
        for key in cfg.keys():
            if key == "hydra":
                continue
            if OmegaConf.is_missing(cfg, key):
                container[key] = "???"
                continue
            value = cfg[key]
            if isinstance(value, (DictConfig, ListConfig)):
                value = OmegaConf.to_container(value, resolve=True, enum_to_str=True)
            container[key] = value
    elif isinstance(cfg, Mapping):
        container = {key: value for key, value in cfg.items() if key != "hydra"}
    else:
        raise ConfigError(f"flatten_config: expected a mapping or DictConfig, got {type(cfg).__name__}")
    out: dict[str, str] = {}
    _flatten(container, "", out)
    return out


def _to_plain(obj: Any) -> Any:
    if isinstance(obj, (DictConfig, ListConfig)):
        return OmegaConf.to_container(obj, resolve=True, enum_to_str=True)
    return obj
