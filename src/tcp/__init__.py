"""tcp — traversability cost prediction from terrain images, learned from the robot's accelerometer."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("tcp")
except PackageNotFoundError:  # running from a source tree without an install
    __version__ = "0.0.0+unknown"

G = 9.80665
"""Standard gravity in m/s^2; targets are reported in g."""
