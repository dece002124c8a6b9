"""Exceptions that carry what was wrong, where, and what was expected."""


class TcpError(Exception):
    """Base class of every error tcp raises on purpose."""


class InputError(TcpError, ValueError):
    """Bad input data: names the file, the field, row or frame, and what was expected."""

    def __init__(self, source, message):
        self.source = str(source)
        super().__init__(f"{source}: {message}")


class ConfigError(TcpError, ValueError):
    """A configuration value or stage name that does not exist or is out of range."""


class FrameError(TcpError):
    """A single frame cannot produce samples (e.g. its ROI leaves the image); counted, not fatal."""

    def __init__(self, frame_id, reason, detail=""):
        self.frame_id = frame_id
        self.reason = reason
        super().__init__(f"frame {frame_id}: {reason}" + (f" ({detail})" if detail else ""))
