"""How ``tcp predict`` reads a ROS bag: the model's saved bag options (without machine-local paths), the user's
``--bag-config`` file and ``--bag KEY=VALUE`` pairs over them, merged and validated as
:class:`tcp.data.rosbag.RosbagConfig` fields."""

from __future__ import annotations

from pathlib import Path

from tcp.core.errors import InputError
from tcp.data.rosbag.config import LOCAL_OPTIONS, RosbagConfig, shareable_options


def model_bag_options(options, source) -> dict | None:
    """A model's saved bag options (its metadata ``bag``) without the machine-local paths
    (:data:`tcp.data.rosbag.LOCAL_OPTIONS`: ``cache_dir``, ``side_file``), which a model file must not choose:
    where prediction writes its frames, which side file it reads. A path found there is logged and ignored;
    the user's own bag options (``--bag``, ``--bag-config``, ``Predictor.load(bag=...)``) may set them."""
    import logging

    if not isinstance(options, dict):
        return options  # None, or not a mapping: merge_bag_options names it
    ignored = {k: options[k] for k in LOCAL_OPTIONS if options.get(k) is not None}
    if ignored:
        logging.getLogger(__name__).warning(
            "%s: ignored the model's bag option(s) %s: a model file chooses no local path (set them with --bag)",
            source,
            ignored,
        )
    return shareable_options(options)


def merge_bag_options(base, override, source="bag options") -> dict | None:
    """ROS bag reading options ``override`` over ``base`` (each a mapping of
    :class:`tcp.data.rosbag.RosbagConfig` fields, or ``None``); ``topics`` merges per topic. The result
    is validated (an unknown field or a bad value raises ConfigError naming it); ``None`` when both are."""
    if base is None and override is None:
        return None
    out = dict(base or {})
    for key, value in dict(override or {}).items():
        if key == "topics" and isinstance(value, dict) and isinstance(out.get("topics"), dict):
            out["topics"] = {**out["topics"], **value}
        else:
            out[key] = value
    RosbagConfig.coerce(dict(out), source=source)
    return out


def parse_bag_options(pairs, config_file=None) -> dict | None:
    """``tcp predict``'s ``--bag-config FILE`` (a YAML mapping of bag options, or a run's ``config.yaml``,
    whose ``data.bag`` is taken) and ``--bag KEY=VALUE`` pairs (values in YAML; ``topics.image=/cam``
    sets one topic) as one mapping, the pairs over the file; ``None`` when neither is given."""
    import yaml

    options = None
    if config_file is not None:
        path = Path(config_file)
        try:
            loaded = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as e:
            raise InputError(path, f"cannot read the bag options: {e}") from None
        if isinstance(loaded, dict) and isinstance(loaded.get("data"), dict) and "bag" in loaded["data"]:
            loaded = loaded["data"]["bag"]
        if not isinstance(loaded, dict):
            raise InputError(
                path, "expected a YAML mapping of bag options (e.g. imu_axis: x), or a run's config.yaml with data.bag"
            )
        options = dict(loaded)
    for pair in pairs or []:
        key, sep, text = pair.partition("=")
        if not sep or not key:
            raise InputError(
                "--bag", f"expected KEY=VALUE (e.g. imu_axis=x or topics.image=/camera/image), got {pair!r}"
            )
        value = yaml.safe_load(text) if text else None
        options = dict(options or {})
        if key.startswith("topics."):
            options["topics"] = {**dict(options.get("topics") or {}), key[len("topics.") :]: value}
        else:
            options[key] = value
    return options
