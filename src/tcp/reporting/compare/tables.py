"""The comparison as text: thesis Tables 4.1 and 4.3 across CD gates, the paired differences, calibration, each
selection's per-fold picks and outer-fold result, descriptor x kernel, TNUD detection; which cell is the
primary comparison (:func:`primary_selection`) and the runs' split in words (:func:`runs_split_text`)."""

from __future__ import annotations

import math
import re

from tcp.core import contracts
from tcp.reporting import report
from tcp.reporting.compare.runs import CompareError, RunRow, _level, groups
from tcp.reporting.compare.selection import HOW_TO_PICK, NoPick, Selection, build_selections, picked_run

_DETECTION = re.compile(r"^detection\.cd(?P<gate>[0-9.]+)\.(?P<what>precision|recall)$")


def _fmt(v, nd=4) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{nd}f}"


def fmt_interval(point, lo=None, hi=None, nd=3) -> str:
    """``0.454 [0.431, 0.478]``; the plain value without a finite interval; ``-`` without a finite value."""
    if point is None or not math.isfinite(point):
        return "-"
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{point:.{nd}f}"
    return f"{point:.{nd}f} [{lo:.{nd}f}, {hi:.{nd}f}]"


def _gate(g) -> str:
    return "-" if g is None else f"{g:g}"


def setting_label(r: RunRow, with_group: bool = False) -> str:
    """A run's setting in a column header: its CD gate (``none`` for tnud=none), with descriptor/kernel."""
    gate = _gate(r.cd_gate) if r.tnud_enabled else "none"
    return f"{r.descriptor or '?'}/{r.kernel or '?'}@{gate}" if with_group else gate


def _grid(
    title: str, cols: list[str], body: list[tuple[str, list[str]]], first=16, width=10, corner="CD_gate"
) -> list[str]:
    """A text table; the columns are as wide as their widest cell (at least ``width``)."""
    widths = [max([width, len(c) + 2] + [len(cells[i]) + 2 for _, cells in body]) for i, c in enumerate(cols)]
    lines = [title, "  " + f"{corner:<{first}s}" + "".join(f"{c:>{w}s}" for c, w in zip(cols, widths))]
    for name, cells in body:
        lines.append("  " + f"{name:<{first}s}" + "".join(f"{c:>{w}s}" for c, w in zip(cells, widths)))
    return lines


def _cells(rows: list[RunRow], key: str, level: float) -> list[str]:
    return [report.with_interval(r.metrics, key, level) for r in rows]


def table_counts(rows: list[RunRow], suffix="") -> str:
    """Thesis Table 4.1 across CD gates: samples per TNUD class, gates as columns."""
    cols = [setting_label(r) for r in rows]
    body = []
    for split, name in (("train", "training"), ("test", "prediction")):
        for cls, cname in (("uniform", "uniform"), ("non_uniform", "non-uniform")):
            body.append((f"{name} {cname}", [_fmt(r.m(f"n.{split}.{cls}"), 0) for r in rows]))
    return "\n".join(_grid(f"Samples per TNUD class (thesis Table 4.1){suffix}", cols, body, first=24))


RMSE_ROWS = (
    ("TNUD uniform", "tnud.uniform.rmse"),
    ("TNUD non-uniform", "tnud.non_uniform.rmse"),
    ("TNUD all", "tnud.all.rmse"),
    ("no TNUD", "pooled.all.rmse"),
)
BASELINE_ROWS = (
    ("constant", "constant.all.rmse"),
    ("per-class const.", "class_constant.all.rmse"),
    ("persistence", "persistence.all.rmse"),
    ("truth reference", "reference.all.rmse"),
    ("noise floor", "floor.rmse"),
)


def table_rmse(rows: list[RunRow], suffix="") -> str:
    """Thesis Table 4.3 across CD gates: test RMSE (g) with TNUD per class and without TNUD, then the baselines
    (all samples) the runs logged; every cell with its interval where the run logged one."""
    level = _level(rows)
    pct = f"{100 * level:g}%"
    body = [(name, _cells(rows, key, level)) for name, key in RMSE_ROWS]
    for name, key in BASELINE_ROWS:
        cells = _cells(rows, key, level)
        if any(c != "-" for c in cells):
            body.append((name, cells))
    title = (
        f"Test RMSE, g (thesis Table 4.3){suffix}; out-of-fold where split.folds > 1; mean [{pct} interval] "
        "-- exploratory"
    )
    return "\n".join(_grid(title, [setting_label(r) for r in rows], body, first=24))


def table_difference(rows: list[RunRow], suffix="") -> str | None:
    """The paired difference TNUD - no TNUD per gate (from the same predictions); None when no run logged it."""
    level = _level(rows)
    body = [
        (name, _cells(rows, key, level))
        for name, key in (
            ("RMSE uniform", "diff.tnud_minus_pooled.uniform.rmse"),
            ("RMSE non-uniform", "diff.tnud_minus_pooled.non_uniform.rmse"),
            ("RMSE all", "diff.tnud_minus_pooled.all.rmse"),
            ("NLPD all, nats", "diff.tnud_minus_pooled.all.nlpd"),
        )
    ]
    if all(c == "-" for _, cells in body for c in cells):
        return None
    title = f"Paired difference, TNUD - no TNUD, per CD_gate (negative: TNUD better){suffix} -- exploratory"
    return "\n".join(_grid(title, [setting_label(r) for r in rows], body, first=24))


def table_calibration(rows: list[RunRow], suffix="") -> str | None:
    """Calibration per gate, all samples: the 95 % interval's coverage and the NLPD (nats) of both GPs, with
    intervals; None when no run logged them."""
    level = _level(rows)
    body = [
        (name, _cells(rows, key, level))
        for name, key in (
            ("TNUD coverage95", "tnud.all.coverage95"),
            ("TNUD NLPD, nats", "tnud.all.nlpd"),
            ("no TNUD coverage95", "pooled.all.coverage95"),
            ("no TNUD NLPD, nats", "pooled.all.nlpd"),
        )
    ]
    if all(c == "-" for _, cells in body for c in cells):
        return None
    title = f"Calibration, all samples (coverage of the 95% predictive interval; NLPD){suffix} -- exploratory"
    return "\n".join(_grid(title, [setting_label(r) for r in rows], body, first=24))


def primary_selection(selection: Selection, n_groups: int) -> bool:
    """Whether a selection's difference is the primary comparison (:func:`tcp.core.contracts.is_primary`): every
    pick has TNUD on and every candidate was trained with ``split=blocked``, in one (descriptor, kernel) group."""
    return (
        n_groups == 1
        and bool(selection.picks)
        and all(
            contracts.is_primary(c.split_kind, p.tnud_enabled)
            for c in selection.candidates
            for p in selection.picks.values()
        )
    )


def selection_text(sel: Selection | NoPick, title: str, with_group: bool = False, primary: bool = False) -> str:
    """The per-fold picks (validation objective of every candidate, ``*`` the pick) and the outer-fold result."""
    if isinstance(sel, NoPick):
        return f"{title}\n  no pick: {sel}"
    if sel.lone:
        r = sel.candidates[0]
        return f"{title}\n  one run ({setting_label(r, with_group)}, {r.name}): nothing to select; its result is the table's"
    key = sel.candidates[0].validation_key
    keys = {r.validation_key for r in sel.candidates}
    cols = [setting_label(r, with_group) for r in sel.candidates]
    body = []
    for j in sel.steps:
        cells = [(_fmt(sel.val[j][r.run_id]) + ("*" if sel.picks[j] is r else " ")) for r in sel.candidates]
        body.append((str(j), cells + [setting_label(sel.picks[j], with_group)]))
    lines = _grid(
        f"{title}\n  lowest {key if len(keys) == 1 else 'fold.val.<objective>'} per outer fold, on inner folds of "
        "its training rows (never its test rows); * the pick",
        cols + ["picked"],
        body,
        first=12,
        corner="outer fold",
    )
    best = sel.most_picked()
    n = sel.pick_counts()[best.run_id]
    lines.append(
        f"  picked in most outer folds: {setting_label(best, with_group)} ({best.name}, {best.run_id}; "
        f"{n} of {len(sel.steps)})"
    )
    res = sel.result
    if isinstance(res, CompareError):
        lines.append(f"  no outer-fold result: {res}")
    elif res is not None:
        pct = f"{100 * res['level']:g}%"
        lines.append(
            f"  outer-fold RMSE of the selection: {fmt_interval(*res['rmse'])} g ({res['n']} rows, each outer "
            f"fold's from the run picked for it; {pct} interval: bootstrap of {res['block_length']:g} m distance "
            "blocks, stratified by run)"
        )
        lines.append(f"  no TNUD (pooled GP), same rows: {fmt_interval(*res['pooled_rmse'])} g")
        label = (
            "PRIMARY comparison (TNUD-gated at the CD_gate picked on validation - no TNUD, all samples, RMSE, "
            "split=blocked)"
            if primary
            else "exploratory"
        )
        lines.append(f"  selection - no TNUD, same rows: {fmt_interval(*res['diff'])} g  [{label}]")
    return "\n".join(lines)


def table_descriptor_kernel(rows: list[RunRow], selections: dict | None = None) -> str | None:
    """Per descriptor x kernel: the outer-fold RMSE of the setting picked on validation, its picks, no TNUD on
    the same rows and the paired difference; None when all runs share descriptor and kernel."""
    g = groups(rows)
    if len(g) < 2:
        return None
    selections = selections or {}
    head = (
        "descriptor",
        "kernel",
        "picked on validation",
        "picks per outer fold",
        "no TNUD, same rows",
        "picked - no TNUD",
    )
    body = []
    for d, k in g:
        sel = selections.get((d, k))
        res = getattr(sel, "result", None)
        if isinstance(sel, Selection) and isinstance(res, dict):
            picks = ",".join(setting_label(sel.picks[j]) for j in sel.steps)
            body.append(
                (
                    d or "?",
                    k or "?",
                    fmt_interval(*res["rmse"]),
                    picks,
                    fmt_interval(*res["pooled_rmse"]),
                    fmt_interval(*res["diff"]),
                )
            )
        elif isinstance(sel, Selection) and sel.lone:
            r = sel.candidates[0]
            level = r.interval_args()["level"]
            body.append(
                (
                    d or "?",
                    k or "?",
                    report.with_interval(r.metrics, r.objective, level),
                    f"{setting_label(r)} (one run)",
                    report.with_interval(r.metrics, "pooled.all.rmse", level),
                    report.with_interval(r.metrics, "diff.tnud_minus_pooled.all.rmse", level)
                    if r.tnud_enabled
                    else "-",
                )
            )
        else:
            body.append((d or "?", k or "?", "no pick", "-", "-", "-"))
    widths = [max(len(h), *(len(b[i]) for b in body)) + 2 for i, h in enumerate(head)]
    lines = [
        "RMSE, g, by descriptor x kernel, all samples: the setting picked on validation (outer folds) -- exploratory",
        "  " + "".join(f"{h:<{w}s}" for h, w in zip(head, widths)),
    ]
    lines += ["  " + "".join(f"{c:<{w}s}" for c, w in zip(b, widths)) for b in body]
    return "\n".join(lines)


def detection_rows(rows: list[RunRow]) -> list[dict]:
    """TNUD precision/recall per CD gate from the runs' ``detection.cd<g>.*`` metrics (first run wins)."""
    found: dict[float, dict] = {}
    for r in rows:
        per: dict[float, dict] = {}
        for key, v in r.metrics.items():
            m = _DETECTION.match(key)
            if m:
                per.setdefault(round(float(m["gate"]), 6), {})[m["what"]] = float(v)
        for g, d in per.items():
            found.setdefault(g, d)
    return [
        {
            "cd_gate": g,
            "precision": found[g].get("precision", float("nan")),
            "recall": found[g].get("recall", float("nan")),
        }
        for g in sorted(found)
    ]


def table_detection(det: list[dict]) -> str | None:
    if not det:
        return None
    lines = [
        "TNUD against the simulator's ground truth, per CD_gate",
        f"  {'CD_gate':>8s}{'precision':>11s}{'recall':>9s}",
    ]
    for d in det:
        lines.append(f"  {d['cd_gate']:>8g}{_fmt(d['precision'], 3):>11s}{_fmt(d['recall'], 3):>9s}")
    return "\n".join(lines)


def runs_split_text(rows: list[RunRow]) -> str:
    """The runs' split in words (:func:`tcp.core.contracts.split_text` of each run's logged ``split.*`` params,
    with its ``validation_folds``), each distinct one once."""
    seen = []
    for r in rows:
        if "split.kind" not in r.params:
            text = "not logged (runs of an older tcp)"
        else:
            split = {k.removeprefix("split."): _param_value(v) for k, v in r.params.items() if k.startswith("split.")}
            n = r.metrics.get("split.folds_total")
            if n is None:  # a run that did not log its folds: as many as it asked for
                folds = split.get("folds", 1)
                n = (folds if isinstance(folds, int) else 2) * int(split.get("repeats", 1))
            text = f"{contracts.split_text(split, int(n))}, validation_folds={split.get('validation_folds', 0)}"
        if text not in seen:
            seen.append(text)
    return "; ".join(seen) if len(seen) == 1 else "differs between runs: " + " | ".join(seen)


def _param_value(text):
    """A logged param's value as the config had it: an int, a float, None, or the text."""
    for cast in (int, float):
        try:
            return cast(text)
        except (TypeError, ValueError):
            pass
    return None if text in ("None", "null") else text


def comparison_text(rows: list[RunRow], header: str = "", selections: dict | None = None) -> str:
    """All the comparison tables as one text (``selections``: :func:`build_selections`, with results)."""
    selections = selections if selections is not None else build_selections(rows, {})
    parts = [header] if header else []
    parts.append(
        f"split (as the runs logged it): {runs_split_text(rows)}\n"
        "Every cell is exploratory except a selection's PRIMARY line: TNUD-gated at the CD_gate picked on "
        "validation against no TNUD, all samples, RMSE, split=blocked."
    )
    g = groups(rows)
    for (d, k), rs in g.items():
        suffix = f" -- {d or '?'} / {k or '?'}" if len(g) > 1 else ""
        parts.append(table_counts(rs, suffix))
        parts.append(table_rmse(rs, suffix))
        for extra in (table_difference(rs, suffix), table_calibration(rs, suffix)):
            if extra:
                parts.append(extra)
        sel = selections[(d, k)]
        parts.append(
            selection_text(
                sel,
                f"Selection on validation{suffix or ''}".replace(" -- ", ", "),
                primary=isinstance(sel, Selection) and primary_selection(sel, len(g)),
            )
        )
    if len(g) > 1:
        by_group = table_descriptor_kernel(rows, selections)
        if by_group is not None:  # never, with two groups or more
            parts.append(by_group)
        parts.append(selection_text(selections["all"], "Selection on validation across all runs", with_group=True))
    det = table_detection(detection_rows(rows))
    if det:
        parts.append(det)
    picked = picked_run(selections["all"])
    if picked is not None:
        parts.append(
            f"picked run (Fig. 4.5/4.6): {picked.name} ({picked.run_id}), descriptor {picked.descriptor or '?'}, "
            f"kernel {picked.kernel or '?'}, CD_gate {setting_label(picked)}"
        )
    else:
        parts.append("no picked run: Fig. 4.5/4.6 and the texture PCA need a pick on validation; " + HOW_TO_PICK)
    return "\n\n".join(parts)
