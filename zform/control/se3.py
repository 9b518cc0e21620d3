"""Geometric position controller on SE(3) (Lee, Leok & McClamroch 2010) with flatness feed-forward.

The plan gives position, velocity, acceleration and jerk (and yaw, yaw rate); the controller turns
the estimate and the plan into the :class:`~zform.vehicle.quadrotor.AttitudeCommand` the onboard
firmware executes (paper Sect. II-A: "the required inputs ... interpreted by the attitude and
body-fixed thrust controllers operating on each robot"):

    F   = -k_x e_x - k_v e_v + m g e3 + m a_ref (+ R D R^T v_ref, the body drag at v_ref)
    T   = F . R e3                    (collective thrust, clipped to what 4 rotors give)
    R_d = [b1d, b2d, b3d],  b3d = F / |F|,  b2d = b3d x b1c / |b3d x b1c|,  b1c = (cos psi, sin psi, 0)
    W_d = (-h . b2d, h . b1d, psi' e3 . b3d),  h = m / |F| (j_ref - (b3d . j_ref) b3d)

The last line is the differential-flatness map of Mellinger & Kumar (ICRA 2011) from jerk and yaw
rate to the body rate, evaluated in the desired frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zform.errors import InvalidParameter
from zform.vehicle.params import GRAVITY_M_S2, VehicleParams
from zform.vehicle.quadrotor import (
    AttitudeCommand,
    quaternion_to_rotation_matrix,
    rotation_matrix_to_quaternion,
)

__all__ = ["PositionGains", "position_control"]

FloatArray = NDArray[np.float64]
Vector3 = tuple[float, float, float]


@dataclass(frozen=True)
class PositionGains:
    """Gains and limits of the position controller.

    Attributes
    ----------
    kx : position gains along world x, y, z, N/m.
    kv : velocity gains along world x, y, z, N/(m/s).
    max_tilt_rad : largest angle between the commanded force and the vertical, rad, in (0, pi/2).
    min_vertical_force_fraction : the commanded force keeps at least this fraction of m g
        upwards, in (0, 1], so large errors cannot command a dive.
    drag_compensation : add the body drag at the reference velocity to the feed-forward.

    Notes
    -----
    Defaults for the Hummingbird (m = 0.5 kg): the closed loop per axis is
    ``m e'' + k_v e' + k_x e = 0``, so ``k_x = m wn^2`` and ``k_v = 2 zeta m wn``. Horizontal
    wn = 4 rad/s, vertical wn = 5 rad/s, zeta = 0.9: an order of magnitude below the attitude loop
    (30 rad/s), so the inner loop looks instantaneous, and slow enough that the ~30-50 ms of
    effective delay (50 Hz zero-order hold, estimator lag) costs under 15 degrees of phase.
    """

    kx: Vector3 = (8.0, 8.0, 12.5)
    kv: Vector3 = (3.6, 3.6, 4.5)
    max_tilt_rad: float = 0.6
    min_vertical_force_fraction: float = 0.25
    drag_compensation: bool = True

    def __post_init__(self) -> None:
        for name in ("kx", "kv"):
            value = getattr(self, name)
            if len(value) != 3 or not all(math.isfinite(g) and g > 0 for g in value):
                raise InvalidParameter(f"PositionGains.{name}: expected 3 finite gains > 0")
        if not 0 < self.max_tilt_rad < math.pi / 2:
            raise InvalidParameter(
                f"PositionGains.max_tilt_rad: expected (0, pi/2), got {self.max_tilt_rad}"
            )
        if not 0 < self.min_vertical_force_fraction <= 1:
            raise InvalidParameter(
                "PositionGains.min_vertical_force_fraction: expected (0, 1], "
                f"got {self.min_vertical_force_fraction}"
            )

    @classmethod
    def from_bandwidth(
        cls,
        mass_kg: float,
        natural_frequency_rad_s: Vector3 = (4.0, 4.0, 5.0),
        damping: float = 0.9,
        **limits: float | bool,
    ) -> PositionGains:
        """Gains ``k_x = m wn^2``, ``k_v = 2 zeta m wn`` per axis (other fields by keyword)."""
        wn = np.asarray(natural_frequency_rad_s, dtype=float)
        kx = mass_kg * wn**2
        kv = 2.0 * damping * mass_kg * wn
        return cls(
            kx=(float(kx[0]), float(kx[1]), float(kx[2])),
            kv=(float(kv[0]), float(kv[1]), float(kv[2])),
            **limits,  # type: ignore[arg-type]
        )


def _unit(vectors: FloatArray) -> FloatArray:
    result: FloatArray = vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)
    return result


def position_control(
    estimate_position: ArrayLike,
    estimate_velocity: ArrayLike,
    attitude: ArrayLike,
    reference_position: ArrayLike,
    reference_velocity: ArrayLike,
    reference_acceleration: ArrayLike,
    reference_jerk: ArrayLike,
    reference_yaw: ArrayLike,
    reference_yaw_rate: ArrayLike,
    params: VehicleParams,
    gains: PositionGains | None = None,
) -> AttitudeCommand:
    """Attitude command that tracks a flat-output reference, for B robots.

    Parameters
    ----------
    estimate_position, estimate_velocity : (B, 3) arrays, m and m/s, world.
    attitude : (B, 4) array, current (measured) attitude quaternion.
    reference_position, reference_velocity, reference_acceleration, reference_jerk :
        (B, 3) arrays, m, m/s, m/s^2, m/s^3, world.
    reference_yaw, reference_yaw_rate : (B,) arrays, rad and rad/s.
    params : vehicle parameters (mass, thrust limits, body drag).
    gains : default :class:`PositionGains`.

    Returns
    -------
    AttitudeCommand
        Thrust in ``[params.min_thrust_n, params.max_thrust_n]``, desired attitude and body rate.
    """
    gains = PositionGains() if gains is None else gains
    mass = params.mass_kg
    x = np.asarray(estimate_position, dtype=float)
    v = np.asarray(estimate_velocity, dtype=float)
    q = np.asarray(attitude, dtype=float)
    v_ref = np.asarray(reference_velocity, dtype=float)
    jerk = np.asarray(reference_jerk, dtype=float)
    yaw = np.asarray(reference_yaw, dtype=float)
    yaw_rate = np.asarray(reference_yaw_rate, dtype=float)

    rotation = quaternion_to_rotation_matrix(q)  # (B, 3, 3)
    error_x = x - np.asarray(reference_position, dtype=float)
    error_v = v - v_ref
    force = (
        -np.asarray(gains.kx) * error_x
        - np.asarray(gains.kv) * error_v
        + mass * np.asarray(reference_acceleration, dtype=float)
    )
    force[:, 2] += mass * GRAVITY_M_S2
    if gains.drag_compensation:
        v_ref_body = np.einsum("bji,bj->bi", rotation, v_ref)
        force += np.einsum("bij,bj->bi", rotation, np.asarray(params.body_drag) * v_ref_body)

    # limits: keep a minimum upward force and a maximum tilt of the force from the vertical
    force[:, 2] = np.maximum(force[:, 2], gains.min_vertical_force_fraction * params.weight_n)
    horizontal = np.linalg.norm(force[:, :2], axis=1)
    allowed = force[:, 2] * math.tan(gains.max_tilt_rad)
    shrink = np.where(horizontal > allowed, allowed / np.maximum(horizontal, 1e-300), 1.0)
    force[:, :2] *= shrink[:, None]

    thrust = np.einsum("bi,bi->b", force, rotation[:, :, 2])  # F . R e3
    thrust = np.clip(thrust, params.min_thrust_n, params.max_thrust_n)

    force_norm = np.linalg.norm(force, axis=1)
    b3 = force / force_norm[:, None]
    heading = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
    b2 = _unit(np.cross(b3, heading))  # |b3 x b1c| > 0 because the tilt is below pi/2
    b1 = np.cross(b2, b3)
    desired = np.stack([b1, b2, b3], axis=2)  # columns are the body axes in the world
    q_desired = np.ascontiguousarray(rotation_matrix_to_quaternion(desired))

    # flatness feed-forward (Mellinger & Kumar 2011): body rate from jerk and yaw rate
    h = (mass / force_norm)[:, None] * (jerk - np.einsum("bi,bi->b", b3, jerk)[:, None] * b3)
    rate = np.empty((x.shape[0], 3), order="F")
    rate[:, 0] = -np.einsum("bi,bi->b", h, b2)
    rate[:, 1] = np.einsum("bi,bi->b", h, b1)
    rate[:, 2] = yaw_rate * b3[:, 2]
    return AttitudeCommand(thrust_n=np.ascontiguousarray(thrust), attitude=q_desired, angular_velocity=rate)
