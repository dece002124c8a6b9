"""The bounds on every size a config or model-file value derives (issue 27): one place, each with its default.

A value that passes its range check can still ask for an absurd size (``roi.resolution=1e-9`` is a
250,000,000 x 100,000,000 pixel patch, 75 PB for OpenCV); each such size is bounded here and checked where
the value is checked, before any data is touched: at the config check of ``tcp train`` / ``tcp prepare`` /
``tcp simulate``, and, for a model file, when :class:`tcp.online.predict.Predictor` rebuilds the stages from
its document (the same constructors). Each refusal is one line naming the key, the size and the limit.

The limits are far above what the built-in configs ask for (the factor in each comment) and far below what
would exhaust memory. They refuse; they never change a result, so they are part of no cache key.
"""

from __future__ import annotations

import os

from tcp.core.errors import ConfigError

MAX_IMAGE_PIXELS = 40_000_000
"""The most pixels (width x height) an image may declare to be decoded: 40 MP, 120 MB as RGB (a 1920 x 1080
frame has 2.1 MP). ``$TCP_MAX_IMAGE_PIXELS`` sets another limit (:func:`tcp.data.images.pixel_limit`)."""
PIXEL_LIMIT_ENV = "TCP_MAX_IMAGE_PIXELS"

MAX_MODEL_BYTES = 512 * 2**20
"""The default bound (bytes) on the arrays a model file's document names, together
(:func:`tcp.model.archive.model_byte_limit`). ``$TCP_MAX_MODEL_BYTES`` sets another."""
MODEL_BYTES_ENV = "TCP_MAX_MODEL_BYTES"


def positive_int_from_env(name: str, default: int, unit: str) -> int:
    """A limit the environment may set: ``$name`` (a positive integer, ``_`` separators allowed) if set, else
    ``default``.

    Raises
    ------
    ConfigError
        ``$name: expected a positive number of <unit> (default <default>), got '<text>'``.
    """
    text = os.environ.get(name, "").strip()
    if not text:
        return default
    try:
        value = int(text.replace("_", ""))
    except ValueError:
        value = 0
    if value <= 0:
        raise ConfigError(f"${name}: expected a positive number of {unit} (default {default}), got {text!r}")
    return value


MAX_ROI_PATCH_SIDE = 10_000
"""Pixels along either side of an ROI patch (``roi.length / roi.resolution``, ``robot.wheel_width / roi.resolution``):
the default patch is 250 x 100 (40x below)."""

MAX_ROI_PATCH_PIXELS = 10_000_000
"""Pixels of one ROI patch (h x w; 400x the default 25,000): a gray patch of 10 MB, its sampling maps 80 MB."""

MAX_TNUD_SCALES = 8
"""Pyramid levels of the TNUD (``tnud.scales``; the thesis uses 3): each level is up to a full image."""

MAX_TNUD_BLOCK = 1024
"""Side in pixels of the TNUD's contrast block (``tnud.block``; 16 by default, 64x below): the box filters pad
every level by the block."""

MAX_SIM_FRAMES = 1_000_000
"""Frames of one simulated data set (``n_runs x frames_per_run``; the default is 1,300): an image file each."""

MAX_SIM_STEPS_PER_RUN = 20_000_000
"""Physics steps of one simulated run (``physics_rate`` x the run's duration at its slowest speed; the default
preset takes about 820,000, 24x below): several float64 arrays of that length are held at once."""

MAX_SIM_TILE_CELLS = 20_000_000
"""Heightfield cells of one terrain tile (``(2 lateral_extent / heightfield_resolution + 1) x
(tile_length / heightfield_resolution)``; the default is 1401 x 375 = 525,375, 38x below)."""

MAX_COSTMAP_CELLS = 50_000_000
"""Cells of a costmap grid (the run's path extent / ``--resolution``, squared; float64 planes of it)."""

MIN_COSTMAP_RESOLUTION = 0.001
"""The finest costmap cell in metres (``tcp predict --resolution``; 0.05 by default)."""

MAX_CNN_WIDTH = 4096
"""Width of the CNN descriptor's embedding (``descriptor.dim``, 8 by default) and of each conv block
(``descriptor.channels``, 16-64 by default)."""

MAX_CNN_BLOCKS = 16
"""Conv blocks of the CNN descriptor (``len(descriptor.channels)``, 3 by default)."""

MAX_CNN_NETWORKS = 64
"""Cross-fitted networks of the CNN descriptor (``descriptor.cross_fit``, 0 by default: one network)."""

MAX_LBP_POINTS = 64
"""Sampling points P of one LBP scale (``descriptor.points``, 8-24 by default): up to P (P - 1) + 3 histogram bins."""

MAX_LBP_SCALES = 16
"""Scales of the LBP descriptor (``len(descriptor.points)``, 3 by default)."""


def over(size: float, limit: float) -> bool:
    """Whether a derived ``size`` exceeds its ``limit`` (a NaN or infinite size does)."""
    return not size <= limit


def refuse_over(key: str, size: float, limit: float, what: str) -> None:
    """Raise ``ConfigError("<key>: <what>; allowed: at most <limit>")`` when a derived ``size`` exceeds its ``limit``.

    ``key`` names the option (with its value where that helps: ``descriptor.dim=100000``), ``what`` the size
    it gives (``an embedding 100000 wide``)."""
    if over(size, limit):
        raise ConfigError(f"{key}: {what}; allowed: at most {limit}")
