"""Quadrotor parameters as data: :class:`VehicleParams` and its TOML loader.

The shipped ``hummingbird.toml`` holds the AscTec Hummingbird values published in RotorPy's
``hummingbird_params.py`` (see the comments in that file). Parameters are validated once, here,
at the boundary; the physics code trusts them.

Rotor layout (fixed, "X" configuration): rotor ``i`` sits at
``arm_length_m * (cos(a_i), sin(a_i), 0)`` with ``a_i = 45°, -45°, -135°, 135°`` in the body frame
(x forward, y left, z up), spin directions ``+1, -1, +1, -1``. A rotor with spin direction ``s``
produces the body yaw reaction moment ``s * k_drag * omega**2``.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, fields
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from zform.errors import InvalidScenario

__all__ = ["GRAVITY_M_S2", "ROTOR_SPIN_DIRECTIONS", "VehicleParams", "load_vehicle"]

GRAVITY_M_S2 = 9.81
"""Standard gravity used throughout the vehicle model, m/s^2 (acts along world -z)."""

ROTOR_SPIN_DIRECTIONS = (1.0, -1.0, 1.0, -1.0)
"""Sign of each rotor's yaw reaction moment (RotorPy's ``rotor_directions``)."""

_ROTOR_ANGLES_RAD = (math.pi / 4, -math.pi / 4, -3 * math.pi / 4, 3 * math.pi / 4)

Vector3 = tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class VehicleParams:
    """Physical and firmware parameters of one quadrotor type (SI units).

    Attributes
    ----------
    mass_kg : total mass, kg.
    inertia_kg_m2 : principal moments of inertia (Ixx, Iyy, Izz) about body x, y, z, kg m^2.
    arm_length_m : distance from the centre of mass to each rotor hub, m.
    rotor_radius_m : propeller radius, m.
    k_thrust : rotor thrust coefficient, thrust = k_thrust omega^2, N/(rad/s)^2.
    k_drag : rotor drag-torque coefficient, yaw moment = k_drag omega^2, N m/(rad/s)^2.
    motor_time_constant_s : first-order motor lag on rotor speed, s.
    rotor_speed_min_rad_s, rotor_speed_max_rad_s : rotor speed limits, rad/s.
    body_drag : linear drag coefficients along body x, y, z, N/(m/s); force = -body_drag * v_body.
    effective_diameter_m : the paper's safety envelope d_r (Sect. V; docs/model.md §9), m.
    downwash_radius_m : horizontal semi-axis ``a`` of the downwash ellipsoid on the relative
        position of two robots, m (default d_r = 0.7 m).
    downwash_half_height_m : vertical semi-axis ``c`` of that ellipsoid, m; at least ``a``
        (taller than wide, docs/model.md §9; default 2 d_r = 1.4 m).
    attitude_kp : attitude firmware proportional gains about body x, y, z, 1/s^2 (angular
        acceleration per rad of attitude error).
    attitude_kd : attitude firmware derivative gains about body x, y, z, 1/s.
    """

    mass_kg: float
    inertia_kg_m2: Vector3
    arm_length_m: float
    rotor_radius_m: float
    k_thrust: float
    k_drag: float
    motor_time_constant_s: float
    rotor_speed_min_rad_s: float
    rotor_speed_max_rad_s: float
    body_drag: Vector3
    attitude_kp: Vector3
    attitude_kd: Vector3
    effective_diameter_m: float = 0.7
    downwash_radius_m: float = 0.7
    downwash_half_height_m: float = 1.4

    # ------------------------------------------------------------------ derived quantities
    @property
    def physical_diameter_m(self) -> float:
        """Rotor tip to tip, ``2 (arm_length + rotor_radius)``, m (0.54 m for the Hummingbird)."""
        return 2.0 * (self.arm_length_m + self.rotor_radius_m)

    @property
    def weight_n(self) -> float:
        """``mass_kg * g``, N."""
        return self.mass_kg * GRAVITY_M_S2

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Speed at which four rotors carry the weight, ``sqrt(m g / (4 k_thrust))``, rad/s."""
        return math.sqrt(self.weight_n / (4.0 * self.k_thrust))

    @property
    def max_thrust_n(self) -> float:
        """Collective thrust with all rotors at ``rotor_speed_max_rad_s``, N."""
        return 4.0 * self.k_thrust * self.rotor_speed_max_rad_s**2

    @property
    def min_thrust_n(self) -> float:
        """Collective thrust with all rotors at ``rotor_speed_min_rad_s``, N."""
        return 4.0 * self.k_thrust * self.rotor_speed_min_rad_s**2

    @cached_property
    def rotor_positions_m(self) -> NDArray[np.float64]:
        """(4, 3) array, m: rotor hub positions in the body frame (X layout, see module doc)."""
        angles = np.asarray(_ROTOR_ANGLES_RAD)
        positions = np.zeros((4, 3))
        positions[:, 0] = self.arm_length_m * np.cos(angles)
        positions[:, 1] = self.arm_length_m * np.sin(angles)
        positions.setflags(write=False)
        return positions

    @cached_property
    def allocation_matrix(self) -> NDArray[np.float64]:
        """(4, 4) array mapping rotor thrusts (N) to [collective thrust N, Mx, My, Mz N m].

        Row 0 sums the thrusts; rows 1-2 are the moments ``r_i x (0, 0, f_i)`` of each rotor
        about the centre of mass; row 3 is the yaw reaction ``s_i k_drag / k_thrust f_i``.
        """
        r = self.rotor_positions_m
        matrix = np.vstack(
            [
                np.ones(4),
                r[:, 1],
                -r[:, 0],
                np.asarray(ROTOR_SPIN_DIRECTIONS) * (self.k_drag / self.k_thrust),
            ]
        )
        matrix.setflags(write=False)
        return matrix

    @cached_property
    def mixer_matrix(self) -> NDArray[np.float64]:
        """(4, 4) array: inverse of :attr:`allocation_matrix` divided by ``k_thrust``.

        ``omega_squared = mixer_matrix @ [T, Mx, My, Mz]`` gives the squared rotor speeds,
        (rad/s)^2, that produce a wrench (before clipping to the speed limits).
        """
        matrix = np.asarray(np.linalg.inv(self.allocation_matrix), dtype=np.float64) / self.k_thrust
        matrix.setflags(write=False)
        return matrix

    @cached_property
    def inertia_array(self) -> NDArray[np.float64]:
        """(3,) array, kg m^2: the diagonal inertia as a read-only numpy array."""
        array = np.asarray(self.inertia_kg_m2, dtype=np.float64)
        array.setflags(write=False)
        return array

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_mapping(
        cls,
        data: Mapping[str, Any],
        path: str | None = None,
        *,
        field_prefix: str = "",
        defaults: VehicleParams | None = None,
    ) -> VehicleParams:
        """Validate a mapping (e.g. a parsed TOML table) and build the parameters.

        Parameters
        ----------
        data : mapping of field name to value (TOML types: float/int, list of 3 numbers).
        path : file the mapping came from, reported in errors (``None`` for in-memory data).
        field_prefix : dotted prefix for error field names, e.g. ``"vehicle"`` when the table
            is embedded in a scenario file.
        defaults : if given, fields missing from ``data`` are taken from it (scenario overrides);
            otherwise every field without a dataclass default is required.

        Raises
        ------
        InvalidScenario
            Naming the file and the first offending field: unknown key, missing field, wrong type,
            non-finite, out-of-range value, wrong array length, or inconsistent combination.
        """
        prefix = f"{field_prefix}." if field_prefix else ""

        def fail(name: str, allowed: str, got: object = None) -> InvalidScenario:
            return InvalidScenario(path, prefix + name, allowed, got)

        if not isinstance(data, Mapping):
            raise InvalidScenario(path, field_prefix or "<vehicle>", "a table of fields", data)
        known = {f.name: f for f in fields(cls)}
        for key in data:
            if key not in known:
                raise fail(str(key), "one of the known fields (" + ", ".join(sorted(known)) + ")")

        values: dict[str, Any] = {}
        for name, spec in _FIELD_SPECS.items():
            if name in data:
                raw = data[name]
            elif defaults is not None:
                values[name] = getattr(defaults, name)
                continue
            elif known[name].default is not MISSING:
                values[name] = known[name].default
                continue
            else:
                raise fail(name, f"a value (the field is required): {spec.describe()}")
            values[name] = spec.parse(raw, lambda allowed, got, n=name: fail(n, allowed, got))

        params = cls(**values)
        _check_consistency(params, fail)
        return params


# ---------------------------------------------------------------------- validation helpers
@dataclass(frozen=True)
class _Spec:
    """How one field is validated: scalar or length-3 vector, with an open/closed range."""

    unit: str
    lower: float
    lower_inclusive: bool
    upper: float = math.inf
    vector: bool = False

    def describe(self) -> str:
        left = "[" if self.lower_inclusive else "("
        right = ")" if math.isinf(self.upper) else "]"
        upper = "inf" if math.isinf(self.upper) else f"{self.upper:g}"
        interval = f"{left}{self.lower:g}, {upper}{right}"
        kind = "a list of 3 finite numbers, each" if self.vector else "a finite number"
        return f"{kind} in {interval} {self.unit}".rstrip()

    def _number(self, raw: object, fail: Any) -> float:
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise fail(self.describe(), raw)
        value = float(raw)
        in_range = (value >= self.lower if self.lower_inclusive else value > self.lower) and (
            value <= self.upper
        )
        if not math.isfinite(value) or not in_range:
            raise fail(self.describe(), raw)
        return value

    def parse(self, raw: object, fail: Any) -> Any:
        if not self.vector:
            return self._number(raw, fail)
        if not isinstance(raw, list | tuple) or len(raw) != 3:
            raise fail(self.describe(), raw)
        x, y, z = (self._number(item, fail) for item in raw)
        return (x, y, z)


_FIELD_SPECS: dict[str, _Spec] = {
    "mass_kg": _Spec("kg", 0.0, False, 1000.0),
    "inertia_kg_m2": _Spec("kg m^2", 0.0, False, 1000.0, vector=True),
    "arm_length_m": _Spec("m", 0.0, False, 10.0),
    "rotor_radius_m": _Spec("m", 0.0, False, 10.0),
    "k_thrust": _Spec("N/(rad/s)^2", 0.0, False, 1.0),
    "k_drag": _Spec("N m/(rad/s)^2", 0.0, False, 1.0),
    "motor_time_constant_s": _Spec("s", 0.0, False, 1.0),
    "rotor_speed_min_rad_s": _Spec("rad/s", 0.0, True, 1.0e5),
    "rotor_speed_max_rad_s": _Spec("rad/s", 0.0, False, 1.0e5),
    "body_drag": _Spec("N/(m/s)", 0.0, True, 100.0, vector=True),
    "attitude_kp": _Spec("1/s^2", 0.0, False, 1.0e6, vector=True),
    "attitude_kd": _Spec("1/s", 0.0, False, 1.0e4, vector=True),
    "effective_diameter_m": _Spec("m", 0.0, False, 100.0),
    "downwash_radius_m": _Spec("m", 0.0, False, 100.0),
    "downwash_half_height_m": _Spec("m", 0.0, False, 100.0),
}


def _check_consistency(params: VehicleParams, fail: Any) -> None:
    """Cross-field checks: a rigid body, able to hover, an envelope around the airframe."""
    ixx, iyy, izz = params.inertia_kg_m2
    if not (ixx + iyy >= izz and iyy + izz >= ixx and izz + ixx >= iyy):
        raise fail(
            "inertia_kg_m2", "principal moments obeying the triangle inequality", [ixx, iyy, izz]
        )
    if 2.0 * params.rotor_radius_m > math.sqrt(2.0) * params.arm_length_m:
        raise fail(
            "rotor_radius_m",
            f"at most sqrt(2)/2 arm_length_m = {params.arm_length_m / math.sqrt(2.0):g} m "
            "(adjacent rotors must not overlap)",
            params.rotor_radius_m,
        )
    if params.rotor_speed_max_rad_s <= params.rotor_speed_min_rad_s:
        raise fail(
            "rotor_speed_max_rad_s",
            f"greater than rotor_speed_min_rad_s = {params.rotor_speed_min_rad_s:g} rad/s",
            params.rotor_speed_max_rad_s,
        )
    hover = params.hover_rotor_speed_rad_s
    if not params.rotor_speed_min_rad_s < hover < params.rotor_speed_max_rad_s:
        raise fail(
            "rotor_speed_max_rad_s",
            f"a speed range containing the hover speed {hover:g} rad/s "
            f"(min {params.rotor_speed_min_rad_s:g}, max {params.rotor_speed_max_rad_s:g})",
            params.rotor_speed_max_rad_s,
        )
    if params.effective_diameter_m < params.physical_diameter_m:
        raise fail(
            "effective_diameter_m",
            f"at least the physical diameter {params.physical_diameter_m:g} m",
            params.effective_diameter_m,
        )
    if params.downwash_half_height_m < params.downwash_radius_m:
        raise fail(
            "downwash_half_height_m",
            f"at least downwash_radius_m = {params.downwash_radius_m:g} m (taller than wide)",
            params.downwash_half_height_m,
        )


def _default_path() -> Any:
    return resources.files("zform.vehicle").joinpath("hummingbird.toml")


def load_vehicle(path: str | Path | None = None) -> VehicleParams:
    """Read and validate a vehicle TOML file (default: the shipped ``hummingbird.toml``).

    Parameters
    ----------
    path : TOML file whose top-level keys are the fields of :class:`VehicleParams`.

    Raises
    ------
    InvalidScenario
        If the file cannot be read or parsed, or a field is missing, unknown or invalid.
    """
    source = _default_path() if path is None else Path(path)
    name = str(source)
    try:
        text = source.read_text(encoding="utf-8")
    except OSError as error:
        raise InvalidScenario(name, "<file>", "a readable TOML file", str(error)) from error
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise InvalidScenario(name, "<toml>", "valid TOML", str(error)) from error
    return VehicleParams.from_mapping(data, name)
