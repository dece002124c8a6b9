"""Where MLflow data lives: the tracking URI of a ``tracking`` section, and artifact URIs fetched to files.

The bottom of the house for everything that talks to an MLflow store: :mod:`tcp.reporting.tracking` logs
runs to the URI :func:`resolve_uri` gives, and online prediction (:mod:`tcp.online.predict`) fetches a
model named by a ``runs:/`` or ``models:/`` URI with :func:`fetch_artifact` and knows nothing else of
MLflow. Imports nothing of tcp but its errors; MLflow itself is imported only inside
:func:`fetch_artifact` (deferred: ``import mlflow`` takes seconds).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from tcp.core.errors import ConfigError, InputError

_TRACKING_KEYS = ("enabled", "uri", "experiment", "run_name")


@dataclass(frozen=True)
class TrackingSettings:
    """The ``tracking`` section, checked and with its defaults filled in."""

    enabled: bool = True
    uri: str | None = None
    experiment: str = "tcp"
    run_name: str | None = None


def tracking_settings(tracking_cfg: Mapping | None) -> TrackingSettings:
    """Check a ``tracking`` section and fill in its defaults.

    Parameters
    ----------
    tracking_cfg : Mapping or DictConfig or None
        The ``tracking`` section (keys ``enabled``, ``uri``, ``experiment``, ``run_name``; others
        are ignored so that other modules may add their own). ``None`` means all defaults.

    Returns
    -------
    TrackingSettings

    Raises
    ------
    ConfigError
        If the section is not a mapping or a value has the wrong type; the message names the key.
    """
    if tracking_cfg is None:
        return TrackingSettings()
    section = (
        OmegaConf.to_container(tracking_cfg, resolve=True) if isinstance(tracking_cfg, DictConfig) else tracking_cfg
    )
    if not isinstance(section, Mapping):
        raise ConfigError(
            f"tracking: expected a mapping with keys {', '.join(_TRACKING_KEYS)}, got {type(section).__name__}"
        )
    defaults = TrackingSettings()
    values = {key: section.get(key, getattr(defaults, key)) for key in _TRACKING_KEYS}
    if not isinstance(values["enabled"], bool):
        raise ConfigError(f"tracking.enabled: expected true or false, got {values['enabled']!r}")
    for key in ("uri", "run_name"):
        if values[key] is not None and not isinstance(values[key], str):
            raise ConfigError(f"tracking.{key}: expected a string or null, got {values[key]!r}")
    if not isinstance(values["experiment"], str) or not values["experiment"].strip():
        raise ConfigError(f"tracking.experiment: expected a non-empty string, got {values['experiment']!r}")
    return TrackingSettings(**values)


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI, or None for other URIs (and in-memory ones)."""
    prefix = "sqlite:///"
    if not uri.startswith(prefix):
        return None
    path = uri[len(prefix) :].split("?", 1)[0]
    if not path or path == ":memory:":
        return None
    return Path(path)


def resolve_uri(tracking_cfg: Mapping | None, launch_dir: Path | None = None) -> str:
    """The tracking URI of a ``tracking`` section.

    Parameters
    ----------
    tracking_cfg : Mapping or DictConfig or None
        The ``tracking`` section.
    launch_dir : Path, optional
        The folder the job was launched from (:attr:`tcp.core.jobplace.JobPlace.launch_dir`); default the CWD.

    Returns
    -------
    str
        ``tracking.uri`` when set, else ``sqlite:///<absolute launch dir>/outputs/mlflow.db``, where for
        a Hydra job the launch dir is the one Hydra was launched from (``hydra.runtime.cwd``, which differs
        from its CWD only under ``hydra.job.chdir=true``), so a sweep's parent and its jobs share one store. For
        a local SQLite URI the database's folder is created (SQLite does not create it).

    Examples
    --------
    >>> resolve_uri({"uri": "http://mlflow.example:5000"})
    'http://mlflow.example:5000'
    """
    settings = tracking_settings(tracking_cfg)
    uri = settings.uri
    if uri is None:
        uri = f"sqlite:///{((launch_dir or Path.cwd()) / 'outputs' / 'mlflow.db').resolve()}"
    db = sqlite_path(uri)
    if db is not None:
        db.parent.mkdir(parents=True, exist_ok=True)
    return uri


def fetch_artifact(uri: str, tracking_uri: str | None = None) -> Path:
    """The local path of an MLflow artifact URI (``runs:/<id>/model.npz``, ``models:/<name>/1``, ...).

    ``tracking_uri`` defaults to ``$MLFLOW_TRACKING_URI``, else :func:`resolve_uri` of the defaults.

    Raises
    ------
    InputError
        Naming the URI and the store, when the artifact cannot be fetched.
    """
    try:
        import mlflow.artifacts  # deferred: importing MLflow takes seconds
    except ImportError:  # pragma: no cover - mlflow is a dependency
        raise InputError(uri, "MLflow model URIs need the mlflow package") from None
    if tracking_uri is None:
        tracking_uri = os.environ.get("MLFLOW_TRACKING_URI")
    if tracking_uri is None:
        tracking_uri = resolve_uri(None)
    try:
        # MLflow 3.18 resolves a run's logged model (runs:/<id>/model) in the global tracking store, not tracking_uri
        with using_tracking_uri(tracking_uri):
            return Path(mlflow.artifacts.download_artifacts(artifact_uri=uri, tracking_uri=tracking_uri))
    except Exception as e:  # MlflowException, OSError, ...: say what was asked where
        raise InputError(uri, f"cannot download the model from the MLflow store {tracking_uri}: {e}") from None


def using_tracking_uri(uri):
    """MLflow's global tracking URI set to ``uri`` for a block, then restored as it was (unset stays unset)."""
    try:
        from mlflow.tracking._tracking_service.utils import _use_tracking_uri  # deferred: MLflow is heavy
    except ImportError:  # pragma: no cover - a future MLflow without the private helper
        return contextlib.nullcontext()
    return _use_tracking_uri(uri)
