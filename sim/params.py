"""PX4 parameters the simulated vehicle honours, with PX4's defaults.

All values are floats on the wire (MAV_PARAM_TYPE_REAL32), as PX4 stores these particular params.
Units follow PX4: metres, m/s, m/s^2, seconds, deg/s.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass


class ParamError(ValueError):
    """An unknown parameter name or a value outside the parameter's range."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: PX4 name, default, allowed range and what it means (with its unit)."""

    name: str
    default: float
    minimum: float
    maximum: float
    doc: str


_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("MIS_TAKEOFF_ALT", 2.5, 0.0, 100.0, "takeoff altitude above home, m"),
    ParamSpec("MPC_TKO_SPEED", 1.5, 0.1, 10.0, "takeoff climb speed, m/s"),
    ParamSpec("MPC_LAND_SPEED", 0.7, 0.1, 5.0, "landing descent speed below MPC_LAND_ALT2, m/s"),
    ParamSpec("MPC_LAND_ALT1", 10.0, 0.0, 122.0, "height where landing slow-down starts, m"),
    ParamSpec("MPC_LAND_ALT2", 5.0, 0.0, 122.0, "height below which landing uses MPC_LAND_SPEED, m"),
    ParamSpec("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "horizontal speed limit, m/s"),
    ParamSpec("MPC_XY_CRUISE", 5.0, 0.0, 20.0, "horizontal speed in auto modes (RTL, hold), m/s"),
    ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "climb speed limit, m/s"),
    ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "descent speed limit, m/s"),
    ParamSpec("MPC_Z_V_AUTO_UP", 3.0, 0.5, 8.0, "climb speed in auto modes, m/s"),
    ParamSpec("MPC_Z_V_AUTO_DN", 1.5, 0.5, 4.0, "descent speed in auto modes, m/s"),
    ParamSpec("MPC_ACC_HOR", 3.0, 2.0, 15.0, "horizontal acceleration limit, m/s^2"),
    ParamSpec("MPC_ACC_UP_MAX", 4.0, 2.0, 15.0, "upward acceleration limit, m/s^2"),
    ParamSpec("MPC_ACC_DOWN_MAX", 3.0, 2.0, 15.0, "downward acceleration limit, m/s^2"),
    ParamSpec("MPC_YAWRAUTO_MAX", 45.0, 5.0, 360.0, "yaw rate limit, deg/s"),
    ParamSpec("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "offboard setpoint loss time before failsafe, s"),
    ParamSpec("COM_OBL_RC_ACT", 5.0, 0.0, 7.0, "offboard loss action: 3 Return, 4 Land, else Hold"),
    ParamSpec("COM_DISARM_LAND", 2.0, -1.0, 20.0, "auto-disarm delay after landing, s (<0: never)"),
    ParamSpec("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "auto-disarm delay if armed but no takeoff, s"),
    ParamSpec("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "geofence radius from home, m (0: off)"),
    ParamSpec("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "geofence height above home, m (0: off)"),
    ParamSpec("RTL_RETURN_ALT", 60.0, 0.0, 150.0, "return altitude above home, m"),
    ParamSpec("SIM_VEL_TAU", 0.3, 0.01, 5.0, "simulator: velocity tracking time constant, s"),
    ParamSpec("MC_ROLL_P", 6.5, 1.0, 12.0, "roll/pitch attitude P gain, 1/s (tilt time constant 1/P)"),
    ParamSpec("SIM_BAT_CAP_S", 1200.0, 1.0, 36000.0, "simulator: hover time on a full battery, s"),
)

SPECS: Mapping[str, ParamSpec] = {s.name: s for s in _SPECS}
DEFAULTS: Mapping[str, float] = {s.name: s.default for s in _SPECS}


class ParamStore:
    """Thread-safe parameter values, indexed as in PARAM_VALUE (stable order of SPECS).

    Args:
        overrides: initial values replacing the defaults, by PX4 name.

    Raises:
        ParamError: an unknown name or an out-of-range value in ``overrides``.
    """

    def __init__(self, overrides: Mapping[str, float] | None = None) -> None:
        self._lock = threading.Lock()
        self._values: dict[str, float] = dict(DEFAULTS)
        for name, value in (overrides or {}).items():
            self.set(name, value)

    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names in index order."""
        return tuple(SPECS)

    def __len__(self) -> int:
        return len(SPECS)

    def __getitem__(self, name: str) -> float:
        with self._lock:
            try:
                return self._values[name]
            except KeyError:
                raise ParamError(f"unknown parameter {name!r}") from None

    def index(self, name: str) -> int:
        """The PARAM_VALUE index of ``name``; raises ParamError if unknown."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def set(self, name: str, value: float) -> float:
        """Set a parameter; returns the stored value.

        Raises:
            ParamError: unknown name, non-finite value or outside [minimum, maximum].
        """
        spec = SPECS.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        value = float(value)
        if not math.isfinite(value) or not spec.minimum <= value <= spec.maximum:
            raise ParamError(f"{name}={value} outside [{spec.minimum}, {spec.maximum}]")
        with self._lock:
            self._values[name] = value
        return value

    def snapshot(self) -> dict[str, float]:
        """A copy of all values by name."""
        with self._lock:
            return dict(self._values)
