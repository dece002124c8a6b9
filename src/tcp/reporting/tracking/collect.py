"""``tcp sweep status|collect|cancel SWEEP_DIR``: a sweep of tcp's submitit launchers after its submitter has gone.

The sweep is found by its manifest (``<sweep dir>/tcp_sweep.json``, :mod:`tcp.reporting.sweepjobs`); its jobs'
states come from their scheduler, its runs from the tracking store, which the user names (``--tracking-uri``,
default ``sqlite:///<cwd>/outputs/mlflow.db`` as for ``tcp compare``) and which must be the one the manifest
records: the manifest says which store the sweep used, never where this command writes.

* ``status`` prints every job's scheduler state beside its run's MLflow status; it changes nothing.
* ``collect`` mends the runs of the jobs that have ended (:func:`tcp.reporting.tracking.sweep.reconcile_sweep`:
  RUNNING or grace-period FINISHED runs of killed jobs end FAILED with their state and exit code) and, once
  every job has ended, ends the parent (FINISHED when all ended well). A second ``collect`` changes nothing.
* ``cancel`` cancels the jobs that have not ended, waits for them, and collects, the runs it cancelled KILLED.

Exit status: 0 when every job has ended well, 1 when one did not (or cannot be read), 3 when some have not
ended yet.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tcp.core.uri import resolve_uri
from tcp.reporting.sweepjobs import (
    MANIFEST,
    SweepError,
    SweepManifest,
    cancel_jobs,
    counts_line,
    failure_summary,
    job_states,
    read_manifest,
    rows_of,
    status_table,
    wait_until_ended,
)
from tcp.reporting.tracking.store import _client
from tcp.reporting.tracking.sweep import reconcile_sweep, run_statuses

CANCEL_WAIT_S = 60.0
NOT_ENDED = 3


def find_manifest(path) -> SweepManifest:
    """The manifest of the sweep in ``path``: the sweep directory, its ``.submitit`` folder, or the manifest."""
    path = Path(path)
    if path.name == MANIFEST:
        path = path.parent
    elif path.name == ".submitit" or not (path / MANIFEST).exists() and (path.parent / MANIFEST).exists():
        path = path.parent
    return read_manifest(path)


def checked_uri(manifest: SweepManifest, tracking_uri: str | None) -> str | None:
    """The store to read and mend: the one the user names (default: the CWD's), refused unless it is the
    sweep's own. None when the sweep logged nothing."""
    if manifest.tracking_uri is None or manifest.parent_run_id is None:
        return None
    uri = tracking_uri or resolve_uri(None)
    if uri != manifest.tracking_uri:
        raise SweepError(
            f"sweep {manifest.sweep_dir} logged to {manifest.tracking_uri}, not {uri}: run this from the folder "
            f"the sweep was launched from, or pass --tracking-uri {manifest.tracking_uri}"
        )
    return uri


def _statuses(manifest: SweepManifest, uri: str | None) -> dict[int, str]:
    return run_statuses(uri, manifest.parent_run_id) if uri and manifest.parent_run_id else {}


def _parent_status(manifest: SweepManifest, uri: str | None) -> str:
    if not uri or not manifest.parent_run_id:
        return "no tracking"
    return f"parent run {manifest.parent_run_id} {_client(uri).get_run(manifest.parent_run_id).info.status}"


def _exit_status(states, rows) -> int:
    """3 while a job has not ended, 1 when one did not end well (or its run failed), else 0."""
    if not all(s.ended for s in states.values()):
        return NOT_ENDED
    return 1 if any(r.failed for r in rows) else 0


def status(manifest: SweepManifest, uri: str | None) -> tuple[str, int]:
    """The table of the sweep's jobs, and the exit status."""
    states = job_states(manifest)
    statuses = _statuses(manifest, uri)
    rows = rows_of(manifest, states, statuses)
    text = f"sweep {manifest.sweep_dir}: {counts_line(rows)} ({_parent_status(manifest, uri)})\n{status_table(rows)}"
    code = _exit_status(states, rows)
    return text, code


def collect(manifest: SweepManifest, uri: str | None, cancelled_by_operator: bool = False, states=None):
    """Mend the runs of the ended jobs and close the parent once all have ended; the report and exit status."""
    states = states if states is not None else job_states(manifest)
    lines = []
    if uri is not None and manifest.parent_run_id is not None:
        out = reconcile_sweep(
            uri,
            manifest.parent_run_id,
            [(j.num, j.job_id, states[j.job_id]) for j in manifest.jobs],
            cancelled_by_operator=cancelled_by_operator,
            close_parent=True,
        )
        mended = len(out["failed_children"])
        parent = f"; parent run {out['parent'][0]}" if out["parent"] else ""
        lines.append(
            f"mended {mended} run{'s' if mended != 1 else ''}{parent}" if mended or parent else "nothing to mend"
        )
    rows = rows_of(manifest, states, _statuses(manifest, uri))
    code = _exit_status(states, rows)
    if code == NOT_ENDED:
        live = sum(not s.ended for s in states.values())
        lines.append(f"{live} job{'s have' if live != 1 else ' has'} not ended: collect again once they have")
    lines.append(
        failure_summary(manifest.sweep_dir, rows)
        if code == 1
        else f"sweep {manifest.sweep_dir}: {counts_line(rows)} ({_parent_status(manifest, uri)})"
    )
    return "\n".join(lines), code


def cancel(manifest: SweepManifest, uri: str | None, wait_s: float = CANCEL_WAIT_S):
    """Cancel the jobs that have not ended, wait for them to end, collect."""
    asked = cancel_jobs(manifest)
    states = wait_until_ended(manifest, wait_s) if asked else None
    text, code = collect(manifest, uri, cancelled_by_operator=bool(asked), states=states)
    return f"cancelled {len(asked)} job{'s' if len(asked) != 1 else ''}\n{text}", code


def main(argv) -> int:
    p = argparse.ArgumentParser(prog="tcp sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("action", choices=("status", "collect", "cancel"))
    p.add_argument("sweep_dir", help="the sweep's folder (outputs/multirun/<date>/<time>) or its .submitit folder")
    p.add_argument(
        "--tracking-uri",
        default=None,
        help="the sweep's MLflow tracking URI (default sqlite:///<cwd>/outputs/mlflow.db)",
    )
    args = p.parse_args(argv)
    manifest = find_manifest(args.sweep_dir)
    uri = checked_uri(manifest, args.tracking_uri)
    action = {"status": status, "collect": collect, "cancel": cancel}[args.action]
    text, code = action(manifest, uri)
    print(text, file=sys.stdout if code == 0 else sys.stderr)
    return code
