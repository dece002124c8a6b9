"""What the Hydra verbs (``tcp train``, ``tcp prepare``) share: the composition configs, Hydra's command line,
and a Hydra or OmegaConf error turned into one line."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from tcp.core import plugins, schema
from tcp.core.errors import ConfigError


def conf_dir() -> Path:
    """The composition configs: $TCP_CONF_DIR, else conf/ of the source checkout tcp is installed from."""
    env = os.environ.get("TCP_CONF_DIR")
    if env:
        return Path(env).resolve()
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / "conf" / "train.yaml").is_file():
            return parent / "conf"
    raise SystemExit(
        "tcp: cannot find conf/train.yaml; install tcp editable from its checkout (pip install -e .) or set TCP_CONF_DIR"
    )


def full_error() -> bool:
    """Hydra's switch for complete stack traces (``HYDRA_FULL_ERROR=1``), which tcp honours for ``train`` too."""
    return os.environ.get("HYDRA_FULL_ERROR") == "1"


def _error_text(error) -> str:
    """One exception's message as one line: no ``full_key:``/``object_type=`` detail lines, no config search
    path, the available options of a group listed with commas."""
    lines: list[str] = []
    options: list[str] | None = None
    for line in str(error).splitlines():
        if line.startswith("Config search path"):
            break
        if line.startswith("\t") and options is not None:
            options.append(line.strip())
        elif line.strip() and not line.startswith(" "):
            if options:
                lines.append(", ".join(options))
            options = [] if line.startswith("Available options") else None
            lines.append(line.strip())
    if options:
        lines.append(", ".join(options))
    return " ".join(lines)


def one_line(error, schemas=()) -> str:
    """A Hydra or OmegaConf error and its direct cause (what Hydra itself prints) as one line.

    An unknown key of a structured config (``Key 'foo' not in 'PairingConfig'``) gets the key's full name
    and the schema's fields, from ``schemas`` (dataclasses, looked up by name), in place of Hydra's
    ``+key`` hint (appending to a schema is refused as well).
    """
    import dataclasses
    import re

    from omegaconf.errors import OmegaConfBaseException

    chain = [error] + ([error.__cause__] if isinstance(error.__cause__, OmegaConfBaseException) else [])
    parts = [t for t in (_error_text(e) for e in chain) if t and t != "None"]
    text = "; ".join(dict.fromkeys(parts))
    full = "\n".join(str(e) for e in chain)
    unknown = re.search(r"Key '([^']+)' not in '(\w+)'", full)
    if unknown:
        text = re.sub(r"\s*To append to your config use \S+", "", text)
        key = re.search(r"full_key: (\S+)", full)
        if key and key.group(1) not in text:
            text += f" (key {key.group(1)})"
        node = {s.__name__: s for s in schemas}.get(unknown.group(2))
        if node is not None and dataclasses.is_dataclass(node):
            text += f"; allowed: {', '.join(f.name for f in dataclasses.fields(node))}"
    return text


class _HydraJobLineFilter:
    """``sys.stderr`` without Hydra's ``Error executing job with overrides: [...]`` line: a single run's
    overrides are the user's own command line, and the error itself follows in one line."""

    PREFIX = "Error executing job with overrides: "

    def __init__(self, stream):
        self.stream = stream

    def write(self, text):
        return len(text) if text.startswith(self.PREFIX) else self.stream.write(text)

    def __getattr__(self, name):
        return getattr(self.stream, name)


def hydra_command(prog: str, task, argv):
    """Run ``task(cfg)`` as the Hydra app composed from ``conf/train.yaml`` with Hydra's command line ``argv``.

    A config mistake (composition, a value out of range) is raised as one ConfigError line, without a
    traceback unless ``HYDRA_FULL_ERROR=1``."""
    import hydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    stages = plugins.register_stages(conf_dir())

    @hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="train")
    def _app(cfg):
        return task(cfg)

    sys.argv = [prog] + list(argv)
    if full_error():
        return _app()
    multirun = any(a in ("-m", "--multirun") for a in argv)  # there, Hydra's line says which job failed
    old = os.environ.get("HYDRA_FULL_ERROR")
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra re-raises instead of printing a trace: tcp reports it in one line
    stderr = sys.stderr
    if not multirun:
        sys.stderr = _HydraJobLineFilter(stderr)
    try:
        return _app()
    except (HydraException, OmegaConfBaseException) as e:
        raise ConfigError(one_line(e, [*schema.GROUP_NODES.values(), *(r.spec.config for r in stages)])) from None
    finally:
        sys.stderr = stderr
        if old is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = old


def _override_key(arg: str) -> str:
    """The key of a Hydra override (``+data.sim.seed=3`` -> ``data.sim.seed``; ``hydra/launcher=joblib`` ->
    ``hydra/launcher``)."""
    return arg.lstrip("+~").split("=", 1)[0]


def split_hydra_argv(argv) -> tuple[list[str], list[str]]:
    """Hydra's command line as (its flags with their values, in order; the overrides, in order), as Hydra's
    own parser reads it (flags and overrides may be mixed): the two can then be given flags first, which
    Hydra's parser always accepts (it refuses overrides, a flag, then more overrides)."""
    from hydra._internal.utils import get_args_parser  # the parser hydra.main itself uses

    overrides = list(get_args_parser().parse_intermixed_args(list(argv)).overrides)
    flags, pending = [], list(overrides)
    for a in argv:
        if pending and a == pending[0]:
            pending.pop(0)
        else:
            flags.append(a)
    return flags, overrides
