"""Robot dynamics of the simulator (SPEC §9): rolling wheels, a rigid body on tyre springs, the IMU, odometry.

Conventions: heights and the body heave are *up positive* (metres); ``pitch`` and ``roll`` follow
:func:`tcp.robot.camera.rotation_pitch_roll` (pitch > 0 raises the front, roll > 0 lowers the right side,
x > 0). For small angles a body point at (x, z) in the body frame rises by
``heave + z * pitch - x * roll``. The body's reference (zero heave, pitch, roll) is the static rest
pose on flat ground; the IMU sits at the platform centre (x = z = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tcp import G


def rolling_envelope(profile, dz: float, radius: float):
    """Height of the centre of a rigid wheel of ``radius`` rolling over ``profile`` (up positive).

    centre(z) = max over |d| <= radius of profile(z + d) + sqrt(radius^2 - d^2), on the same grid
    (spacing ``dz``); beyond the ends the profile is extended by its end values.

    Parameters
    ----------
    profile : (N,) float array, terrain height under the wheel (m)
    dz : float, grid spacing (m)
    radius : float, wheel radius (m)

    Returns
    -------
    (N,) float64 array, wheel centre height (m); a flat profile at 0 gives ``radius`` everywhere.

    Examples
    --------
    >>> rolling_envelope(np.zeros(5), 0.01, 0.1)
    array([0.1, 0.1, 0.1, 0.1, 0.1])
    """
    p = np.asarray(profile, dtype=np.float64)
    if p.ndim != 1 or p.size == 0:
        raise ValueError(f"profile must be a non-empty 1-D array, got shape {p.shape}")
    if not (dz > 0 and radius > 0):
        raise ValueError(f"dz and radius must be > 0, got dz={dz}, radius={radius}")
    K = int(np.floor(radius / dz + 1e-9))
    padded = np.concatenate([np.full(K, p[0]), p, np.full(K, p[-1])])
    n = p.size
    out = p + radius
    for k in range(1, K + 1):
        lift = np.sqrt(max(radius * radius - (k * dz) ** 2, 0.0))
        np.maximum(out, padded[K + k : K + k + n] + lift, out=out)
        np.maximum(out, padded[K - k : K - k + n] + lift, out=out)
    return out


def speed_profile(t, rest_duration, accel_duration, speed):
    """Forward speed (m/s) at times t: 0 during the rest, a raised-cosine ramp, then constant ``speed``."""
    t = np.asarray(t, float)
    s = np.clip((t - rest_duration) / max(accel_duration, 1e-9), 0.0, 1.0)
    return speed * 0.5 * (1.0 - np.cos(np.pi * s))


def travel(t, rest_duration, accel_duration, speed):
    """Distance travelled (m) at times t for :func:`speed_profile` (closed form)."""
    t = np.asarray(t, float)
    T = max(accel_duration, 1e-9)
    tau = np.clip(t - rest_duration, 0.0, T)
    ramp = 0.5 * speed * (tau - T / np.pi * np.sin(np.pi * tau / T))
    return ramp + speed * np.clip(t - rest_duration - T, 0.0, None)


def time_at_travel(z, rest_duration, accel_duration, speed):
    """Inverse of :func:`travel` for z > 0 (Newton iterations on the monotone ramp)."""
    z = np.asarray(z, float)
    T = max(accel_duration, 1e-9)
    z_ramp = 0.5 * speed * T
    t = np.where(
        z >= z_ramp, rest_duration + T + (z - z_ramp) / speed, rest_duration + T * np.sqrt(np.clip(z / z_ramp, 0, 1))
    )
    for _ in range(50):
        v = speed_profile(t, rest_duration, accel_duration, speed)
        err = travel(t, rest_duration, accel_duration, speed) - z
        t = t - np.where(v > 1e-9, err / np.maximum(v, 1e-9), 0.0)
    return t


SPEED_CHANGE_WAVELENGTHS = (1.0, 0.618, 0.382)
"""Wavelengths of the components of the within-run speed change, in units of ``speed_change_length_m``
(incommensurate: the change never repeats within a run)."""


@dataclass(frozen=True)
class SpeedProfile:
    """A run's forward speed: at rest, the raised-cosine start ramp to ``base_speed``, times a smooth change.

    v(t) = speed_profile(t, rest, accel, base) * (1 + variation * g(t)), with
    g(t) = mean_k sin(2 pi base (t - rest) / (wavelength_m * c_k) + phase_k) (|g| <= 1, c_k from
    :data:`SPEED_CHANGE_WAVELENGTHS`): each component has its wavelength in metres of travel at the base
    speed. With ``variation == 0`` v is :func:`speed_profile` and the travel its closed form :func:`travel`.

    Attributes
    ----------
    rest_duration, accel_duration : float, s
    base_speed : float, m/s
    variation : float, relative amplitude a in [0, 0.8); the speed stays in base * (1 +- a) after the ramp
    wavelength_m : float, m, the longest component's wavelength
    phases : tuple of float, rad, one per component
    """

    rest_duration: float
    accel_duration: float
    base_speed: float
    variation: float = 0.0
    wavelength_m: float = 4.0
    phases: tuple = (0.0, 0.0, 0.0)

    @property
    def constant(self) -> bool:
        """No change within the run: the closed forms hold."""
        return self.variation == 0

    def change(self, t) -> np.ndarray:
        """The relative change g(t) in [-1, 1] (dimensionless), at times t (s)."""
        t = np.asarray(t, float)
        x = self.base_speed * (t - self.rest_duration) / self.wavelength_m
        g = sum(np.sin(2 * np.pi * x / c + p) for c, p in zip(SPEED_CHANGE_WAVELENGTHS, self.phases))
        return g / len(SPEED_CHANGE_WAVELENGTHS)

    def speed(self, t) -> np.ndarray:
        """Forward speed (m/s) at times t (s)."""
        v = speed_profile(t, self.rest_duration, self.accel_duration, self.base_speed)
        return v if self.constant else v * (1.0 + self.variation * self.change(t))

    def min_cruise_speed(self) -> float:
        """A lower bound of the speed after the ramp (m/s): base * (1 - a)."""
        return self.base_speed * (1.0 - self.variation)


def travel_on_grid(t, v) -> np.ndarray:
    """Distance travelled (m) at the uniform times t (N,) for the speeds v (N,) there: the cumulative
    trapezoidal integral from 0 at t[0] (the robot at rest there)."""
    t = np.asarray(t, float)
    v = np.asarray(v, float)
    return np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])


def time_at_travel_on_grid(z, t, z_grid) -> np.ndarray:
    """Inverse of a travel z_grid(t) on a grid for z > 0: linear interpolation of t over the strictly
    increasing part of z_grid (the rest, where it stays 0, is left out). z beyond the grid's end: NaN."""
    z_grid = np.asarray(z_grid, float)
    moving = np.flatnonzero(z_grid > 0)
    if moving.size == 0:
        raise ValueError("the travel never leaves 0: the robot does not move on this grid")
    k0 = max(moving[0] - 1, 0)
    return np.interp(np.asarray(z, float), z_grid[k0:], np.asarray(t, float)[k0:], right=np.nan)


@dataclass(frozen=True)
class BodyParams:
    mass: float
    pitch_inertia: float
    roll_inertia: float
    stiffness: float  # N/m per tyre
    damping: float  # N s/m per tyre


@dataclass
class BodyMotion:
    """Body state at the physics steps t (N,): heave (m, up), pitch, roll (rad), vertical acceleration (m/s^2)."""

    t: np.ndarray
    heave: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    heave_acc: np.ndarray


def static_equilibrium(wheel_height, wheel_xz, mass, stiffness, max_iter=8):
    """Rest pose (heave, pitch, roll) of the body on compression-only linear tyres (active-set solve).

    With the wheels in contact S, force and moment balance give sum_S a_i a_i^T q = sum_S a_i (delta0 + e_i)
    - (m g / k, 0, 0), a_i = (1, z_i, -x_i); wheels that would pull are dropped and the solve repeated."""
    e = np.asarray(wheel_height, float)
    a = np.column_stack([np.ones(4), wheel_xz[:, 1], -wheel_xz[:, 0]])
    delta0 = mass * G / (4.0 * stiffness)
    active = np.ones(4, bool)
    q = np.zeros(3)
    for _ in range(max_iter):
        A = a[active]
        M = A.T @ A
        rhs = A.T @ (delta0 + e[active]) - np.array([mass * G / stiffness, 0.0, 0.0])
        q = np.linalg.solve(M, rhs)
        comp = delta0 + e - a @ q
        new = comp > 0
        if new.sum() < 3:  # the body would balance on a diagonal: rest it on the best tripod
            new = np.zeros(4, bool)
            new[np.argsort(comp)[1:]] = True
        if np.array_equal(new, active):
            break
        active = new
    return q


def simulate_body(t, wheel_height, wheel_rate, wheel_xz, params: BodyParams) -> BodyMotion:
    """Integrate the heave-pitch-roll body on four compression-only tyre spring-dampers (semi-implicit Euler).

    Parameters
    ----------
    t : (N,) uniform times (s)
    wheel_height : (4, N) rise of each wheel centre above its flat-ground rest height (m)
    wheel_rate : (4, N) its time derivative (m/s)
    wheel_xz : (4, 2) wheel positions (x, z) in the body frame (m)
    params : BodyParams

    Returns
    -------
    BodyMotion; the body starts in static equilibrium on the initial wheel heights.
    """
    t = np.asarray(t, float)
    e = np.asarray(wheel_height, float)
    ed = np.asarray(wheel_rate, float)
    if e.shape != (4, t.size) or ed.shape != (4, t.size):
        raise ValueError(f"wheel_height and wheel_rate must have shape (4, {t.size}), got {e.shape} and {ed.shape}")
    dt = float(t[1] - t[0])
    m, Ip, Ir, k, c = params.mass, params.pitch_inertia, params.roll_inertia, params.stiffness, params.damping
    x = [float(v) for v in wheel_xz[:, 0]]
    z = [float(v) for v in wheel_xz[:, 1]]
    delta0 = m * G / (4.0 * k)  # static compression on flat ground
    h, p, r = static_equilibrium(e[:, 0], wheel_xz, m, k)
    vh = vp = vr = 0.0
    n = t.size
    out_h, out_p, out_r, out_a = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    E = [e[i].tolist() for i in range(4)]
    ED = [ed[i].tolist() for i in range(4)]
    x0, x1, x2, x3 = x
    z0, z1, z2, z3 = z
    E0, E1, E2, E3 = E
    D0, D1, D2, D3 = ED
    mg = m * G
    for j in range(n):
        # tyre compressions and their rates (body point rises by h + z*p - x*r)
        q0 = h + z0 * p - x0 * r
        q1 = h + z1 * p - x1 * r
        q2 = h + z2 * p - x2 * r
        q3 = h + z3 * p - x3 * r
        d0 = delta0 + E0[j] - q0
        d1 = delta0 + E1[j] - q1
        d2 = delta0 + E2[j] - q2
        d3 = delta0 + E3[j] - q3
        f0 = k * d0 + c * (D0[j] - (vh + z0 * vp - x0 * vr)) if d0 > 0.0 else 0.0
        f1 = k * d1 + c * (D1[j] - (vh + z1 * vp - x1 * vr)) if d1 > 0.0 else 0.0
        f2 = k * d2 + c * (D2[j] - (vh + z2 * vp - x2 * vr)) if d2 > 0.0 else 0.0
        f3 = k * d3 + c * (D3[j] - (vh + z3 * vp - x3 * vr)) if d3 > 0.0 else 0.0
        if f0 < 0.0:
            f0 = 0.0
        if f1 < 0.0:
            f1 = 0.0
        if f2 < 0.0:
            f2 = 0.0
        if f3 < 0.0:
            f3 = 0.0
        ah = (f0 + f1 + f2 + f3 - mg) / m
        ap = (z0 * f0 + z1 * f1 + z2 * f2 + z3 * f3) / Ip
        ar = -(x0 * f0 + x1 * f1 + x2 * f2 + x3 * f3) / Ir
        out_h[j], out_p[j], out_r[j], out_a[j] = h, p, r, ah
        vh += ah * dt
        vp += ap * dt
        vr += ar * dt
        h += vh * dt
        p += vp * dt
        r += vr * dt
    return BodyMotion(t=t, heave=out_h, pitch=out_p, roll=out_r, heave_acc=out_a)


def accelerometer(motion: BodyMotion, imu_rate, rng, bias_g, noise_g, clip_g, moving=None, vibration_g=0.0):
    """Vertical specific force at the IMU (g), sampled at ``imu_rate``.

    Each sample averages the physics steps of its period (the sensor's anti-alias filter), reads
    (heave acceleration + g) * cos(pitch) * cos(roll) / g, plus the bias, band-limited drive vibration
    (std ``vibration_g``, scaled by ``moving`` in [0, 1] per physics step), white noise, then the clip.

    Returns (t_imu, az_g): sample times at the centre of each period, and the readings.
    """
    t = motion.t
    dt = float(t[1] - t[0])
    m = int(round(1.0 / (imu_rate * dt)))
    if m < 1 or abs(m * dt * imu_rate - 1.0) > 1e-6:
        raise ValueError(f"physics_rate ({1 / dt:g} Hz) must be an integer multiple of imu_rate ({imu_rate:g} Hz)")
    n = t.size // m
    f = (motion.heave_acc + G) * np.cos(motion.pitch) * np.cos(motion.roll) / G
    az = f[: n * m].reshape(n, m).mean(axis=1)
    t_imu = t[: n * m].reshape(n, m).mean(axis=1)
    az = az + bias_g
    if vibration_g > 0:
        w = rng.standard_normal(n)
        # first-order band limit (~15 Hz) then rescale to the requested std
        a = np.exp(-2 * np.pi * 15.0 / imu_rate)
        v = first_order_lowpass(w, a)
        v *= vibration_g / max(np.std(v), 1e-12)
        mv = np.ones(n) if moving is None else np.asarray(moving, float)[: n * m].reshape(n, m).mean(axis=1)
        az = az + v * mv
    else:
        rng.standard_normal(n)  # keep the stream position independent of the vibration knob
    az = az + noise_g * rng.standard_normal(n)
    return t_imu, np.clip(az, -clip_g, clip_g)


def first_order_lowpass(x, a) -> np.ndarray:
    """``scipy.signal.lfilter([1 - a], [1, -a], x)`` for a 1-D float64 ``x``: y[n] = (1 - a) x[n] + a y[n-1].

    Computed as lfilter's direct form II transposed computes it (its one state z starting at 0, the
    coefficients divided by a[0] = 1), operation for operation, so the values are the same bits; without
    importing ``scipy.signal`` (about 1.8 s). A loop over the samples: an IMU trace is a few thousand.

    Examples
    --------
    >>> first_order_lowpass(np.array([1.0, 0.0, 0.0]), 0.5)
    array([0.5  , 0.25 , 0.125])
    """
    b0, a1 = (1 - a) / 1.0, -a / 1.0
    z = 0.0
    y = []
    for xn in np.asarray(x, np.float64).tolist():
        yn = z + b0 * xn
        z = xn * 0.0 - yn * a1
        y.append(yn)
    return np.array(y, dtype=np.float64)


def wheel_odometry(t, v, wheel_radius, rng, scale_std, noise_std):
    """Wheel angular speeds (rad/s) for a straight drive at speed v(t): per-run scale errors per wheel
    (odometry drift: a left/right mismatch turns into a heading drift) and per-sample noise."""
    v = np.asarray(v, float)
    sl, sr = 1.0 + scale_std * rng.standard_normal(2)
    nl = 1.0 + noise_std * rng.standard_normal(v.size)
    nr = 1.0 + noise_std * rng.standard_normal(v.size)
    w = v / wheel_radius
    return w * sl * nl, w * sr * nr
