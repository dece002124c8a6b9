"""tcp compare: the selection on validation (pure functions), the interval cells, and whole comparisons against
hand-made MLflow sqlite stores (no tcp train, no GP fit): tables, the planted selection, refusals, files, errors."""

from __future__ import annotations

import re

import numpy as np
import pytest

from tcp.gp.predictive import Prediction
from tcp.model import evaluation
from tcp.reporting import compare as cmp
from tcp.reporting.compare.runs import DIGEST_TAG, CompareError, RunRow
from tcp.reporting.compare.selection import NoPick, Selection, outer_fold_rows, score_outer_folds, select_on_validation
from tcp.reporting.compare.tables import (
    fmt_interval,
    primary_selection,
    selection_text,
    setting_label,
    table_calibration,
    table_difference,
    table_rmse,
)

slow = pytest.mark.slow  # a sweep logged to an MLflow store and compared

# ---- planted child runs: validation favours setting A, test favours B ------------------------------------------

K = 3  # outer folds
N_FRAMES = 72  # two rows (ROIs) per frame, both with the frame's target
VAL = {"A": [0.20, 0.21, 0.22], "B": [0.30, 0.31, 0.32], "C": [0.35, 0.35, 0.15]}  # fold.val.tnud.all.rmse per fold
ERR_SD = {"A": 0.30, "B": 0.10, "C": 0.20}  # test error sd of each setting: B is best on test, A worst
GATE = {"A": 0.4, "B": 0.45, "C": 0.5}


def planted_rows(seed=7) -> dict:
    """Out-of-fold rows shared by every planted child: run, s (m), fold, side, frame, y, non_uniform; and each
    setting's predictions of them (``mean_<X>``) and the pooled GP's (``pooled``)."""
    rng = np.random.default_rng(seed)
    frame = np.repeat(np.arange(N_FRAMES), 2)
    rows = {
        "frame_id": frame,
        "side": np.tile([0, 1], N_FRAMES),
        "run": np.array([f"run_{f % 2}" for f in frame]),
        "s": (frame // 2) * 1.7,
        "fold": frame % K,
        "repeat": np.zeros(frame.size, int),
    }
    rows["y"] = np.repeat(rng.uniform(0.3, 1.5, N_FRAMES), 2)
    rows["non_uniform"] = np.repeat(rng.random(N_FRAMES) < 0.3, 2)
    for x, sd in ERR_SD.items():
        rows[f"mean_{x}"] = rows["y"] + rng.normal(0, sd, frame.size)
    rows["pooled"] = rows["y"] + rng.normal(0, 0.2, frame.size)
    return rows


def _pred(mean, sd):
    return Prediction(mean=np.asarray(mean, float), std_f=np.full(len(mean), sd), std_y=np.full(len(mean), sd))


def child_metrics(rows, x) -> tuple[dict, dict]:
    """What a child of setting ``x`` logs: (summary metrics, {metric: [value per fold]}), computed as tcp train
    computes them (tcp.model.evaluation) from the planted predictions."""
    y, label = rows["y"], rows["non_uniform"]
    preds = {"tnud": _pred(rows[f"mean_{x}"], ERR_SD[x]), "pooled": _pred(rows["pooled"], 0.2)}
    boot = cmp_boot(rows)
    summary = evaluation.model_metrics(y, label, preds)
    summary.update(evaluation.interval_metrics(y, label, preds, boot))
    summary["val.tnud.all.rmse"] = float(np.mean(VAL[x]))
    summary["split.folds_total"] = K
    per_fold = {"fold.val.tnud.all.rmse": VAL[x], "fold.tnud.all.rmse": [], "fold.pooled.all.rmse": []}
    for j in range(K):
        m = rows["fold"] == j
        per_fold["fold.tnud.all.rmse"].append(float(np.sqrt(np.mean((y[m] - rows[f"mean_{x}"][m]) ** 2))))
        per_fold["fold.pooled.all.rmse"].append(float(np.sqrt(np.mean((y[m] - rows["pooled"][m]) ** 2))))
    return summary, per_fold


def cmp_boot(rows):
    from tcp.model.intervals import BlockBootstrap

    return BlockBootstrap.from_rows(rows["run"], rows["s"], block_length=10.0, replicates=500, seed=0, level=0.95)


def predictions_csv(rows, x) -> str:
    import pandas as pd

    frame = pd.DataFrame(
        {
            "repeat": rows["repeat"],
            "fold": rows["fold"],
            "run": rows["run"],
            "frame_id": rows["frame_id"],
            "side": rows["side"],
            "s": rows["s"],
            "y": rows["y"],
            "non_uniform": rows["non_uniform"],
            "mean": rows[f"mean_{x}"],
            "std_y": ERR_SD[x],
            "pooled_mean": rows["pooled"],
            "pooled_std_y": 0.2,
        }
    )
    return frame.to_csv(index=False)


def rmse_of(rows, x, folds=None) -> float:
    m = np.isin(rows["fold"], list(range(K)) if folds is None else folds)
    return float(np.sqrt(np.mean((rows["y"][m] - rows[f"mean_{x}"][m]) ** 2)))


def log_planted(client, exp, parent, x, rows, digest="digest-1", split_kind="blocked", validation=True):
    from mlflow.entities import Metric

    run = client.create_run(
        exp,
        run_name=f"job-{x}",
        tags={
            "mlflow.parentRunId": parent,
            "stage.descriptor": "Sfta",
            "stage.kernel": "RbfKernel",
            DIGEST_TAG: digest,
        },
    )
    rid = run.info.run_id
    params = {
        "tnud.cd_gate": GATE[x],
        "tnud.enabled": True,
        "split.kind": split_kind,
        "split.folds": K,
        "split.validation_folds": 2 if validation else 0,
        "intervals.block_length": 10.0,
        "intervals.replicates": 500,
        "intervals.seed": 0,
        "intervals.level": 0.95,
    }
    for k, v in params.items():
        client.log_param(rid, k, str(v))
    summary, per_fold = child_metrics(rows, x)
    if not validation:
        summary = {k: v for k, v in summary.items() if not k.startswith("val.")}
        per_fold = {k: v for k, v in per_fold.items() if not k.startswith("fold.val.")}
    ts = 0
    batch = [Metric(k, float(v), ts, 0) for k, v in summary.items()]
    batch += [Metric(k, float(v), ts, j) for k, vs in per_fold.items() for j, v in enumerate(vs)]
    for i in range(0, len(batch), 900):
        client.log_batch(rid, metrics=batch[i : i + 900])
    client.log_text(rid, predictions_csv(rows, x), "predictions.csv")
    client.log_text(rid, f"\x89PNG texture of {x}", "texture_pca.png")
    client.set_terminated(rid)
    return rid


# ---- the selection on validation, pure -----------------------------------------------------------------------


def _row(name, gate=0.4, digest="d", metrics=None, tnud=True, kind="random"):
    return RunRow(
        run_id=name * 4,
        name=name,
        cd_gate=gate,
        tnud_enabled=tnud,
        descriptor="Sfta",
        kernel="Rbf",
        metrics=dict(metrics or {}),
        params={"split.kind": kind},
        tags={DIGEST_TAG: digest} if digest else {},
    )


def test_select_picks_the_lowest_validation_per_fold():
    a, b, c = _row("a", 0.4), _row("b", 0.45), _row("c", 0.5)
    hist = {
        a.run_id: {0: 0.3, 1: 0.2, 2: 0.5},
        b.run_id: {0: 0.1, 1: 0.2, 2: float("nan")},
        c.run_id: {0: 0.4, 1: 0.25, 2: 0.6},
    }
    sel = select_on_validation([a, b, c], hist, "group")
    assert sel.steps == [0, 1, 2]
    assert [sel.picks[j].name for j in sel.steps] == [
        "b",
        "a",
        "a",
    ]  # fold 1: a tie goes to the earlier; fold 2: NaN passed over
    assert sel.most_picked() is a and sel.pick_counts()[a.run_id] == 2


def test_select_uses_only_the_validation_history():
    # the test metrics favour b in every fold; the selection must not move
    a = _row("a", metrics={"tnud.all.rmse": 0.9, "fold.tnud.all.rmse": 0.9})
    b = _row("b", metrics={"tnud.all.rmse": 0.1, "fold.tnud.all.rmse": 0.1})
    sel = select_on_validation([a, b], {a.run_id: {0: 0.2, 1: 0.2}, b.run_id: {0: 0.3, 1: 0.3}})
    assert {sel.picks[j].name for j in sel.steps} == {"a"}


def test_select_refuses_mixed_fold_digests():
    a, b, c = _row("a", digest="d1"), _row("b", digest="d2"), _row("c", digest=None)
    hist = {r.run_id: {0: 0.1} for r in (a, b, c)}
    with pytest.raises(
        NoPick, match=r"do not share their outer folds .*d1: a \(aaaa\); d2: b \(bbbb\); no digest: c \(cccc\)"
    ):
        select_on_validation([a, b, c], hist)
    assert isinstance(NoPick("x"), CompareError)


def test_select_refuses_without_validation_and_says_how():
    a, b = _row("a"), _row("b")
    with pytest.raises(
        NoPick,
        match=r"1 of 2 runs logged no validation .*b \(bbbb\).*never picks on test rows.*"
        r"split\.validation_folds=3",
    ):
        select_on_validation([a, b], {a.run_id: {0: 0.1}, b.run_id: {}})
    with pytest.raises(NoPick, match="different outer folds: steps"):
        select_on_validation([a, b], {a.run_id: {0: 0.1, 1: 0.2}, b.run_id: {0: 0.1}})
    with pytest.raises(NoPick, match="outer fold 0: no run has a finite"):
        select_on_validation([a, b], {a.run_id: {0: float("nan")}, b.run_id: {0: float("nan")}})


def test_a_lone_run_needs_no_pick():
    a = _row("a", digest=None)
    sel = select_on_validation([a], {})
    assert sel.lone and not sel.picks and sel.most_picked() is a


def test_tnud_none_runs_are_picked_on_the_pooled_objective():
    a, n = _row("a"), _row("n", gate=None, tnud=False)
    assert (a.validation_key, n.validation_key) == ("fold.val.tnud.all.rmse", "fold.val.pooled.all.rmse")
    assert setting_label(n) == "none"


def test_outer_fold_rows_take_each_fold_from_its_pick_and_score_like_the_run():
    import pandas as pd

    rows = planted_rows()
    a, c = _row("a"), _row("c")
    frames = {
        r.run_id: pd.read_csv(__import__("io").StringIO(predictions_csv(rows, x))) for r, x in ((a, "A"), (c, "C"))
    }
    sel = Selection("g", [a, c], [0, 1, 2], {}, {0: a, 1: a, 2: c})
    frame = outer_fold_rows(sel, frames)
    assert len(frame) == rows["y"].size
    assert set(frame.loc[frame["fold"] == 2, "picked"]) == {c.run_id} and set(
        frame.loc[frame["fold"] < 2, "picked"]
    ) == {a.run_id}
    res = score_outer_folds(frame, replicates=500)
    sq = np.concatenate(
        [(rows["y"] - rows["mean_A"])[rows["fold"] < 2] ** 2, (rows["y"] - rows["mean_C"])[rows["fold"] == 2] ** 2]
    )
    assert res["rmse"][0] == pytest.approx(np.sqrt(sq.mean()), rel=1e-12)
    assert res["rmse"][1] < res["rmse"][0] < res["rmse"][2]
    assert res["pooled_rmse"][0] == pytest.approx(np.sqrt(np.mean((rows["y"] - rows["pooled"]) ** 2)), rel=1e-12)
    assert res["diff"][0] == pytest.approx(res["rmse"][0] - res["pooled_rmse"][0], abs=1e-12)
    # a run picked in every fold scores exactly what it logged itself (same blocks, same replicate weights)
    whole = score_outer_folds(
        outer_fold_rows(Selection("g", [a, c], [0, 1, 2], {}, {j: a for j in range(3)}), frames), replicates=500
    )
    logged, _ = child_metrics(rows, "A")
    assert whole["rmse"] == pytest.approx(
        (logged["tnud.all.rmse"], logged["tnud.all.rmse.ci95_low"], logged["tnud.all.rmse.ci95_high"]), rel=1e-12
    )
    assert whole["diff"] == pytest.approx(
        (
            logged["diff.tnud_minus_pooled.all.rmse"],
            logged["diff.tnud_minus_pooled.all.rmse.ci95_low"],
            logged["diff.tnud_minus_pooled.all.rmse.ci95_high"],
        ),
        rel=1e-12,
    )
    frames[c.run_id] = frames[c.run_id][frames[c.run_id]["fold"] < 2]
    with pytest.raises(CompareError, match="holds no row of outer fold 2"):
        outer_fold_rows(sel, frames)
    frames[c.run_id] = None
    with pytest.raises(CompareError, match="picked for outer fold 2, has no predictions.csv"):
        outer_fold_rows(sel, frames)


# ---- the interval cells ----------------------------------------------------------------------------------------


def test_fmt_interval():
    assert fmt_interval(0.4541, 0.4312, 0.4779) == "0.454 [0.431, 0.478]"
    assert fmt_interval(-0.0041, -0.0167, 0.012) == "-0.004 [-0.017, 0.012]"
    assert fmt_interval(0.4541) == "0.454"
    assert fmt_interval(0.4541, float("nan"), 0.5) == "0.454"
    assert fmt_interval(float("nan"), 0.1, 0.2) == "-" and fmt_interval(None) == "-"


def _cells(text, title, label):
    """The cells (split on two or more spaces) of one labelled row of the table whose title starts with ``title``."""
    block = text[text.index(title) :].split("\n\n", 1)[0]
    for line in block.splitlines():
        s = line.strip()
        if s == label or s.startswith(label + "  "):
            return re.split(r"\s{2,}", s[len(label) :].strip()) if s != label else []
    raise AssertionError(f"no row {label!r} in\n{block}")


def test_tables_print_intervals_where_logged_and_plain_values_otherwise():
    new = _row(
        "n",
        0.4,
        metrics={
            "tnud.all.rmse": 0.4541,
            "tnud.all.rmse.ci95_low": 0.4312,
            "tnud.all.rmse.ci95_high": 0.4779,
            "pooled.all.rmse": 0.47,
            "pooled.all.rmse.ci95_low": 0.45,
            "pooled.all.rmse.ci95_high": 0.49,
            "diff.tnud_minus_pooled.all.rmse": -0.016,
            "diff.tnud_minus_pooled.all.rmse.ci95_low": -0.03,
            "diff.tnud_minus_pooled.all.rmse.ci95_high": -0.002,
            "tnud.all.coverage95": 0.93,
            "tnud.all.coverage95.ci95_low": 0.9,
            "tnud.all.coverage95.ci95_high": 0.96,
            "tnud.all.nlpd": 0.61,
            "floor.rmse": 0.05,
            "floor.rmse.ci95_low": 0.04,
            "floor.rmse.ci95_high": 0.06,
        },
    )
    old = _row("o", 0.5, metrics={"tnud.all.rmse": 0.4, "pooled.all.rmse": 0.5})
    rmse = table_rmse([new, old])
    assert _cells(rmse, "Test RMSE", "CD_gate") == ["0.4", "0.5"]
    assert _cells(rmse, "Test RMSE", "TNUD all") == ["0.454 [0.431, 0.478]", "0.400"]
    assert _cells(rmse, "Test RMSE", "no TNUD") == ["0.470 [0.450, 0.490]", "0.500"]
    assert _cells(rmse, "Test RMSE", "noise floor") == ["0.050 [0.040, 0.060]", "-"]
    assert "constant" not in rmse  # no run logged it: no row
    assert "exploratory" in rmse.splitlines()[0]
    diff = table_difference([new, old])
    assert _cells(diff, "Paired difference", "RMSE all") == ["-0.016 [-0.030, -0.002]", "-"]
    cal = table_calibration([new, old])
    assert _cells(cal, "Calibration", "TNUD coverage95") == ["0.930 [0.900, 0.960]", "-"]
    assert _cells(cal, "Calibration", "TNUD NLPD, nats") == ["0.610", "-"]
    assert table_difference([old]) is None and table_calibration([old]) is None


def test_primary_only_for_a_blocked_tnud_pick_in_one_group():
    a, b = _row("a", kind="blocked"), _row("b", kind="blocked")
    sel = Selection(
        "g",
        [a, b],
        [0],
        {0: {a.run_id: 0.1, b.run_id: 0.2}},
        {0: a},
        result={
            "rmse": (0.4, 0.3, 0.5),
            "pooled_rmse": (0.45, 0.35, 0.55),
            "diff": (-0.05, -0.08, -0.01),
            "n": 10,
            "level": 0.95,
            "block_length": 10.0,
        },
    )
    assert primary_selection(sel, 1) and not primary_selection(sel, 2)
    text = selection_text(sel, "Selection", primary=True)
    assert "selection - no TNUD, same rows: -0.050 [-0.080, -0.010] g  [PRIMARY comparison" in text
    a.params["split.kind"] = "random"
    assert not primary_selection(sel, 1)
    assert selection_text(sel, "Selection", primary=False).endswith("[exploratory]")
    n = _row("n", gate=None, tnud=False, kind="blocked")
    a.params["split.kind"] = "blocked"
    assert not primary_selection(Selection("g", [a, n], [0], {}, {0: n}), 1)  # no TNUD picked: not TNUD vs pooled


# ---- whole comparisons on MLflow stores ---------------------------------------------------------------------

GATES = (0.35, 0.4, 0.45, 0.5)
# per gate: (train u, train nu, test u, test nu, tnud u, tnud nu, tnud all, pooled all)
KNOWN = {
    0.35: (60, 40, 15, 10, 0.1100, 0.3100, 0.2100, 0.2500),
    0.4: (70, 30, 18, 7, 0.1200, 0.3200, 0.1800, 0.2500),
    0.45: (80, 20, 20, 5, 0.1300, 0.3300, 0.1700, 0.2500),
    0.5: (90, 10, 22, 3, 0.1400, 0.3400, 0.1900, 0.2500),
}
DETECTION = {0.35: (0.5, 0.9), 0.5: (0.8, 0.6)}
PREDICTIONS = (
    "run,frame_id,side,s,y,non_uniform,truth_artifact,terrain,mean,std_y,std_f,pooled_mean,pooled_std_y\n"
    "r0,1,left,0.1,0.5,False,False,grass,0.52,0.05,0.04,0.55,0.06\n"
    "r0,2,left,0.2,0.7,True,True,gravel,0.66,0.08,0.07,0.60,0.09\n"
    "r0,3,right,0.3,0.4,False,False,grass,0.41,0.05,0.04,0.45,0.06\n"
    "r0,4,right,0.4,0.9,True,True,gravel,0.85,0.10,0.08,0.80,0.11\n"
)


def _child(client, exp_id, parent_id, gate, kernel="RBFKernel", descriptor="SFTA", vals=None, name=None):
    """A child run of an older tcp: one split, no intervals, no validation, no folds digest."""
    tags = {"stage.descriptor": descriptor, "stage.kernel": kernel}
    if parent_id:
        tags["mlflow.parentRunId"] = parent_id
    run = client.create_run(exp_id, tags=tags, run_name=name or f"job{gate}")
    rid = run.info.run_id
    for k, v in {
        "tnud.cd_gate": gate,
        "tnud.enabled": True,
        "descriptor._target_": f"tcp.descriptors.{descriptor}",
        "regressor.kernel._target_": f"gpytorch.kernels.{kernel}",
    }.items():
        client.log_param(rid, k, str(v))
    tu, tnu, eu, enu, ru, rnu, ra, pa = vals or KNOWN[gate]
    metrics = {
        "n.train.uniform": tu,
        "n.train.non_uniform": tnu,
        "n.test.uniform": eu,
        "n.test.non_uniform": enu,
        "tnud.uniform.rmse": ru,
        "tnud.non_uniform.rmse": rnu,
        "tnud.all.rmse": ra,
        "pooled.all.rmse": pa,
        "pooled.uniform.rmse": 0.2,
    }
    for g, (prec, rec) in DETECTION.items():
        metrics[f"detection.cd{g:.2f}.precision"] = prec
        metrics[f"detection.cd{g:.2f}.recall"] = rec
    for k, v in metrics.items():
        client.log_metric(rid, k, float(v))
    client.log_text(rid, PREDICTIONS, "predictions.csv")
    client.set_terminated(rid)
    return rid


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from mlflow.tracking import MlflowClient

    d = tmp_path_factory.mktemp("mlstore")
    uri = f"sqlite:///{d / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri)
    exp = client.create_experiment("sweep", artifact_location=str(d / "artifacts"))
    parent = client.create_run(exp, run_name="parent").info.run_id
    children = {g: _child(client, exp, parent, g) for g in GATES}
    lonely = client.create_run(exp, run_name="lonely").info.run_id
    exp2 = client.create_experiment("kernels", artifact_location=str(d / "artifacts2"))
    _child(client, exp2, None, 0.4, kernel="RBFKernel", vals=(1, 1, 1, 1, 0.1, 0.2, 0.3000, 0.4000), name="a")
    _child(client, exp2, None, 0.4, kernel="MaternKernel", vals=(1, 1, 1, 1, 0.1, 0.2, 0.2500, 0.3500), name="b")
    _child(client, exp2, None, 0.5, kernel="MaternKernel", vals=(1, 1, 1, 1, 0.1, 0.2, 0.2000, 0.3600), name="c")
    # the planted sweeps
    rows = planted_rows()
    planted = {}
    for name, settings, kw in (
        ("planted", "AB", {}),
        ("mixed", "ABC", {"split_kind": "random"}),
        ("digests", "AB", {}),
        ("noval", "AB", {"validation": False}),
    ):
        pid = client.create_run(exp, run_name=name).info.run_id
        ids = {}
        for i, x in enumerate(settings):
            extra = {"digest": f"digest-{i}"} if name == "digests" else {}
            ids[x] = log_planted(client, exp, pid, x, rows, **kw, **extra)
        planted[name] = (pid, ids)
    return {
        "uri": uri,
        "client": client,
        "parent": parent,
        "children": children,
        "lonely": lonely,
        "dir": d,
        "rows": rows,
        "planted": planted,
    }


def _row_tokens(text, title, label):
    """The whitespace-separated numbers of one labelled row of the table whose title starts with ``title``."""
    block = text[text.index(title) :].split("\n\n", 1)[0]
    for line in block.splitlines():
        if line.strip().startswith(label + " ") or line.strip() == label:
            return line.strip()[len(label) :].split()
    raise AssertionError(f"no row {label!r} in\n{block}")


@pytest.fixture(scope="module")
def sweep(store, tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp")
    rc = cmp.main([store["parent"], "--tracking-uri", store["uri"], "--out", str(out)])
    assert rc == 0
    return out


def _compare(store, name, tmp_path):
    pid, ids = store["planted"][name]
    text, out = cmp.compare(pid, store["uri"], tmp_path / name, log_to_parent=False)
    return text, out, ids


@slow
def test_planted_validation_picks_a_although_test_favours_b(store, tmp_path):
    rows = store["rows"]
    assert rmse_of(rows, "B") < rmse_of(rows, "A")  # the planted premise: B is better on the test rows
    text, out, ids = _compare(store, "planted", tmp_path)
    assert _cells(text, "Test RMSE", "TNUD all") == [
        fmt_interval(*_logged(store, ids["A"])),
        fmt_interval(*_logged(store, ids["B"])),
    ]
    sel = text[text.index("Selection on validation") :]
    for j in range(K):
        assert _cells(sel, "Selection on validation", str(j))[-1] == "0.4", j  # A (gate 0.4) in every outer fold
    assert f"picked in most outer folds: 0.4 (job-A, {ids['A']}; 3 of 3)" in text
    assert f"outer-fold RMSE of the selection: {rmse_of(rows, 'A'):.3f} [" in text
    assert f"outer-fold RMSE of the selection: {rmse_of(rows, 'B'):.3f} [" not in text
    pooled = float(np.sqrt(np.mean((rows["y"] - rows["pooled"]) ** 2)))
    assert f"no TNUD (pooled GP), same rows: {pooled:.3f} [" in text
    assert re.search(
        rf"selection - no TNUD, same rows: {rmse_of(rows, 'A') - pooled:.3f} \[.*\] g  \[PRIMARY comparison", text
    )
    assert f"picked run (Fig. 4.5/4.6): job-A ({ids['A']})" in text
    assert (out / "prediction_vs_truth_picked.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "texture_pca_Sfta.png").read_text() == "\x89PNG texture of A"  # the picked run's, not B's


def _logged(store, rid):
    m = store["client"].get_run(rid).data.metrics
    return m["tnud.all.rmse"], m["tnud.all.rmse.ci95_low"], m["tnud.all.rmse.ci95_high"]


@slow
def test_planted_mixed_picks_report_each_folds_own_pick(store, tmp_path):
    rows = store["rows"]
    text, out, ids = _compare(store, "mixed", tmp_path)
    assert [_cells(text, "Selection on validation", str(j))[-1] for j in range(K)] == ["0.4", "0.4", "0.5"]
    y = rows["y"]
    sq = np.where(rows["fold"] == 2, (y - rows["mean_C"]) ** 2, (y - rows["mean_A"]) ** 2)
    assert f"outer-fold RMSE of the selection: {np.sqrt(sq.mean()):.3f} [" in text
    assert text.rstrip().count("[exploratory]") == 1 and "PRIMARY comparison (" not in text  # split=random


@slow
def test_mixed_fold_digests_are_refused_by_name(store, tmp_path):
    text, out, ids = _compare(store, "digests", tmp_path)
    assert "no pick: the runs do not share their outer folds (tag split.folds_digest)" in text
    assert f"digest-0: job-A ({ids['A']}); digest-1: job-B ({ids['B']})" in text
    assert "outer-fold RMSE of the selection" not in text
    assert not (out / "prediction_vs_truth_picked.png").exists() and not list(out.glob("texture_pca_*"))
    assert _cells(text, "Test RMSE", "TNUD all")[0].startswith(
        f"{rmse_of(store['rows'], 'A'):.3f} ["
    )  # the tables stay


@slow
def test_no_pick_without_validation_metrics(store, tmp_path):
    text, out, ids = _compare(store, "noval", tmp_path)
    assert "no pick: 2 of 2 runs logged no validation metrics (fold.val.tnud.all.rmse)" in text
    assert "never picks on test rows" in text and "split.validation_folds=3" in text
    assert "picked in most" not in text and "no picked run: Fig. 4.5/4.6" in text
    assert not (out / "prediction_vs_truth_picked.png").exists()


@slow
def test_parent_tables(store, sweep):
    # changed with the honest selection: values print as 0.110 (3 decimals, as with intervals), and these runs of
    # an older tcp (no validation metrics) get no pick instead of a "best run" picked on test RMSE
    text = (sweep / "compare.txt").read_text()
    assert _row_tokens(text, "Samples per TNUD class", "CD_gate") == ["0.35", "0.4", "0.45", "0.5"]
    assert _row_tokens(text, "Samples per TNUD class", "training uniform") == ["60", "70", "80", "90"]
    assert _row_tokens(text, "Samples per TNUD class", "training non-uniform") == ["40", "30", "20", "10"]
    assert _row_tokens(text, "Samples per TNUD class", "prediction uniform") == ["15", "18", "20", "22"]
    assert _row_tokens(text, "Samples per TNUD class", "prediction non-uniform") == ["10", "7", "5", "3"]
    assert _row_tokens(text, "Test RMSE", "TNUD uniform") == ["0.110", "0.120", "0.130", "0.140"]
    assert _row_tokens(text, "Test RMSE", "TNUD non-uniform") == ["0.310", "0.320", "0.330", "0.340"]
    assert _row_tokens(text, "Test RMSE", "TNUD all") == ["0.210", "0.180", "0.170", "0.190"]
    assert _row_tokens(text, "Test RMSE", "no TNUD") == ["0.250"] * 4
    assert _row_tokens(text, "TNUD against", "0.35") == ["0.500", "0.900"]
    assert _row_tokens(text, "TNUD against", "0.5") == ["0.800", "0.600"]
    assert "descriptor x kernel" not in text  # all runs share descriptor and kernel
    assert "best run" not in text and "no pick: 4 of 4 runs logged no validation metrics" in text
    assert "Paired difference" not in text and "Calibration" not in text  # these runs logged neither


@slow
def test_printed_and_files(store, sweep, capsys, tmp_path):
    # changed: no Fig. 4.5/4.6 without a pick on validation (it was drawn for the run with the lowest test RMSE)
    rc = cmp.main([store["parent"], "--tracking-uri", store["uri"], "--out", str(tmp_path), "--no-log"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert (tmp_path / "compare.txt").read_text().strip() in printed
    for f in ("compare.txt", "runs.csv", "rmse_vs_cd_gate.png"):
        assert (sweep / f).stat().st_size > 0, f
    assert not (sweep / "prediction_vs_truth_picked.png").exists()
    assert (sweep / "rmse_vs_cd_gate.png").read_bytes()[:4] == b"\x89PNG"
    runs_csv = (sweep / "runs.csv").read_text().splitlines()
    assert len(runs_csv) == 1 + len(GATES)
    logged = {a.path for a in store["client"].list_artifacts(store["parent"], "compare")}
    assert {"compare/compare.txt", "compare/rmse_vs_cd_gate.png", "compare/runs.csv"} <= logged


@slow
def test_experiment_descriptor_kernel_table(store, tmp_path, capsys):
    # changed: the table has a row per descriptor x kernel; a group of one run reports that run, a group of two
    # older runs (no validation) gets no pick where it showed the lower test RMSE
    rc = cmp.main(["kernels", "--tracking-uri", store["uri"], "--out", str(tmp_path)])
    assert rc == 0
    text = capsys.readouterr().out
    title = "RMSE, g, by descriptor x kernel"
    block = text[text.index(title) :].split("\n\n", 1)[0].splitlines()
    cells = {line.split()[1]: re.split(r"\s{2,}", line.strip())[1:] for line in block[2:]}
    assert cells == {
        "MaternKernel": ["MaternKernel", "no pick", "-", "-", "-"],
        "RBFKernel": ["RBFKernel", "0.300", "0.4 (one run)", "0.400", "-"],
    }
    assert "Test RMSE, g (thesis Table 4.3) -- SFTA / MaternKernel" in text
    assert "Selection on validation, SFTA / RBFKernel\n  one run (0.4, a): nothing to select" in text
    assert "Selection on validation across all runs\n  no pick: 3 of 3 runs" in text
    assert not (tmp_path / "prediction_vs_truth_picked.png").exists()


@slow
def test_default_out_folder(store, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    text, out = cmp.compare("kernels", store["uri"])
    assert out == tmp_path.joinpath("outputs", "compare", "kernels").relative_to(tmp_path)
    assert (tmp_path / out / "compare.txt").exists()


@slow
def test_errors(store, capsys):
    assert cmp.main(["nosuch", "--tracking-uri", store["uri"]]) == 1
    err = capsys.readouterr().err
    assert "tcp compare: error:" in err and "'nosuch'" in err
    assert re.search(r"experiments: .*kernels.*sweep", err)
    assert cmp.main(["0" * 32, "--tracking-uri", store["uri"]]) == 1
    assert "neither a run id nor an experiment name" in capsys.readouterr().err
    with pytest.raises(CompareError, match="no child runs"):
        cmp.compare(store["lonely"], store["uri"])
    with pytest.raises(CompareError, match="no tracking store"):
        cmp.compare("sweep", f"sqlite:///{store['dir'] / 'missing.db'}")
