"""A sweep's jobs as its scheduler sees them: the manifest a launcher writes beside the sweep, the jobs' states
(``sacct`` for SLURM, the process table for submitit's local executor), their logs, and the one-screen summary.

No MLflow here: :mod:`tcp.reporting.tracking.sweep` mends the runs from these states, the launchers
(``hydra_plugins.tcp_launcher``) and ``tcp sweep`` (:mod:`tcp.cli.sweep`) read and print them.

The manifest (``<sweep dir>/tcp_sweep.json``) is data: which executor ran the sweep, the submitit folder, each
job's Hydra number, scheduler id and overrides, the tracking URI and parent run the sweep logged to. It lets a
later ``tcp sweep status|collect|cancel`` find the sweep after its submitter has gone; nothing in it is unpickled,
imported or used as a place to write without the user naming that place.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from tcp.core.errors import InputError, TcpError
from tcp.core.io import write_text_atomic

MANIFEST = "tcp_sweep.json"
"""The sweep's manifest, in the sweep directory."""
MANIFEST_VERSION = 1

ENDED_WELL = ("COMPLETED", "FINISHED")
"""Final states of a job that ran to its end: SLURM's, and submitit's local executor's."""
ENDED = frozenset(
    ENDED_WELL
    + ("FAILED", "CANCELLED", "TIMEOUT", "OUT_OF_MEMORY", "NODE_FAIL", "PREEMPTED", "BOOT_FAIL", "DEADLINE")
    + ("REVOKED", "INTERRUPTED")
)
"""States after which a job never runs again (a requeued job is PENDING or REQUEUED, not PREEMPTED, in sacct)."""

LOG_TAIL_LINES = 5


class SweepError(TcpError):
    """A sweep that failed, was interrupted, or cannot be read back: the message is the one-screen summary."""


# -- the manifest ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepJob:
    """One job of a sweep: its Hydra job number, its scheduler id (``<array>_<task>`` on SLURM, the pid locally)
    and the overrides it ran with."""

    num: int
    job_id: str
    overrides: tuple[str, ...] = ()


@dataclass(frozen=True)
class SweepManifest:
    """What a later ``tcp sweep`` needs to find a sweep's jobs and runs (module docstring)."""

    executor: str
    sweep_dir: str
    submitit_folder: str
    jobs: tuple[SweepJob, ...]
    tracking_uri: str | None = None
    parent_run_id: str | None = None
    submitter_pid: int = 0
    submitter_host: str = ""
    submitted_at: float = 0.0
    timeout_min: int | None = None
    signal_delay_s: int | None = None
    version: int = MANIFEST_VERSION

    def job_folder(self, job_id: str) -> Path:
        """The folder of one job's submitit files (``submitit_folder`` with its ``%j`` filled in)."""
        return Path(self.submitit_folder.replace("%j", job_id))

    def log_path(self, job_id: str, stream: str = "err") -> Path:
        """One job's log (``err`` or ``out``) as submitit names it (task 0: tcp's jobs are one task each)."""
        return self.job_folder(job_id) / f"{job_id}_0_log.{stream}"

    def result_path(self, job_id: str) -> Path:
        """The result file submitit's job writes when it returns or raises (never when it is killed)."""
        return self.job_folder(job_id) / f"{job_id}_0_result.pkl"


_FIELDS = {
    "executor": str,
    "sweep_dir": str,
    "submitit_folder": str,
    "jobs": list,
}


def write_manifest(manifest: SweepManifest) -> Path:
    """Write ``<sweep dir>/tcp_sweep.json`` atomically; return its path."""
    path = Path(manifest.sweep_dir) / MANIFEST
    data = asdict(manifest)
    data["jobs"] = [{**j, "overrides": list(j["overrides"])} for j in data["jobs"]]
    write_text_atomic(path, json.dumps(data, indent=1) + "\n")
    return path


def read_manifest(sweep_dir) -> SweepManifest:
    """The manifest of the sweep in ``sweep_dir``, every field checked: an :class:`InputError` names the file and
    the field that is missing or of the wrong type."""
    path = Path(sweep_dir) / MANIFEST
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(
            path,
            "no such file: not a sweep of tcp's submitit launchers (hydra/launcher=submitit_slurm or "
            "submitit_local), or it was submitted by a tcp older than this command",
        ) from None
    except (OSError, ValueError) as e:
        raise InputError(path, f"cannot be read as JSON: {e}") from None
    if not isinstance(data, dict):
        raise InputError(path, f"expected a JSON object, got {type(data).__name__}")
    for name, kind in _FIELDS.items():
        if not isinstance(data.get(name), kind):
            raise InputError(path, f"field '{name}': expected a {kind.__name__}, got {data.get(name)!r:.80}")
    if data["executor"] not in ("slurm", "local"):
        raise InputError(path, f"field 'executor': expected slurm or local, got {data['executor']!r:.80}")
    for name in ("tracking_uri", "parent_run_id"):
        if data.get(name) is not None and not isinstance(data.get(name), str):
            raise InputError(path, f"field '{name}': expected a string or null, got {data.get(name)!r:.80}")
    if data.get("version") != MANIFEST_VERSION:
        raise InputError(path, f"field 'version': expected {MANIFEST_VERSION}, got {data.get('version')!r}")
    jobs = []
    for k, job in enumerate(data["jobs"]):
        if not (isinstance(job, dict) and isinstance(job.get("num"), int) and isinstance(job.get("job_id"), str)):
            raise InputError(path, f"field 'jobs[{k}]': expected {{num: int, job_id: str, overrides: [str]}}")
        if not re.fullmatch(r"[0-9]+(_[0-9]+)?", job["job_id"]):
            raise InputError(path, f"field 'jobs[{k}].job_id': expected a scheduler job id, got {job['job_id']!r}")
        jobs.append(SweepJob(job["num"], job["job_id"], tuple(str(o) for o in job.get("overrides", ()))))
    known = {f for f in SweepManifest.__dataclass_fields__}
    rest = {k: v for k, v in data.items() if k in known and k not in ("jobs",)}
    return SweepManifest(**{**rest, "jobs": tuple(jobs)})


# -- the jobs' states --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class JobState:
    """A job's state as its scheduler reports it, with the exit code and the signal that ended it when known."""

    job_id: str
    state: str
    exit_code: int | None = None
    signal: int | None = None

    @property
    def ended(self) -> bool:
        return self.state in ENDED

    @property
    def ended_well(self) -> bool:
        return self.state in ENDED_WELL

    def how(self) -> str:
        """``TIMEOUT``, ``FAILED exit 1``, ``CANCELLED signal 9 (SIGKILL)``."""
        words = [self.state]
        if self.exit_code:
            words.append(f"exit {self.exit_code}")
        if self.signal:
            try:
                name = signal.Signals(self.signal).name
            except ValueError:
                name = "?"
            words.append(f"signal {self.signal} ({name})")
        return " ".join(words)


def state_name(state: str) -> str:
    """A scheduler's job state reduced to its name: ``"CANCELLED by 0"`` -> ``"CANCELLED"``."""
    words = str(state).split()
    return words[0].upper().rstrip("+") if words else "UNKNOWN"


def _expand_array(job_id: str) -> list[str]:
    """``12_[0-2,5%4]`` (sacct's pending array tasks) -> ``12_0 12_1 12_2 12_5``; any other id as it is."""
    m = re.fullmatch(r"([0-9]+)_\[([0-9,\-]+)(%[0-9]+)?\]", job_id)
    if m is None:
        return [job_id]
    out = []
    for part in m.group(2).split(","):
        lo, _, hi = part.partition("-")
        out += [f"{m.group(1)}_{k}" for k in range(int(lo), int(hi or lo) + 1)]
    return out


def _exit_and_signal(text: str) -> tuple[int | None, int | None]:
    code, _, sig = text.partition(":")
    return (int(code) if code.isdigit() else None), (int(sig) if sig.isdigit() else None)


def parse_sacct(text: str) -> dict[str, JobState]:
    """``sacct -n -P -o JobID,State,ExitCode`` output as states by job id, pending array ranges expanded.
    ``ExitCode`` is ``<exit>:<signal>``; where the job's own line says ``0:0`` for a job that did not end well
    (SLURM's line for a job killed at its limit does), the exit code and signal of its task step (``<id>.0``,
    else ``<id>.batch``) are taken: the SIGKILL that ended the task, the exit status it returned."""
    jobs: dict[str, tuple[str, str]] = {}
    steps: dict[str, dict[str, str]] = {}
    for line in text.splitlines():
        parts = line.strip().split("|")
        if len(parts) < 3:
            continue
        job_id, _, step = parts[0].partition(".")
        if step:
            steps.setdefault(job_id, {})[step] = parts[2]
        else:
            jobs[job_id] = (parts[1], parts[2])
    states: dict[str, JobState] = {}
    for raw_id, (raw_state, exit_text) in jobs.items():
        state = state_name(raw_state)
        exit_code, sig = _exit_and_signal(exit_text)
        if not exit_code and not sig and state in ENDED and state not in ENDED_WELL:
            own = steps.get(raw_id, {})
            step_text = own.get("0") or own.get("batch")
            if step_text:
                exit_code, sig = _exit_and_signal(step_text)
        for job_id in _expand_array(raw_id):
            if job_id == raw_id or job_id not in jobs:  # a task's own line wins over a range that names it
                states[job_id] = JobState(job_id, state, exit_code, sig)
    return states


def scheduler_command(argv: list[str], timeout_s: float) -> str:
    """Run a SLURM command (``sacct``, ``squeue``, ``scancel``); its output, or a :class:`SweepError` that names the
    command and what went wrong (not installed, no answer in time, a non-zero exit with its message)."""
    shown = " ".join(argv[:1] + [a for a in argv[1:] if a.startswith("-")][:3])
    try:
        out = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s)
    except FileNotFoundError:
        raise SweepError(f"{argv[0]}: not found: is SLURM's client on PATH (SLURM_CONF set)?") from None
    except subprocess.TimeoutExpired:
        raise SweepError(f"{shown}: no answer from the SLURM controller within {timeout_s:.0f} s") from None
    if out.returncode != 0:
        raise SweepError(f"{shown} failed (exit {out.returncode}): {' '.join(out.stderr.split())[:500]}")
    return out.stdout


def slurm_states(job_ids, timeout_s: float = 30.0) -> dict[str, JobState]:
    """The states of SLURM jobs (``<array>_<task>`` or plain ids) in one ``sacct`` call; a job sacct does not
    know yet (just submitted) is PENDING."""
    job_ids = list(job_ids)
    arrays = sorted({j.split("_")[0] for j in job_ids})
    if not arrays:
        return {}
    known = parse_sacct(
        scheduler_command(["sacct", "-n", "-P", "-o", "JobID,State,ExitCode", "-j", ",".join(arrays)], timeout_s)
    )
    states = {j: known.get(j, JobState(j, "PENDING")) for j in job_ids}
    for job_id in _completing(arrays, timeout_s):  # sacct's final state, but its processes may still be alive
        if job_id in states:
            states[job_id] = JobState(job_id, "COMPLETING")
    return states


def _completing(arrays, timeout_s: float) -> set[str]:
    """The jobs SLURM still lists as COMPLETING (``squeue -t CG``): ``sacct`` already gives them their final state
    (CANCELLED, TIMEOUT) while their processes live on, for up to the cluster's ``KillWait``, and may still open or
    close an MLflow run. Empty when squeue does not answer."""
    try:
        out = scheduler_command(["squeue", "-h", "-t", "CG", "-o", "%i", "-j", ",".join(arrays)], timeout_s)
    except SweepError:
        return set()
    return {j for line in out.split() for j in _expand_array(line.strip())}


def _local_job_pid(manifest: SweepManifest, job_id: str) -> int | None:
    """The pid of a local job's live submitit controller, or None: the id must be a pid above 1 whose process is
    submitit's local controller (``python -m submitit.local._local <folder>``), so that a pid the manifest names
    is never taken on trust (a reused pid, ``0`` for the caller's own process group)."""
    if not re.fullmatch(r"[0-9]+", job_id) or int(job_id) <= 1:
        return None
    try:
        cmdline = Path(f"/proc/{job_id}/cmdline").read_bytes()
    except OSError:
        return None
    args = cmdline.split(b"\0")
    return int(job_id) if args[1:3] == [b"-m", b"submitit.local._local"] else None


def local_states(manifest: SweepManifest) -> dict[str, JobState]:
    """submitit's local executor's jobs: RUNNING while their process lives, else FINISHED when they left a result
    file, else INTERRUPTED (killed). Whether a result is a success is the job's MLflow run's to say."""
    states = {}
    here = manifest.submitter_host == os.uname().nodename
    for job in manifest.jobs:
        if here and _local_job_pid(manifest, job.job_id) is not None:
            state = "RUNNING"
        else:
            state = "FINISHED" if manifest.result_path(job.job_id).exists() else "INTERRUPTED"
        states[job.job_id] = JobState(job.job_id, state)
    return states


def job_states(manifest: SweepManifest) -> dict[str, JobState]:
    """Every job's state by its scheduler id, from the scheduler that ran the sweep."""
    if manifest.executor == "slurm":
        return slurm_states(j.job_id for j in manifest.jobs)
    if manifest.executor == "local":
        return local_states(manifest)
    raise SweepError(f"sweep {manifest.sweep_dir}: unknown executor {manifest.executor!r} (slurm or local)")


def wait_until_ended(manifest: SweepManifest, timeout_s: float, poll_s: float = 1.0) -> dict[str, JobState]:
    """Ask the scheduler every ``poll_s`` until every job has ended or ``timeout_s`` passed; the last states."""
    deadline = time.monotonic() + timeout_s
    while True:
        states = job_states(manifest)
        if all(s.ended for s in states.values()) or time.monotonic() >= deadline:
            return states
        time.sleep(poll_s)


def cancel_jobs(manifest: SweepManifest, states: dict[str, JobState] | None = None) -> list[str]:
    """Cancel every job of the sweep that has not ended (``scancel``; locally SIGINT to its controller process, as
    submitit's own cancel does: the controller stops its task, SIGINT then SIGKILL); the ids asked to end."""
    states = states if states is not None else job_states(manifest)
    live = [j for j in (job.job_id for job in manifest.jobs) if not states[j].ended]
    if not live:
        return []
    if manifest.executor == "slurm":
        scheduler_command(["scancel", *live], 60)
        return live
    asked = []
    for job_id in live:
        pid = _local_job_pid(manifest, job_id)
        if pid is None:
            continue
        try:
            os.kill(pid, signal.SIGINT)
            asked.append(job_id)
        except ProcessLookupError:
            pass
    return asked


# -- logs and the summary ----------------------------------------------------------------------------------------


def log_tail(path: Path, lines: int = LOG_TAIL_LINES, max_bytes: int = 65536) -> list[str]:
    """The last ``lines`` non-empty lines of a log (read from its last ``max_bytes``), or [] without one."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - max_bytes))
            text = f.read().decode("utf-8", errors="replace")
    except OSError:
        return []
    kept = [line.rstrip() for line in text.splitlines() if line.strip()]
    return [line[:300] for line in kept[-lines:]]


@dataclass(frozen=True)
class JobRow:
    """One line of a sweep's table: the job, its scheduler state, its MLflow run's status, its log's tail."""

    job: SweepJob
    state: JobState
    run_status: str | None = None
    tail: list[str] = field(default_factory=list)

    @property
    def failed(self) -> bool:
        return self.state.ended and not self.state.ended_well or self.run_status in ("FAILED", "KILLED")


def rows_of(manifest: SweepManifest, states: dict[str, JobState], run_status: dict[int, str] | None = None):
    """The table's rows, each failed job with its log's last lines."""
    rows = []
    for job in manifest.jobs:
        state = states.get(job.job_id, JobState(job.job_id, "UNKNOWN"))
        status = (run_status or {}).get(job.num)
        row = JobRow(job, state, status)
        if row.failed:
            row = JobRow(job, state, status, log_tail(manifest.log_path(job.job_id)))
        rows.append(row)
    return rows


def counts_line(rows) -> str:
    """``4 jobs: 2 COMPLETED, 1 TIMEOUT, 1 CANCELLED``."""
    counts: dict[str, int] = {}
    for row in rows:
        counts[row.state.state] = counts.get(row.state.state, 0) + 1
    return f"{len(rows)} job{'s' if len(rows) != 1 else ''}: " + ", ".join(f"{n} {s}" for s, n in counts.items())


def status_table(rows) -> str:
    """Every job: its number, scheduler id, state (with exit code or signal), MLflow status and overrides."""
    head = ("job", "id", "scheduler", "mlflow", "overrides")
    body = [
        (f"#{r.job.num}", r.job.job_id, r.state.how(), r.run_status or "-", " ".join(r.job.overrides)) for r in rows
    ]
    widths = [max(len(x[k]) for x in [head, *body]) for k in range(4)]
    return "\n".join("  ".join(x[k].ljust(widths[k]) for k in range(4)) + "  " + x[4] for x in [head, *body])


def failure_summary(sweep_dir, rows, heading: str = "") -> str:
    """The one-screen account of a sweep that did not end well: the counts, then every failed job with its
    state, exit code or signal, overrides and the last lines of its log (no Python traceback of the submitter)."""
    failed = [r for r in rows if r.failed]
    lines = [heading or f"sweep {sweep_dir}: {counts_line(rows)}"]
    if heading:
        lines.append(f"  {counts_line(rows)}")
    for r in failed:
        run = f", run {r.run_status}" if r.run_status else ""
        lines.append(f"  #{r.job.num} {r.job.job_id}: {r.state.how()}{run}  [{' '.join(r.job.overrides)}]")
        lines += [f"      | {t}" for t in r.tail]
    return "\n".join(lines)
