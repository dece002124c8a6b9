"""Robot geometry (SPEC §1): the wheel tracks the ROIs follow and the wheelbase the pairing needs."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from tcp.core.errors import InputError


@dataclass(frozen=True)
class RobotGeometry:
    """Skid-steer platform geometry in metres.

    Parameters
    ----------
    wheel_radius : float
        Wheel radius r of eq. 3.1.
    track_inner_half : float
        L/2 of eq. 3.10: lateral distance from the centre line to the inner edge of each wheel track.
    wheel_width : float
        W_r of eq. 3.10.
    wheelbase : float
        Front to rear axle distance b.
    """

    wheel_radius: float = 0.105
    track_inner_half: float = 0.15
    wheel_width: float = 0.10
    wheelbase: float = 0.27

    @property
    def track_width(self) -> float:
        """Distance between the wheel centre lines (eq. 3.1's L, used for odometry)."""
        return 2.0 * self.track_inner_half + self.wheel_width

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d, source="robot") -> "RobotGeometry":
        if not isinstance(d, dict):
            raise InputError(
                source, f"expected a mapping with fields {list(cls.__dataclass_fields__)}, got {type(d).__name__}"
            )
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise InputError(
                source, f"unknown robot field(s) {sorted(unknown)}; allowed: {list(cls.__dataclass_fields__)}"
            )
        values = {}
        for name in cls.__dataclass_fields__:
            if name not in d:
                raise InputError(source, f"missing robot field '{name}' (metres)")
            try:
                v = float(d[name])
            except (TypeError, ValueError):
                raise InputError(source, f"robot field '{name}' must be a number in metres, got {d[name]!r}") from None
            if not v > 0:
                raise InputError(source, f"robot field '{name}' must be > 0, got {v}")
            values[name] = v
        return cls(**values)
