"""A metric costmap of a run: predicted costs placed on the ground along the odometry path (issue 7).

Each frame's two wheel-track ROIs cover, relative to the robot at the frame's odometry pose (z, x,
heading), the ground rectangles ``z_near..z_far`` ahead and ``x`` from ``+-L/2`` to ``+-(L/2 + W_r)``
(centre ``x = +-(L/2 + W_r/2)``), rotated by the heading. Every grid cell whose centre lies inside a
ROI's rectangle takes that ROI's predicted mean (the average where several ROIs cover it); cells no ROI
covers have no prediction.

Map frame (ROS REP-103, as map_server expects): ``X = z`` (forward at the run's start), ``Y = -x``
(left), metres; the image's top row is the largest Y, ``origin`` is the (X, Y) of the lower-left cell's
corner. Written files (each atomically: a temporary file, then a rename):

``costmap.png``
    for people: the cost grid (fixed colour scale, colour bar in the cost's unit) with the odometry path.
``costmap.pgm`` + ``costmap.yaml``
    for planners and viewers (ROS ``map_server`` / Nav2 ``map_server``, ``mode: scale``). Costs are
    scaled linearly onto the gray levels: ``level = round(254 (cost - cost_min) / (cost_max - cost_min))``
    (clipped to 0..254), ``pixel = 254 - level``; pixel 255 means "no prediction". With ``negate: 0``
    map_server reads ``p = (255 - pixel) / 255``, so predicted cells have ``p`` in [1/255, 1] and, with
    ``free_thresh = 0.5/255`` and ``occupied_thresh = 1.0``, occupancy ``1 + 98 (p - free)/(1 - free)``,
    linear in cost, while cells without a prediction read as free (0) — a PGM has no alpha channel, the
    only way ``mode: scale`` marks cells unknown. The YAML's extra keys record the scale:
    ``cost = cost_min + (254 - pixel) * cost_per_level`` (:func:`read_costmap` inverts it).
``costmap_points.csv``
    every ROI centre in the map frame with its predicted mean and std.

A costmap at a planned speed (issue 17): the predictions of a speed-aware model are made at one planned
speed (``tcp predict RUN --costmap DIR --speed 0.4``); the YAML records it (``planned_speed``, m/s, and
``speed_extrapolation``: whether it lies outside the model's training speeds), and the figure's title names
it. A speed-blind model's costmap records ``planned_speed: null``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tcp.core.errors import InputError
from tcp.core.io import atomic_path, write_csv, write_text_atomic
from tcp.core.limits import MAX_COSTMAP_CELLS, MIN_COSTMAP_RESOLUTION, over
from tcp.stages.roi import wheel_track_corners

COLORMAP = "RdYlGn_r"  # low cost green, high cost red (costmaps and image overlays)

UNKNOWN_PIXEL = 255
LEVELS = 254  # gray levels 0..254 carry costs; 255 is "no prediction"
FREE_THRESH = 0.5 / 255
OCCUPIED_THRESH = 1.0
MAX_CELLS = MAX_COSTMAP_CELLS  # the grid's limit (tcp.core.limits, where every size limit is documented)


@dataclass
class CostGrid:
    """A cost grid in the map frame (image orientation: row 0 is the largest Y).

    Attributes
    ----------
    cost, std : (H, W) float64, NaN where no ROI covers the cell
    origin : (2,) float64, map (X, Y) of the lower-left corner of the grid
    resolution : float, metres per cell
    """

    cost: np.ndarray
    std: np.ndarray
    origin: np.ndarray
    resolution: float

    def cell_centres(self):
        """(X, Y) arrays (H, W) of every cell's centre."""
        H, W = self.cost.shape
        X = self.origin[0] + (np.arange(W) + 0.5) * self.resolution
        Y = self.origin[1] + (H - 1 - np.arange(H) + 0.5) * self.resolution
        return np.meshgrid(X, Y)


def roi_rectangles(poses, robot, z_near, z_far) -> np.ndarray:
    """Ground corners of every frame's two ROIs in the map frame, (F, 2, 4, 2) as (X, Y).

    Parameters
    ----------
    poses : (F, 3) float array
        (z, x, heading) per frame, world frame of SPEC §1 (heading positive towards +x).
    robot : tcp.robot.geometry.RobotGeometry
    z_near, z_far : float
        The ROI's ground interval ahead of the robot origin (``roi.ground_interval``).
    """

    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    c = wheel_track_corners(robot, z_near, z_far)  # (2, 4, 3) robot frame (x, y, z)
    xr, zr = c[..., 0], c[..., 2]
    z0, x0, h = (poses[:, i][:, None, None] for i in range(3))
    zw = z0 + zr * np.cos(h) - xr * np.sin(h)
    xw = x0 + zr * np.sin(h) + xr * np.cos(h)
    return np.stack([zw, -xw], axis=-1)


def roi_centres(poses, robot, z_near, z_far) -> np.ndarray:
    """(F, 2, 2) map (X, Y) of each ROI's centre: ``(z_near + z_far)/2`` ahead, ``x = +-(L/2 + W_r/2)``."""
    return roi_rectangles(poses, robot, z_near, z_far).mean(axis=2)


def check_resolution(resolution, key="--resolution") -> float:
    """A costmap cell size checked up front, before any frame is predicted: a finite number of metres, at least
    :data:`tcp.core.limits.MIN_COSTMAP_RESOLUTION` (the grid's cells are bounded again, by
    :data:`tcp.core.limits.MAX_COSTMAP_CELLS`, once the path's extent is known: :func:`rasterise`).

    Raises
    ------
    InputError
        ``--resolution: 1e-09 m per cell is finer than the limit 0.001 m (...)``, naming ``key``.
    """
    try:
        value = float(resolution)
    except (TypeError, ValueError):
        raise InputError(key, f"must be a number of metres per cell, got {resolution!r}") from None
    if not (np.isfinite(value) and value > 0):
        raise InputError(key, f"must be > 0 metres, got {resolution}")
    if value < MIN_COSTMAP_RESOLUTION:
        raise InputError(
            key,
            f"{value:g} m per cell is finer than the limit {MIN_COSTMAP_RESOLUTION:g} m (a 100 m path "
            f"would be a {100 / value:.2g} x {100 / value:.2g} cell grid; allowed: at most "
            f"{MAX_COSTMAP_CELLS:.0e} cells)",
        )
    return value


def rasterise(rectangles, values, stds=None, resolution=0.05, margin=0.5) -> CostGrid:
    """Average ``values`` over the cells whose centres lie inside each rectangle.

    Parameters
    ----------
    rectangles : (n, 4, 2) float array
        Convex quadrilaterals in the map frame (X, Y), corners in order.
    values, stds : (n,) float arrays
    resolution : float
        Metres per cell.
    margin : float
        Metres of empty border around the rectangles.
    """
    if not (np.isfinite(resolution) and resolution > 0):
        raise InputError("costmap", f"resolution must be > 0 metres, got {resolution}")
    rect = np.asarray(rectangles, dtype=np.float64).reshape(-1, 4, 2)
    values = np.asarray(values, dtype=np.float64).ravel()
    stds = np.zeros_like(values) if stds is None else np.asarray(stds, dtype=np.float64).ravel()
    if rect.shape[0] == 0 or rect.shape[0] != values.size or values.size != stds.size:
        raise InputError(
            "costmap",
            f"need one value and std per rectangle, got {rect.shape[0]} rectangles, {values.size} values, {stds.size} stds",
        )
    lo = rect.reshape(-1, 2).min(axis=0) - margin
    hi = rect.reshape(-1, 2).max(axis=0) + margin
    origin = np.floor(lo / resolution) * resolution
    fw, fh = (float(v) for v in np.ceil((hi - origin) / resolution))  # floats until checked: inf, not an OverflowError
    if over(abs(fw * fh), MAX_CELLS):
        raise InputError(
            "costmap",
            f"a {fw:.0f} x {fh:.0f} grid ({fw * fh:.3g} cells) at {resolution} m per cell; allowed: at "
            f"most {MAX_CELLS:.0e} cells: use a coarser --resolution",
        )
    W, H = int(fw), int(fh)
    total, total_sd, count = (np.zeros((H, W)) for _ in range(3))
    for quad, v, sd in zip(rect, values, stds):
        c0, r0 = np.floor((quad.min(axis=0) - origin) / resolution).astype(int)
        c1, r1 = np.ceil((quad.max(axis=0) - origin) / resolution).astype(int)
        c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, W), min(r1, H)
        if c0 >= c1 or r0 >= r1:
            continue
        X = origin[0] + (np.arange(c0, c1) + 0.5) * resolution
        Y = origin[1] + (np.arange(r0, r1) + 0.5) * resolution  # row index counted from the bottom here
        Xg, Yg = np.meshgrid(X, Y)
        inside = inside_convex(quad, Xg, Yg)
        rows = H - 1 - np.arange(r0, r1)  # image rows, top = largest Y
        sub = (rows[:, None], np.arange(c0, c1)[None, :])
        total[sub] += np.where(inside, v, 0.0)
        total_sd[sub] += np.where(inside, sd, 0.0)
        count[sub] += inside
    with np.errstate(invalid="ignore", divide="ignore"):
        cost = np.where(count > 0, total / count, np.nan)
        std = np.where(count > 0, total_sd / count, np.nan)
    return CostGrid(cost=cost, std=std, origin=origin, resolution=float(resolution))


def inside_convex(quad, X, Y) -> np.ndarray:
    """Whether each point (X, Y) lies inside the convex quadrilateral ``quad`` ((4, 2) corners in order, either
    orientation), its edges included (to 1e-12): the cell rule of :func:`rasterise`, applied to cell centres,
    and of the streaming engine's grid (:mod:`tcp.online.localgrid`)."""
    area2 = np.sum(quad[:, 0] * np.roll(quad[:, 1], -1) - np.roll(quad[:, 0], -1) * quad[:, 1])
    sign = 1.0 if area2 >= 0 else -1.0
    ok = np.ones(X.shape, dtype=bool)
    for (px, py), (qx, qy) in zip(quad, np.roll(quad, -1, axis=0)):
        ok &= sign * ((qx - px) * (Y - py) - (qy - py) * (X - px)) >= -1e-12
    return ok


# ---- map_server files ----------------------------------------------------------------------------


def cost_to_pixels(cost, cost_min, cost_max) -> np.ndarray:
    """uint8 gray levels of the PGM: 254 - round(254 (cost - min)/(max - min)); NaN -> 255 (no prediction)."""
    cost = np.asarray(cost, dtype=np.float64)
    level = np.clip(np.round(LEVELS * (cost - cost_min) / (cost_max - cost_min)), 0, LEVELS)
    return np.where(np.isfinite(cost), LEVELS - np.nan_to_num(level), UNKNOWN_PIXEL).astype(np.uint8)


def pixels_to_cost(pixels, cost_min, cost_max) -> np.ndarray:
    """The inverse of :func:`cost_to_pixels` (to half a level); pixel 255 -> NaN."""
    p = np.asarray(pixels).astype(np.float64)
    cost = cost_min + (LEVELS - p) * (cost_max - cost_min) / LEVELS
    return np.where(p == UNKNOWN_PIXEL, np.nan, cost)


def write_pgm(path, pixels):
    """Binary PGM (P5, maxval 255), atomically."""
    pixels = np.ascontiguousarray(pixels, dtype=np.uint8)
    H, W = pixels.shape
    with atomic_path(path) as tmp:
        tmp.write_bytes(f"P5\n{W} {H}\n255\n".encode() + pixels.tobytes())
    return Path(path)


def read_pgm(path) -> np.ndarray:
    """Read a binary PGM (P5, maxval < 256, comments allowed) into (H, W) uint8."""
    data = Path(path).read_bytes()
    tokens: list[str] = []
    pos = 0
    while len(tokens) < 4:
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            pos = data.index(b"\n", pos) + 1
            continue
        end = pos
        while end < len(data) and not data[end : end + 1].isspace():
            end += 1
        tokens.append(data[pos:end].decode("ascii"))
        pos = end
    if tokens[0] != "P5":
        raise InputError(path, f"not a binary PGM (magic {tokens[0]!r}, expected 'P5')")
    W, H, maxval = int(tokens[1]), int(tokens[2]), int(tokens[3])
    if maxval > 255:
        raise InputError(path, f"16-bit PGM (maxval {maxval}) not supported")
    pos += 1  # the single whitespace after maxval
    pixels = np.frombuffer(data[pos : pos + W * H], dtype=np.uint8)
    if pixels.size != W * H:
        raise InputError(path, f"PGM data holds {pixels.size} bytes, expected {W} x {H}")
    return pixels.reshape(H, W)


def write_map_server(
    out_dir,
    grid: CostGrid,
    cost_range,
    name="costmap",
    unit="g",
    quantity="predicted mean cost",
    extra: dict | None = None,
) -> dict:
    """``<name>.pgm`` + ``<name>.yaml`` (ROS map_server, mode scale) for ``grid``; returns their paths.
    ``extra``: more keys for the YAML (map_server ignores them), e.g. the planned speed."""
    import yaml

    cmin, cmax = (float(v) for v in cost_range)
    if not cmax > cmin:
        raise InputError("costmap", f"cost range must have max > min, got {cost_range}")
    out_dir = Path(out_dir)
    pgm = write_pgm(out_dir / f"{name}.pgm", cost_to_pixels(grid.cost, cmin, cmax))
    doc = {
        "image": pgm.name,
        "mode": "scale",
        "resolution": float(grid.resolution),
        "origin": [float(grid.origin[0]), float(grid.origin[1]), 0.0],
        "negate": 0,
        "occupied_thresh": OCCUPIED_THRESH,
        "free_thresh": FREE_THRESH,
        # extra keys (map_server ignores them): how to read the costs back
        "cost_quantity": quantity,
        "cost_unit": unit,
        "cost_min": cmin,
        "cost_max": cmax,
        "cost_per_level": (cmax - cmin) / LEVELS,
        "cost_formula": "cost = cost_min + (254 - pixel) * cost_per_level; pixel 255 = no prediction",
        "unknown_pixel": UNKNOWN_PIXEL,
        "map_frame": "x forward (tcp z), y left (tcp -x), at the run's odometry origin",
        **dict(extra or {}),
    }
    yml = out_dir / f"{name}.yaml"
    write_text_atomic(yml, yaml.safe_dump(doc, sort_keys=False))
    return {"pgm": pgm, "yaml": yml}


def read_costmap(yaml_path):
    """Read a costmap written by :func:`write_map_server`: ``(cost (H, W) with NaN unknown, yaml dict)``."""
    import yaml

    yaml_path = Path(yaml_path)
    doc = yaml.safe_load(yaml_path.read_text())
    for key in ("image", "resolution", "origin", "cost_min", "cost_max"):
        if key not in doc:
            raise InputError(yaml_path, f"missing key {key!r} (expected a costmap YAML written by tcp)")
    pixels = read_pgm(yaml_path.parent / doc["image"])
    return pixels_to_cost(pixels, doc["cost_min"], doc["cost_max"]), doc


def write_png(path, grid: CostGrid, cost_range, path_xy=None, unit="g", title="predicted cost"):
    """The costmap as a figure for people (colour scale in ``unit``, odometry path), atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    H, W = grid.cost.shape
    extent = (
        grid.origin[0],
        grid.origin[0] + W * grid.resolution,
        grid.origin[1],
        grid.origin[1] + H * grid.resolution,
    )
    aspect = (extent[3] - extent[2]) / max(extent[1] - extent[0], 1e-9)
    fig_w = 12.0
    fig, ax = plt.subplots(figsize=(fig_w, float(np.clip(fig_w * aspect + 1.5, 3.0, 12.0))))

    im = ax.imshow(
        np.ma.masked_invalid(grid.cost),
        extent=extent,
        origin="upper",
        cmap=COLORMAP,
        vmin=cost_range[0],
        vmax=cost_range[1],
        interpolation="nearest",
    )
    if path_xy is not None and len(path_xy):
        ax.plot(path_xy[:, 0], path_xy[:, 1], "-", color="0.3", lw=0.8, label="odometry path")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("X forward (m)")
    ax.set_ylabel("Y left (m)")
    ax.set_aspect("equal")
    ax.set_title(f"{title} ({grid.resolution:g} m cells)")
    fig.colorbar(im, ax=ax, label=f"cost ({unit})", fraction=0.05, pad=0.02, shrink=0.9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return Path(path)


def planned_speed_of(frames, source) -> tuple:
    """``(speed, speed_extrapolation)`` the frames were predicted at (m/s; ``(None, None)``: a speed-blind model).

    Raises
    ------
    InputError
        The frames were predicted at different speeds: a costmap is the cost at one planned speed.
    """
    speeds = {None if f.speed is None else float(f.speed) for f in frames}
    if len(speeds) > 1:
        raise InputError(
            source,
            f"the frames were predicted at different speeds {sorted(map(str, speeds))}; a costmap "
            "holds the cost at one planned speed",
        )
    speed = speeds.pop() if speeds else None
    extrapolation = None if speed is None else any(bool(f.speed_extrapolation) for f in frames)
    return speed, extrapolation


def write_run_costmap(
    out_dir, result, ground_interval, robot, resolution=0.05, cost_range=None, name="costmap"
) -> dict:
    """All costmap files of a run's predictions (a :class:`tcp.online.predict.PathPrediction` of a run log),
    at the planned speed the frames were predicted at (:func:`planned_speed_of`, recorded in the YAML).

    Returns
    -------
    dict
        ``png``, ``pgm``, ``yaml``, ``points`` -> the paths written.
    """
    frames = [f for f in result.frames if f.pose is not None]
    if not frames:
        raise InputError(result.input, "no predicted frame has an odometry pose; a costmap needs a run log")
    speed, extrapolation = planned_speed_of(frames, result.input)
    poses = np.array([f.pose for f in frames])
    z_near, z_far = ground_interval
    rect = roi_rectangles(poses, robot, z_near, z_far)  # (F, 2, 4, 2)
    mean = np.array([f.mean for f in frames])
    std = np.array([f.std for f in frames])
    grid = rasterise(rect.reshape(-1, 4, 2), mean.ravel(), std.ravel(), resolution=resolution)
    if cost_range is None:
        cost_range = (float(np.nanmin(mean)), float(np.nanmax(mean)))
        if not cost_range[1] > cost_range[0]:
            cost_range = (cost_range[0], cost_range[0] + 1e-6)
    out_dir = Path(out_dir)
    paths = write_map_server(
        out_dir,
        grid,
        cost_range,
        name=name,
        extra={"planned_speed": speed, "speed_unit": "m/s", "speed_extrapolation": extrapolation},
    )
    run = result.run
    path_xy = None
    if run is not None:
        path_xy = np.column_stack([run.odom_z, -run.odom_x])
    title = "predicted cost"
    if speed is not None:
        title += f" at {speed:g} m/s" + (" (extrapolated beyond the training speeds)" if extrapolation else "")
    paths["png"] = write_png(out_dir / f"{name}.png", grid, cost_range, path_xy, title=title)
    centres = roi_centres(poses, robot, z_near, z_far)
    cols = {
        "frame_id": np.repeat([f.frame_id for f in frames], 2),
        "side": np.tile(["left", "right"], len(frames)),
        "X": centres[..., 0].ravel(),
        "Y": centres[..., 1].ravel(),
        "mean": mean.ravel(),
        "std": std.ravel(),
        "non_uniform": np.array([f.non_uniform for f in frames]).ravel(),
    }
    paths["points"] = out_dir / f"{name}_points.csv"
    write_csv(paths["points"], cols)
    return paths
