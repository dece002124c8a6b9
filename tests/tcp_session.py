"""``tcp`` commands run one after the other in one Python process kept for a test module.

A ``tcp train`` started as the console script spends about 4 s of its 7 to 12 s on the 2-core AMD EPYC VM
importing torch, GPyTorch, MLflow and tcp and opening the MLflow store. Tests that read what a command
wrote (its tables, its MLflow runs, its model), and not how the console script handles its argument list
or its exit, can run the command through :func:`tcp.cli.main` in a :class:`TcpSession`: one child process,
started on the first command and kept until the module's tests are done, which pays for those imports once.

Each command runs as the console script would run it, as far as the tests can tell: in its own working
folder, with ``sys.argv``, the environment, ``sys.stdout`` and ``sys.stderr`` its own (the streams captured
per command), and its exit status computed as ``sys.exit(main(argv))`` would give it (an uncaught exception
is status 1, its traceback on stderr). Between commands the child puts back the environment and the working
folder it started with, clears Hydra's global state, closes the logging handlers the command left and fails
the command if it left an MLflow run active. What only a process's exit does (an ``atexit`` handler: the
parent run of a sweep that raised is closed FAILED then) does not happen between commands: a test of that,
and the tests of the console script itself (``tests/test_cli.py``, the ``tcp_exe`` fixture), start ``tcp``
as a process of its own.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Result:
    """What one command left: its exit status and what it wrote on stdout and stderr."""

    returncode: int
    stdout: str
    stderr: str


class TcpSession:
    """A child Python that runs ``tcp`` commands through :func:`tcp.cli.main`, one at a time.

    Parameters
    ----------
    log : Path
        Where the child's own stderr goes (what reached its file descriptor 2 outside a command's
        captured streams): quoted when the child dies.
    """

    def __init__(self, log: Path):
        self.log = Path(log)
        self._proc: subprocess.Popen | None = None

    def _start(self) -> subprocess.Popen:
        if self._proc is None or self._proc.poll() is not None:
            with open(self.log, "ab") as err:
                self._proc = subprocess.Popen(
                    [sys.executable, str(Path(__file__).resolve())],
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    stderr=err,
                    text=True,
                )
        return self._proc

    def run(self, cwd, *args, check: bool = True, timeout: float = 900) -> Result:
        """Run ``tcp ARGS`` in the folder ``cwd``; with ``check``, a status other than 0 fails the test
        with the command's output."""
        proc = self._start()
        assert proc.stdin is not None and proc.stdout is not None
        proc.stdin.write(json.dumps({"cwd": str(cwd), "argv": [str(a) for a in args]}) + "\n")
        proc.stdin.flush()
        ready, _, _ = select.select([proc.stdout], [], [], timeout)
        line = proc.stdout.readline() if ready else ""
        if not line:
            proc.kill()
            proc.wait()
            why = f"no answer in {timeout:g} s" if not ready else f"the child ended ({proc.returncode})"
            raise AssertionError(f"tcp {' '.join(map(str, args))}: {why}:\n{self.log.read_text()[-5000:]}")
        r = Result(**json.loads(line))
        if check and r.returncode != 0:
            raise AssertionError(
                f"tcp {' '.join(map(str, args))} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-5000:]}"
            )
        return r

    def close(self) -> None:
        """End the child: it leaves its loop when its stdin closes."""
        if self._proc is None:
            return
        if self._proc.stdin is not None:
            self._proc.stdin.close()
        try:
            self._proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        if self._proc.stdout is not None:
            self._proc.stdout.close()
        self._proc = None


def _run_one(main, argv: list[str]) -> tuple[int, str]:
    """``sys.exit(main(argv))``'s status, and the traceback of an exception that would have ended it."""
    import traceback

    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    except Exception:
        return 1, traceback.format_exc()
    if code is None:
        return 0, ""
    return (code, "") if isinstance(code, int) else (1, f"{code}\n")


def _reset_logging(level: int) -> None:
    """Close the logging handlers a command left (Hydra's job logging: a stream handler on that command's
    captured stdout, a file handler on its ``.log``), as its process's exit would have."""
    import logging

    loggers = [
        logging.getLogger(),
        *(x for x in logging.Logger.manager.loggerDict.values() if isinstance(x, logging.Logger)),
    ]
    for logger in loggers:
        for handler in list(logger.handlers):
            logger.removeHandler(handler)
            handler.close()
    logging.getLogger().setLevel(level)


def _serve() -> None:
    """The child's loop: one JSON request a line on stdin, one JSON result a line on the answer stream."""
    import io

    sys.stdout.flush()
    answers = os.fdopen(os.dup(1), "w")  # the parent reads results here; anything else written to fd 1
    os.dup2(2, 1)  # (a C library's, or Python's own outside a command) goes to the child's log instead

    import mlflow
    from hydra.core.global_hydra import GlobalHydra

    from tcp.cli import main

    import logging

    env, cwd, level = dict(os.environ), os.getcwd(), logging.getLogger().level
    for line in sys.stdin:
        request = json.loads(line)
        out, err = io.StringIO(), io.StringIO()
        saved = sys.stdout, sys.stderr, sys.argv
        os.chdir(request["cwd"])
        sys.stdout, sys.stderr = out, err
        try:
            code, trace = _run_one(main, request["argv"])
        finally:
            sys.stdout, sys.stderr, sys.argv = saved
        err.write(trace)
        active = mlflow.active_run()
        if active is not None:
            err.write(f"tcp_session: the command left the MLflow run {active.info.run_id} active\n")
            code = code or 1
            while mlflow.active_run() is not None:
                mlflow.end_run("KILLED")
        GlobalHydra.instance().clear()
        _reset_logging(level)
        os.environ.clear()
        os.environ.update(env)
        os.chdir(cwd)
        answers.write(json.dumps({"returncode": code, "stdout": out.getvalue(), "stderr": err.getvalue()}) + "\n")
        answers.flush()


if __name__ == "__main__":
    _serve()
