"""tcp — traversability cost prediction from terrain images, learned from the robot's accelerometer."""

import os
from importlib.metadata import PackageNotFoundError, version

# Large torch tensors (a GP's n x n matrices: 42 MB at n = 2300) on transparent huge pages: a fresh
# 42 MB tensor otherwise costs ~10,000 page faults, and an elementwise pass over it measured 3x slower
# (25 ms against 8 ms for a multiply at n = 2300). PyTorch reads this once, at its first allocation, so
# it takes effect when tcp is imported before torch (the CLI, the benchmarks); a value the user set wins.
os.environ.setdefault("THP_MEM_ALLOC_ENABLE", "1")

try:
    __version__ = version("tcp")
except PackageNotFoundError:  # running from a source tree without an install
    __version__ = "0.0.0+unknown"

from tcp import compat  # noqa: E402  (the old import paths: tcp.errors, tcp.predict, ...)

compat.install()

G = 9.80665
"""Standard gravity in m/s^2; targets are reported in g."""
