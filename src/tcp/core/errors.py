"""Exceptions that carry what was wrong, where, and what was expected."""


class TcpError(Exception):
    """Base class of every error tcp raises on purpose.

    Every subclass survives pickling (the trip back from a worker process) with its message and attributes,
    whatever its constructor's signature: :meth:`__reduce__` rebuilds the instance from ``args`` and its
    ``__dict__`` without calling ``__init__`` again.
    """

    def __reduce__(self):
        return _rebuild, (type(self), self.args, self.__dict__)


def _rebuild(cls, args, state):
    """An instance of ``cls`` with ``args`` and attributes ``state``, built without its ``__init__``."""
    e = cls.__new__(cls, *args)
    e.args = args
    e.__dict__.update(state)
    return e


class InputError(TcpError, ValueError):
    """Bad input data: names the file, the field, row or frame, and what was expected."""

    def __init__(self, source: object, message: str) -> None:
        self.source = str(source)
        super().__init__(f"{source}: {message}")


def check_known_fields(mapping, allowed, source, prefix="", allowed_for=""):
    """Raise InputError for the first key of ``mapping`` not in ``allowed`` (a misspelt optional field would
    otherwise be ignored), naming it with ``prefix`` and listing ``allowed``."""
    unknown = [k for k in mapping if k not in allowed]
    if unknown:
        raise InputError(source, f"unknown field '{prefix}{unknown[0]}'; allowed{allowed_for}: {', '.join(allowed)}")


class ConfigError(TcpError, ValueError):
    """A configuration value or stage name that does not exist or is out of range."""


class FrameError(TcpError):
    """A single frame cannot produce samples (e.g. its ROI leaves the image); counted, not fatal."""

    def __init__(self, frame_id, reason, detail=""):
        self.frame_id = frame_id
        self.reason = reason
        super().__init__(f"frame {frame_id}: {reason}" + (f" ({detail})" if detail else ""))


class LockTimeout(TcpError, TimeoutError):
    """A cache entry stayed locked by another process for longer than the wait allowed."""

    def __init__(self, entry, waited_s, lock):
        self.entry, self.waited_s, self.lock = str(entry), float(waited_s), str(lock)
        super().__init__(
            f"{entry}: still being built by another process after {waited_s:.0f} s (lock {lock}); "
            f"the lock is released when that process ends"
        )


class WriteError(TcpError, OSError):
    """A file or folder tcp writes could not be written (a full disk, a read-only or forbidden folder): names the
    path tcp meant to write, not a temporary file beside it, and the cause in the system's words
    (``cannot write out/p.csv: No space left on device``). An ``OSError`` still, with the cause's ``errno``."""

    def __init__(self, path, cause):
        self.path = str(path)
        self.cause = (cause.strerror or str(cause)) if isinstance(cause, OSError) else str(cause)
        super().__init__(cause.errno if isinstance(cause, OSError) else None, self.cause, self.path)

    def __str__(self):
        return f"cannot write {self.path}: {self.cause}"


def write_error(path, cause: OSError) -> WriteError:
    """``cause`` as the :class:`WriteError` of ``path`` (itself when it is one already: the innermost path stays)."""
    return cause if isinstance(cause, WriteError) else WriteError(path, cause)


class JobRequeued(SystemExit):
    """A scheduler's job that its scheduler requeued (preempted, or at its time limit with requeues left): the
    attempt stops here and the job starts again from its config. A ``SystemExit``, as submitit's own exit after a
    requeue is: nothing that catches ``Exception`` stops it, and a job's MLflow run ends KILLED, its parent
    untouched (:class:`tcp.reporting.tracking.job.JobRun`)."""
