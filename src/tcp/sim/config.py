"""Simulator configuration: one flat dataclass of plain values (mirrored as the Hydra node ``sim``).

Units are SI (metres, seconds, kg, N) unless the field name says otherwise (``_g`` for multiples of
standard gravity, ``_deg`` for degrees). Per-terrain-type knobs are lists aligned with
``terrain_types`` so that the dataclass stays flat.
"""

from __future__ import annotations

from dataclasses import MISSING, asdict, dataclass, field, fields
from functools import lru_cache
from typing import Any, get_type_hints

from tcp.core.errors import ConfigError
from tcp.core.limits import MAX_SIM_FRAMES, MAX_SIM_STEPS_PER_RUN, MAX_SIM_TILE_CELLS, over
from tcp.sim.looks import TERRAIN_LOOKS
from tcp.sim.photos import read_photo

SIM_VERSION = "4"
"""Bump when the simulator's output for a given config changes: it keys the simulated-data cache."""


def _types():
    return ["gravel", "grass", "asphalt", "woodchip", "granulated_asphalt", "tiles", "wood", "stones"]


@dataclass
class SimConfig:
    """Every knob of the simulated robot runs (SPEC §9). Defaults give the thesis-scale data set.

    The defaults give 4 runs x 325 frames = 1,300 frames (2,600 ROI samples), about the thesis's 2,582.
    """

    # -- data set ----------------------------------------------------------------------------------
    seed: int = 0
    n_runs: int = 4
    frames_per_run: int = 325

    # -- motion and timing -------------------------------------------------------------------------
    # m/s, straight along +z: every run's speed while speed_range is [], and always the reference speed at
    # which drive_vibration_g is the drive vibration's std (the vibration scales with the speed, v / speed)
    speed: float = 0.2
    # [lo, hi] m/s (0 < lo <= hi): each run's base speed drawn uniformly in it; [] = every run at `speed`
    speed_range: list = field(default_factory=list)
    # relative amplitude of a smooth change of the speed within a run (0 <= a < 0.8; 0 = constant): the
    # base speed times 1 + a * g, g a normalised sum of sinusoids (|g| <= 1), so v stays in base * (1 +- a)
    speed_variation: float = 0.0
    # m: the longest wavelength of that change, in metres of travel at the base speed (its components have
    # 1, 0.618 and 0.382 times it; a few metres: the speed changes over a few frames, not within a wheel turn)
    speed_change_length_m: float = 4.0
    frame_spacing: float = 0.5  # m of true travel between frames (thesis d_s)
    first_frame_z: float = 0.5  # m, true origin position of frame 0
    rest_duration: float = 2.0  # s at rest before driving (for the at-rest IMU statistics)
    accel_duration: float = 0.5  # s, smooth (cosine) ramp from rest to `speed`
    end_margin: float = 1.2  # m driven past the last frame (covers its pairing window)
    imu_rate: float = 100.0  # Hz
    physics_rate: float = 1000.0  # Hz, semi-implicit Euler step of the body dynamics
    odom_rate: float = 20.0  # Hz, wheel encoder samples

    # -- terrain patches (lists aligned with terrain_types) ------------------------------------------
    terrain_types: list = field(default_factory=_types)
    terrain_rms_height: list = field(
        default_factory=lambda: [0.0030, 0.0030, 0.0006, 0.0045, 0.0015, 0.0009, 0.0013, 0.0045]
    )  # m
    terrain_hurst: list = field(default_factory=lambda: [0.55, 0.75, 0.8, 0.5, 0.6, 0.85, 0.8, 0.4])
    terrain_artifact_scale: list = field(
        default_factory=lambda: [1.0, 1.0, 0.6, 1.2, 0.8, 0.3, 0.3, 1.0]
    )  # x artifact rates
    terrain_root_fraction: list = field(
        default_factory=lambda: [0.0, 0.3, 0.0, 0.4, 0.0, 0.0, 0.0, 0.0]
    )  # share of roots
    # a user's photo per type (a PNG or JPEG path, or null: the built-in look); [] = null for every type
    terrain_texture_files: list = field(default_factory=list)
    # metres per photo width, per type (null: the built-in look's scale); [] = null for every type
    terrain_texture_scale_m: list = field(default_factory=list)
    patch_length_min: float = 4.0  # m
    patch_length_max: float = 12.0  # m
    patch_blend: float = 0.06  # m, width of the (ragged) transition between patches
    roughness_wavelength_max: float = 0.5  # m, longest fBm octave
    roughness_wavelength_min: float = 0.008  # m, shortest fBm octave (2 heightfield cells)

    # -- artifacts (stones and roots) ----------------------------------------------------------------
    artifact_track_rate: float = 0.95  # artifacts per metre of path in each wheel-track band
    artifact_track_band_min: float = 0.12  # m, |x| of the band's inner edge (wheel track 0.15-0.25)
    artifact_track_band_max: float = 0.28  # m
    artifact_field_density: float = 0.25  # artifacts per m^2 elsewhere in view (scenery)
    artifact_height_min: float = 0.04  # m
    artifact_height_max: float = 0.08  # m
    stone_aspect_min: float = 0.9  # footprint radius / height
    stone_aspect_max: float = 1.5
    root_length_min: float = 0.3  # m
    root_length_max: float = 0.9  # m
    start_clear: float = 0.35  # m: no artifact centred at z below this (the robot rests on clear ground)
    artifact_brightness_min: float = 1.0  # albedo factor relative to the stone colour
    artifact_brightness_max: float = 1.8
    # share of the photo texture's contrast on an artifact's surface (weathered stone: cracks, pits, lichen)
    artifact_texture_contrast: float = 0.4

    # -- robot body and tyres ----------------------------------------------------------------------
    tyre_stiffness: float = 30000.0  # N/m per tyre (compression only)
    tyre_damping: float = 150.0  # N s/m per tyre
    body_mass: float = 20.0  # kg
    body_pitch_inertia: float = 0.6  # kg m^2 about the lateral axis
    body_roll_inertia: float = 0.5  # kg m^2 about the longitudinal axis

    # -- accelerometer (vertical specific force at the platform centre) ------------------------------
    imu_bias_g: float = 0.03  # at rest the sensor reads 1 + bias (thesis Table 4.2: about 1.03 g)
    imu_bias_run_std_g: float = 0.002  # run-to-run spread of the bias
    imu_noise_g: float = 0.01  # white noise std (thesis Table 4.2: about 0.01 g)
    imu_clip_g: float = 8.0  # +- range
    drive_vibration_g: float = 0.02  # std of motor/gear vibration while moving (band-limited)

    # -- wheel encoders ----------------------------------------------------------------------------
    odom_scale_std: float = 0.003  # per-run, per-wheel multiplicative scale error (drift)
    odom_noise_std: float = 0.002  # per-sample multiplicative noise

    # -- camera and rendering ----------------------------------------------------------------------
    # The sun ahead and to the right, fairly low: stones face the camera with their shaded side and cast
    # their shadows towards it, the high-contrast look of stones in the thesis's field photographs.
    # Each run draws its sun uniformly within these ranges (azimuth from +z, forward, towards +x, right)
    # and its exposure within +-exposure_jitter (relative): runs on different days and hours.
    sun_elevation_min_deg: float = 20.0
    sun_elevation_max_deg: float = 32.0
    sun_azimuth_min_deg: float = 15.0
    sun_azimuth_max_deg: float = 45.0
    exposure_jitter: float = 0.06
    ambient: float = 0.03  # share of sky light on a flat surface (clear day: dark cast shadows)
    contact_darkening: float = 0.97  # light lost in the crevice around an artifact's base (0..1)
    exposure: float = 0.9  # linear radiance of albedo 1 on flat ground in sunlight
    sensor_noise: float = 0.008  # std of additive noise, linear units
    sky_rgb: list = field(default_factory=lambda: [185, 205, 230])
    image_format: str = "jpg"
    jpeg_quality: int = 95
    heightfield_resolution: float = 0.004  # m per cell
    tile_length: float = 1.5  # m of path per terrain tile
    view_near: float = 0.3  # m ahead of the origin: first tile row that can be visible
    view_far: float = 3.6  # m ahead: beyond this the ground is not rendered (sky)
    lateral_extent: float = 2.8  # m, |x| covered by the tiles
    intersect_downsample: int = 3  # the ray-heightfield intersection runs at 1/n resolution
    march_steps: int = 10  # ray-march steps between the highest artifact and the ground

    def to_dict(self) -> dict:
        """The fields as plain values, less the two photo fields when no type has a photo
        (:data:`PHOTO_FIELDS`): a world of built-in looks is described, and keyed, as before they existed;
        likewise less the speed-change fields (:data:`SPEED_FIELDS`) while every run drives at ``speed``."""
        d = asdict(self)
        if not self.has_photos():
            for name in PHOTO_FIELDS:
                d.pop(name)
        if self.constant_speed():
            for name in SPEED_FIELDS:
                d.pop(name)
        return d

    def constant_speed(self) -> bool:
        """Whether every run drives at ``speed`` once the start ramp is over (no range, no variation)."""
        return not self.speed_range and self.speed_variation == 0

    def has_photos(self) -> bool:
        """Whether any terrain type takes its look from a user's photo."""
        return any(f is not None for f in self.terrain_texture_files)

    def texture_file(self, i: int):
        """The photo path of terrain type ``i`` (into ``terrain_types``), or None (the built-in look)."""
        return self.terrain_texture_files[i] if self.terrain_texture_files else None

    def texture_scale(self, i: int) -> float:
        """Metres per photo width of terrain type ``i``: its ``terrain_texture_scale_m`` entry, else its look's."""
        s = self.terrain_texture_scale_m[i] if self.terrain_texture_scale_m else None
        return float(TERRAIN_LOOKS[self.terrain_types[i]].scale if s is None else s)

    def validate(self, prefix: str = "sim") -> "SimConfig":
        """Check every field's type (:func:`field_value`), ranges and list lengths.

        Parameters
        ----------
        prefix : str
            How the caller's config names this node: ``"data.sim"`` under ``tcp train``.

        Raises
        ------
        ConfigError
            One line naming ``<prefix>.<field>``, the bad value and what is allowed.
        """
        for f in fields(self):
            field_value(f.name, getattr(self, f.name), prefix)
        self._validate_terrain_lists(prefix)
        self._validate_amounts(prefix)
        self._validate_bounds(prefix)
        if self.image_format not in ("jpg", "png"):
            raise ConfigError(f"{prefix}.image_format: must be one of ['jpg', 'png'], got {self.image_format!r}")
        self._validate_photos(prefix)
        self._validate_speed(prefix)
        self._validate_sizes(prefix)
        return self

    def _validate_terrain_lists(self, prefix: str) -> None:
        """``terrain_types``: at least one, each a known look; the per-type lists one value per type."""
        n = len(self.terrain_types)
        if n == 0:
            raise ConfigError(f"{prefix}.terrain_types: expected at least one terrain type, got []")
        unknown = [t for t in self.terrain_types if t not in TERRAIN_LOOKS]
        if unknown:
            raise ConfigError(f"{prefix}.terrain_types: unknown type(s) {unknown}; allowed: {sorted(TERRAIN_LOOKS)}")
        for name in ("terrain_rms_height", "terrain_hurst", "terrain_artifact_scale", "terrain_root_fraction"):
            v = getattr(self, name)
            if len(v) != n:
                raise ConfigError(f"{prefix}.{name}: expected {n} values (one per terrain_types entry), got {len(v)}")

    def _validate_amounts(self, prefix: str) -> None:
        """The speeds, rates, sizes and masses > 0; the run and frame counts integers >= 1; the physics at
        least as fast as the IMU."""
        positive = (
            "speed",
            "frame_spacing",
            "imu_rate",
            "physics_rate",
            "odom_rate",
            "tile_length",
            "heightfield_resolution",
            "tyre_stiffness",
            "body_mass",
            "body_pitch_inertia",
            "body_roll_inertia",
            "patch_length_min",
            "artifact_height_min",
            "imu_clip_g",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"{prefix}.{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("n_runs", "frames_per_run"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ConfigError(f"{prefix}.{name}: must be an integer >= 1, got {getattr(self, name)!r}")
        if self.physics_rate < self.imu_rate:
            raise ConfigError(
                f"{prefix}.physics_rate ({self.physics_rate}) must be >= {prefix}.imu_rate ({self.imu_rate})"
            )

    def _validate_bounds(self, prefix: str) -> None:
        """Each ``*_max`` at least its ``*_min`` (artifact heights, sun angles, patch lengths), the sun between
        0 and 90 degrees of elevation, the exposure jitter in [0, 1)."""
        if self.artifact_height_max < self.artifact_height_min:
            raise ConfigError(f"{prefix}.artifact_height_max must be >= {prefix}.artifact_height_min")
        for lo, hi in (
            ("sun_elevation_min_deg", "sun_elevation_max_deg"),
            ("sun_azimuth_min_deg", "sun_azimuth_max_deg"),
        ):
            if getattr(self, hi) < getattr(self, lo):
                raise ConfigError(f"{prefix}.{hi} ({getattr(self, hi)}) must be >= {prefix}.{lo} ({getattr(self, lo)})")
        if not (0.0 < self.sun_elevation_min_deg and self.sun_elevation_max_deg < 90.0):
            raise ConfigError(f"{prefix}.sun_elevation_min_deg / max_deg: the sun must stand between 0 and 90 degrees")
        if not 0.0 <= self.exposure_jitter < 1.0:
            raise ConfigError(f"{prefix}.exposure_jitter: must be in [0, 1), got {self.exposure_jitter!r}")
        if self.patch_length_max < self.patch_length_min:
            raise ConfigError(f"{prefix}.patch_length_max must be >= {prefix}.patch_length_min")

    def _validate_speed(self, prefix: str) -> None:
        """``speed_range`` [] or [lo, hi] with 0 < lo <= hi (finite); ``speed_variation`` in [0, 0.8);
        ``speed_change_length_m`` finite and > 0."""
        r = self.speed_range
        if r and not (len(r) == 2 and 0 < r[0] <= r[1] < float("inf")):
            raise ConfigError(
                f"{prefix}.speed_range={list(r)!r}: expected [] (every run at {prefix}.speed) or [lo, hi] "
                "in m/s with 0 < lo <= hi"
            )
        if not 0.0 <= self.speed_variation < 0.8:
            raise ConfigError(
                f"{prefix}.speed_variation={self.speed_variation!r}: must be in [0, 0.8) (relative "
                "amplitude of the speed change within a run; 0 = constant)"
            )
        if not 0 < self.speed_change_length_m < float("inf"):
            raise ConfigError(
                f"{prefix}.speed_change_length_m={self.speed_change_length_m!r}: must be a finite number > 0 (metres)"
            )

    def _validate_sizes(self, prefix: str) -> None:
        """The sizes the values derive, within their limits (:mod:`tcp.core.limits`): the frames of the data set,
        the heightfield cells of a terrain tile, the physics steps of a run (at its slowest speed)."""
        frames = self.n_runs * self.frames_per_run
        if over(frames, MAX_SIM_FRAMES):
            raise ConfigError(
                f"{prefix}.n_runs x {prefix}.frames_per_run = {self.n_runs} x {self.frames_per_run}: the data set "
                f"would be {frames:.2g} frames; allowed: at most {MAX_SIM_FRAMES:.0e} frames"
            )
        dx = self.heightfield_resolution
        nx, nz = (
            2.0 * self.lateral_extent / dx + 1.0,
            self.tile_length / dx,
        )  # TerrainWorld's grid, as floats: no overflow
        if over(nx * nz, MAX_SIM_TILE_CELLS):
            raise ConfigError(
                f"{prefix}.heightfield_resolution={dx!r}: a terrain tile would be {nx:.0f} x {nz:.0f} heightfield "
                f"cells ({nx * nz:.2g}); allowed: at most {MAX_SIM_TILE_CELLS:.0e} cells per tile "
                f"((2 {prefix}.lateral_extent / resolution + 1) x {prefix}.tile_length / resolution)"
            )
        slowest = (min(self.speed_range) if self.speed_range else self.speed) * (1.0 - self.speed_variation)
        driven = self.first_frame_z + self.frame_spacing * (self.frames_per_run - 1) + self.end_margin
        duration = self.rest_duration + self.accel_duration + driven / slowest + 1.0  # run_motion's bound of the run
        steps = self.physics_rate * duration
        if over(steps, MAX_SIM_STEPS_PER_RUN):
            raise ConfigError(
                f"{prefix}: a run would take {steps:.2g} physics steps ({prefix}.physics_rate={self.physics_rate:g} "
                f"Hz x {duration:.2g} s), driving {driven:g} m ({prefix}.frames_per_run={self.frames_per_run} x "
                f"{prefix}.frame_spacing={self.frame_spacing:g} m) at the slowest speed {slowest:.3g} m/s "
                f"({prefix}.speed, speed_range, speed_variation); allowed: at most {MAX_SIM_STEPS_PER_RUN:.0e} "
                "physics steps per run"
            )

    def _validate_photos(self, prefix: str) -> None:
        """``terrain_texture_files`` / ``terrain_texture_scale_m``: empty or one entry per type; each scale
        null or > 0 and given only for a type with a photo; each photo readable (:func:`read_photo`)."""
        n = len(self.terrain_types)
        for name in PHOTO_FIELDS:
            v = getattr(self, name)
            if v and len(v) != n:
                raise ConfigError(
                    f"{prefix}.{name}: expected [] or {n} values (one per terrain_types entry, null "
                    f"for the built-in look), got {len(v)}"
                )
        for i, s in enumerate(self.terrain_texture_scale_m):
            what = f"{prefix}.terrain_texture_scale_m[{i}] ({self.terrain_types[i]})"
            if s is None:
                continue
            if not 0 < s < float("inf"):
                raise ConfigError(f"{what}: must be a finite number > 0 (metres per photo width) or null, got {s!r}")
            if self.texture_file(i) is None:
                raise ConfigError(
                    f"{what}={s!r}: the type has no photo in {prefix}.terrain_texture_files; give null, or a photo"
                )
        for i, path in enumerate(self.terrain_texture_files):
            if path is not None:
                read_photo(path, f"{prefix}.terrain_texture_files[{i}] ({self.terrain_types[i]})")

    @classmethod
    def from_dict(cls, d: dict) -> "SimConfig":
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ConfigError(f"sim: unknown key(s) {sorted(unknown)}; allowed: {sorted(names)}")
        values: dict[str, Any] = {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in d.items()}
        return cls(**values).validate()


PHOTO_FIELDS = ("terrain_texture_files", "terrain_texture_scale_m")
"""The user's photos and their scales: left out of :meth:`SimConfig.to_dict` (and so of the simulated-data
cache key and run.yaml) while no type has a photo."""
SPEED_FIELDS = ("speed_range", "speed_variation", "speed_change_length_m")
"""How the speed changes between and within runs: left out of :meth:`SimConfig.to_dict` (the cache key and
run.yaml) while every run drives at ``speed`` (:meth:`SimConfig.constant_speed`), so that a constant-speed
world is described, and keyed, as before they existed."""
_NULLABLE_ELEMENTS = {"terrain_texture_files": str, "terrain_texture_scale_m": float}  # list fields: null or this

_EXPECTED = {int: "an integer", float: "a number (float)", bool: "true or false", str: "a string", list: "a list"}


def _type_ok(value, kind) -> bool:
    """``value`` is of ``kind`` (int, float, bool, str or list): an int is a float, a bool is not a number,
    a tuple is a list."""
    if kind is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if kind is list:
        return isinstance(value, (list, tuple))
    return isinstance(value, kind)


@lru_cache(maxsize=1)
def _field_kinds() -> dict:
    """Each :class:`SimConfig` field's type, and for a list field the type of its elements (that of the
    default's elements: str for ``terrain_types``, float for the numeric lists)."""
    hints = get_type_hints(SimConfig)
    kinds = {}
    for f in fields(SimConfig):
        element = None
        if f.name in _NULLABLE_ELEMENTS:
            element = _NULLABLE_ELEMENTS[f.name]
        elif hints[f.name] is list:
            assert f.default_factory is not MISSING, f"{f.name}: a list field has a default factory"
            default = f.default_factory()
            element = str if default and all(isinstance(v, str) for v in default) else float
        kinds[f.name] = (hints[f.name], element)
    return kinds


def field_value(name: str, value, prefix: str = "sim"):
    """``value`` checked against the type of :class:`SimConfig` field ``name``, as that field stores it.

    An int for a float field is returned as a float (``speed=1`` and ``speed=1.0`` are one config), a
    tuple for a list field as a list; a bool is not a number; a list's elements are checked too.

    Raises
    ------
    ConfigError
        ``<prefix>.<name>=<value>: expected <type>, got <its type>`` (``<prefix>.<name>[i]`` for an element).
    """
    kind, element = _field_kinds()[name]
    if not _type_ok(value, kind):
        raise ConfigError(f"{prefix}.{name}={value!r}: expected {_EXPECTED[kind]}, got {type(value).__name__}")
    if kind is float:
        return float(value)
    if kind is list:
        nullable = name in _NULLABLE_ELEMENTS
        for i, v in enumerate(value):
            if not (_type_ok(v, element) or nullable and v is None):
                expected = _EXPECTED[element] + (" or null" if nullable else "")
                raise ConfigError(f"{prefix}.{name}[{i}]={v!r}: expected {expected}, got {type(v).__name__}")
        if nullable and element is float:  # as a float field: 1 and 1.0 are one config
            return [None if v is None else float(v) for v in value]
        return list(value)
    return value


def sim_small_config() -> SimConfig:
    """A small preset for tests and quick runs: 1 run of 72 frames, same world statistics as the default."""
    return SimConfig(n_runs=1, frames_per_run=72)


def sim_speed_config() -> SimConfig:
    """A speed-varying preset sized like the default (8 runs x 163 frames = 1,304 frames): each run's base
    speed drawn in [0.1, 0.5] m/s and changed by up to +-25 % within the run over about 4 m of travel; the
    drive vibration keeps its std of ``drive_vibration_g`` at the reference ``speed`` (0.2 m/s)."""
    return SimConfig(
        n_runs=8, frames_per_run=163, speed_range=[0.1, 0.5], speed_variation=0.25, speed_change_length_m=4.0
    )
