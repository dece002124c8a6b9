"""Helpers shared by several test modules (no fixtures here: those live in conftest.py)."""

import json

import numpy as np


def rewrite_model(src, dst, edit):
    """Copy a model.npz with its JSON document changed by ``edit(document)``."""
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    doc = json.loads(str(arrays["__meta__"][()]))
    edit(doc)
    arrays["__meta__"] = np.array(json.dumps(doc))
    with open(dst, "wb") as f:
        np.savez(f, **arrays)
    return dst


def compose_hydra(*overrides):
    """The ``train`` config composed with ``overrides``, its ``hydra`` node included (the launcher tests)."""
    from hydra import compose, initialize_config_dir

    from tcp.core import plugins
    from tcp.cli import conf_dir

    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose("train", overrides=list(overrides), return_hydra_config=True)


def sim_small_pipeline():
    """``(stages, stage_cfgs, pairing_cfg)`` of the composed ``data=sim_small`` config, as ``build_samples`` takes them."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from tcp.core import plugins
    from tcp.cli import conf_dir
    from tcp.experiment import STAGE_KINDS, build_stages

    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=sim_small"])
    stage_cfgs = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in STAGE_KINDS}
    return build_stages(cfg), stage_cfgs, OmegaConf.to_container(cfg.pairing)


def service_unavailable(what: str, script: str, detail: str = "") -> None:
    """A test whose service (a SLURM cluster, a tracking server, a database) is not there: under ``CI=true``
    (``.ci/run`` starts every service) it fails, elsewhere it skips with a message naming the script that
    starts the service. Never returns."""
    import os

    import pytest

    message = f"{what} is not running: start it with {script}" + (f" ({detail})" if detail else "")
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"CI=true: {message}")
    pytest.skip(message)


def team_sweep(tcp_exe, cwd, uri, experiment="team"):
    """A two-job joblib sweep (``data=sim_small``, CD gates 0.4 and 0.5) logged to the tracking server at
    ``uri``, checked as a team would read it back: one parent, two FINISHED children of it, one per gate.
    Returns ``(client, runs, parents, children)``."""
    import os
    import subprocess

    from mlflow import MlflowClient

    r = subprocess.run(
        [
            tcp_exe,
            "train",
            "-m",
            "data=sim_small",
            "tnud.cd_gate=0.4,0.5",
            "hydra/launcher=joblib",
            "hydra.launcher.n_jobs=2",
            "progress=false",
            "tracking=server",
            f"tracking.experiment={experiment}",
        ],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, "MLFLOW_TRACKING_URI": uri},
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-5000:]
    client = MlflowClient(uri)
    runs = client.search_runs([client.get_experiment_by_name(experiment).experiment_id])
    parents = [x for x in runs if "mlflow.parentRunId" not in x.data.tags]
    children = [x for x in runs if "mlflow.parentRunId" in x.data.tags]
    assert len(parents) == 1 and len(children) == 2
    assert {x.info.status for x in runs} == {"FINISHED"}
    assert {x.data.tags["mlflow.parentRunId"] for x in children} == {parents[0].info.run_id}
    assert sorted(x.data.params["tnud.cd_gate"] for x in children) == ["0.4", "0.5"]
    return client, runs, parents, children
