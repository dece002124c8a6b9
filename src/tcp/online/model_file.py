"""The model file as online prediction meets it: where it is (:func:`resolve_model`), its JSON document read and
its format checked (:func:`read_model_document`), and the document's stage configs checked to name only
registered stages (:func:`check_model_targets`), all before anything is imported or built from it.

Model references: a file path; a run's output folder or an MLflow pyfunc model folder (its
``artifacts/model.npz``); an MLflow artifact URI (``runs:/<run id>/model.npz``, ``models:/...``,
``mlflow-artifacts:/...``), downloaded with ``mlflow.artifacts.download_artifacts``; or a bare run id (32 hex
digits), read as ``runs:/<id>/model.npz``.
"""

from __future__ import annotations

import re
from pathlib import Path

from tcp.core import contracts, plugins
from tcp.core.errors import ConfigError, InputError
from tcp.core.plugins import KINDS
from tcp.core.uri import fetch_artifact


def resolve_model(ref, tracking_uri: str | None = None) -> Path:
    """A local ``model.npz`` for a file path, an MLflow artifact URI or a bare MLflow run id.

    Raises
    ------
    InputError
        Naming the reference and what was expected, when it is none of these or cannot be fetched.
    """
    ref_s = str(ref)
    path = Path(ref_s).expanduser()
    if path.is_file():
        return path
    found = _model_in(path) if path.is_dir() else None
    if found is not None:
        return found
    uri = None
    if "://" in ref_s or ref_s.startswith(("runs:/", "models:/", "mlflow-artifacts:/")):
        uri = ref_s
    elif contracts.is_run_id(ref_s):
        uri = f"runs:/{ref_s}/model.npz"
    if uri is None:
        raise InputError(
            ref_s,
            "no such model file; expected a model.npz written by `tcp train`, an MLflow run id "
            "(32 hex digits) or an artifact URI such as runs:/<run id>/model.npz",
        )
    if re.fullmatch(r"runs:/[^/]+/?", uri):
        uri = uri.rstrip("/") + "/model.npz"
    local = fetch_artifact(uri, tracking_uri)
    if local.is_dir():
        local = _model_in(local) or local / "model.npz"
    if not local.is_file():
        raise InputError(uri, f"the artifact has no model.npz (downloaded to {local.parent})")
    return local


def _model_in(folder: Path) -> Path | None:
    """The model.npz of a run's output folder, or of an MLflow pyfunc model folder (``artifacts/model.npz``)."""
    return next((p for p in (folder / "model.npz", folder / "artifacts" / "model.npz") if p.is_file()), None)


def read_model_document(path) -> dict:
    """The JSON document of a ``model.npz`` (format, tcp version, ...), checked before anything is built.

    Read with bounds (:class:`tcp.model.archive.ModelArchive`: the document's size and depth; no array is read)."""
    from tcp.model.archive import ModelArchive  # deferred: the tcp.model package imports torch and GPyTorch
    from tcp.model.gated import _META_KEY, format_version  # deferred: torch and GPyTorch

    path = Path(path)
    try:
        with ModelArchive(path, _META_KEY) as archive:
            document = archive.document()
    except InputError:
        raise
    except Exception as e:  # not a zip/npz, truncated
        raise InputError(
            path, f"not a tcp model file ({type(e).__name__}: {e}); expected the model.npz that `tcp train` writes"
        ) from None
    format_version(document, path)  # InputError naming both versions when this tcp cannot read it
    return document


def check_model_targets(document: dict, source) -> None:
    """Refuse a model document that would make loading it run anything but registered stages.

    The stage configs (``meta.stages.<kind>``, ``meta.regressor``, a trainable descriptor's
    ``descriptor.config``) are checked by :func:`tcp.core.plugins.check_stage_node` for their kind; the
    regressors' classes and states by :func:`tcp.model.check_regressor_entry`; every other value of the
    document must hold no ``_target_`` and none of Hydra's special keys, at any depth. Nothing is imported
    or built here.

    Raises
    ------
    tcp.core.errors.ConfigError
        One line naming ``source``, the refused node's path in the document and the target or key.
    """
    from tcp.model.gated import check_regressor_entry  # deferred: tcp.model.gated imports torch and GPyTorch

    source = str(source)
    stages = plugins.discover_stages()
    rest = dict(document)
    meta = rest.pop("meta", None)
    meta = dict(meta) if isinstance(meta, dict) else meta
    if isinstance(meta, dict):
        stage_cfgs = meta.pop(contracts.META_STAGES, None)
        if isinstance(stage_cfgs, dict):
            for kind, node in stage_cfgs.items():
                if kind not in KINDS:
                    raise ConfigError(f"{source}: meta.stages.{kind}: unknown stage kind; allowed: {sorted(KINDS)}")
                plugins.check_stage_node(kind, node, source, stages, where=f"meta.stages.{kind}")
        elif stage_cfgs is not None:
            plugins.check_plain_value(stage_cfgs, source, "meta.stages")
        if meta.get(contracts.META_REGRESSOR) is not None:
            plugins.check_stage_node(
                "regressor", meta.pop(contracts.META_REGRESSOR), source, stages, where="meta.regressor"
            )
    plugins.check_plain_value(meta, source, "meta")
    descriptor = rest.pop("descriptor", None)
    if isinstance(descriptor, dict) and descriptor.get("config") is not None:
        descriptor = dict(descriptor)
        plugins.check_stage_node("descriptor", descriptor.pop("config"), source, stages, where="descriptor.config")
    plugins.check_plain_value(descriptor, source, "descriptor")
    regressors = rest.pop("regressors", None)
    if isinstance(regressors, dict):
        for name, entry in regressors.items():
            check_regressor_entry(entry, source, f"regressors.{name}", stages)
    else:
        plugins.check_plain_value(regressors, source, "regressors")
    for key, value in rest.items():
        plugins.check_plain_value(value, source, str(key))
