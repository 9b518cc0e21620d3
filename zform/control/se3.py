"""Geometric position controller on SE(3) (Lee, Leok & McClamroch 2010) with flatness feed-forward.

The plan gives position, velocity, acceleration and jerk (and yaw, yaw rate); the controller turns
the estimate and the plan into the :class:`~zform.vehicle.quadrotor.AttitudeCommand` the onboard
firmware executes (paper Sect. II-A: "the required inputs ... interpreted by the attitude and
body-fixed thrust controllers operating on each robot"):

    F   = -k_x e_x - k_v e_v + m g e3 + m a_ref (+ R D R^T v_ref, the body drag at v_ref)
    T   = F . R e3                    (collective thrust, clipped to what 4 rotors give)
    R_d = [b1d, b2d, b3d],  b3d = F / |F|,  b2d = b3d x b1c / |b3d x b1c|,
          b1c = (cos psi, sin psi, 0)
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
from zform.vehicle.quadrotor import AttitudeCommand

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
    if np.shape(attitude)[0] == 1:
        return _position_control_one(
            estimate_position,
            estimate_velocity,
            attitude,
            reference_position,
            reference_velocity,
            reference_acceleration,
            reference_jerk,
            reference_yaw,
            reference_yaw_rate,
            params,
            gains,
        )
    mass = params.mass_kg
    # component-major views (3, B): every operation below loops over the B robots contiguously
    x = np.asarray(estimate_position, dtype=float).T
    v = np.asarray(estimate_velocity, dtype=float).T
    v_ref = np.asarray(reference_velocity, dtype=float).T
    jerk = np.asarray(reference_jerk, dtype=float).T
    yaw = np.asarray(reference_yaw, dtype=float)
    yaw_rate = np.asarray(reference_yaw_rate, dtype=float)
    axes = _body_axes(np.asarray(attitude, dtype=float))  # (3 axes, 3 components, B)

    force = (
        np.asarray(gains.kx)[:, None] * (np.asarray(reference_position, dtype=float).T - x)
        + np.asarray(gains.kv)[:, None] * (v_ref - v)
        + mass * np.asarray(reference_acceleration, dtype=float).T
    )
    force[2] += mass * GRAVITY_M_S2
    if gains.drag_compensation:  # + R D R^T v_ref = sum_k d_k (b_k . v_ref) b_k
        for k, drag in enumerate(params.body_drag):
            if drag != 0.0:
                force += (drag * np.einsum("ib,ib->b", axes[k], v_ref)) * axes[k]

    # limits: keep a minimum upward force and a maximum tilt of the force from the vertical
    np.maximum(force[2], gains.min_vertical_force_fraction * params.weight_n, out=force[2])
    horizontal = np.sqrt(force[0] ** 2 + force[1] ** 2)
    allowed = force[2] * math.tan(gains.max_tilt_rad)
    shrink = np.where(horizontal > allowed, allowed / np.maximum(horizontal, 1e-300), 1.0)
    force[:2] *= shrink

    thrust = np.clip(
        np.einsum("ib,ib->b", force, axes[2]), params.min_thrust_n, params.max_thrust_n
    )  # F . R e3
    force_norm = np.sqrt(np.einsum("ib,ib->b", force, force))
    b3 = force / force_norm

    # R_d = R_z(psi) R_x(phi) R_y(theta) is exactly the construction b2 ∝ b3 x b1c above
    # (its b2 = R_z (0, cos phi, sin phi) is orthogonal to b1c); with b3 = R_z (sin theta,
    # -sin phi cos theta, cos phi cos theta) the angles follow from b3 in the heading frame.
    # The tilt limit keeps b3_z >= cos(max_tilt) > 0, so |phi|, |theta| < pi/2.
    cos_yaw, sin_yaw = np.cos(yaw), np.sin(yaw)
    sin_theta = cos_yaw * b3[0] + sin_yaw * b3[1]
    cos_theta = np.sqrt(np.maximum(1.0 - sin_theta**2, 0.0))
    sin_phi = (sin_yaw * b3[0] - cos_yaw * b3[1]) / cos_theta
    cos_phi = b3[2] / cos_theta
    c_phi = np.sqrt(0.5 * (1.0 + cos_phi))  # half angles
    s_phi = sin_phi / (2.0 * c_phi)
    c_theta = np.sqrt(0.5 * (1.0 + cos_theta))
    s_theta = sin_theta / (2.0 * c_theta)
    c_yaw, s_yaw = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    tilt_w, tilt_x = c_phi * c_theta, s_phi * c_theta  # q_x(phi) ⊗ q_y(theta)
    tilt_y, tilt_z = c_phi * s_theta, s_phi * s_theta
    q_desired = np.stack(  # q_z(psi) ⊗ tilt
        [
            c_yaw * tilt_w - s_yaw * tilt_z,
            c_yaw * tilt_x - s_yaw * tilt_y,
            c_yaw * tilt_y + s_yaw * tilt_x,
            c_yaw * tilt_z + s_yaw * tilt_w,
        ],
        axis=1,
    )
    # desired body axes b1 = R_z (cos theta, sin phi sin theta, -cos phi sin theta), b2 as above
    u0, u1 = cos_theta, sin_phi * sin_theta
    b1 = (cos_yaw * u0 - sin_yaw * u1, sin_yaw * u0 + cos_yaw * u1, -cos_phi * sin_theta)
    b2 = (-sin_yaw * cos_phi, cos_yaw * cos_phi, sin_phi)

    # flatness feed-forward (Mellinger & Kumar 2011): body rate from jerk and yaw rate
    h = (mass / force_norm) * (jerk - np.einsum("ib,ib->b", b3, jerk) * b3)
    rate = np.empty((yaw.shape[0], 3), order="F")
    rate[:, 0] = -(h[0] * b2[0] + h[1] * b2[1] + h[2] * b2[2])
    rate[:, 1] = h[0] * b1[0] + h[1] * b1[1] + h[2] * b1[2]
    rate[:, 2] = yaw_rate * b3[2]
    return AttitudeCommand(thrust_n=thrust, attitude=q_desired, angular_velocity=rate)


def _position_control_one(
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
    gains: PositionGains,
) -> AttitudeCommand:
    """:func:`position_control` for one robot, the same operations on Python floats.

    Why: an agent process controls one robot at mocap rate, and for one robot numpy's per-call
    overhead (about 80 calls) was the whole cost of a command, on the latency-critical path.
    It follows :func:`position_control` line by line, in the same order;
    tests/test_control.py checks both agree to 1e-12 on random states and references.
    """

    def row(a: ArrayLike) -> list[float]:
        out: list[float] = np.asarray(a, dtype=float).reshape(-1).tolist()
        return out

    mass = params.mass_kg
    x, v, v_ref = row(estimate_position), row(estimate_velocity), row(reference_velocity)
    r, acc, jerk = row(reference_position), row(reference_acceleration), row(reference_jerk)
    (yaw,) = row(reference_yaw)
    (yaw_rate,) = row(reference_yaw_rate)
    w, qx, qy, qz = row(attitude)
    ww, xx, yy, zz = w * w, qx * qx, qy * qy, qz * qz
    xy, xz, yz, wx, wy, wz = qx * qy, qx * qz, qy * qz, w * qx, w * qy, w * qz
    axes = (
        (ww + xx - yy - zz, 2 * (xy + wz), 2 * (xz - wy)),
        (2 * (xy - wz), ww - xx + yy - zz, 2 * (yz + wx)),
        (2 * (xz + wy), 2 * (yz - wx), ww - xx - yy + zz),
    )
    force = [
        gains.kx[i] * (r[i] - x[i]) + gains.kv[i] * (v_ref[i] - v[i]) + mass * acc[i]
        for i in range(3)
    ]
    force[2] += mass * GRAVITY_M_S2
    if gains.drag_compensation:
        for k, drag in enumerate(params.body_drag):
            if drag != 0.0:
                ax = axes[k]
                along = drag * (ax[0] * v_ref[0] + ax[1] * v_ref[1] + ax[2] * v_ref[2])
                force = [force[i] + along * ax[i] for i in range(3)]

    force[2] = max(force[2], gains.min_vertical_force_fraction * params.weight_n)
    horizontal = math.sqrt(force[0] ** 2 + force[1] ** 2)
    allowed = force[2] * math.tan(gains.max_tilt_rad)
    shrink = allowed / max(horizontal, 1e-300) if horizontal > allowed else 1.0
    force[0] *= shrink
    force[1] *= shrink

    z_axis = axes[2]
    along_z = force[0] * z_axis[0] + force[1] * z_axis[1] + force[2] * z_axis[2]
    thrust = min(max(along_z, params.min_thrust_n), params.max_thrust_n)
    force_norm = math.sqrt(force[0] * force[0] + force[1] * force[1] + force[2] * force[2])
    b3 = (force[0] / force_norm, force[1] / force_norm, force[2] / force_norm)

    cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
    sin_theta = cos_yaw * b3[0] + sin_yaw * b3[1]
    cos_theta = math.sqrt(max(1.0 - sin_theta**2, 0.0))
    sin_phi = (sin_yaw * b3[0] - cos_yaw * b3[1]) / cos_theta
    cos_phi = b3[2] / cos_theta
    c_phi = math.sqrt(0.5 * (1.0 + cos_phi))
    s_phi = sin_phi / (2.0 * c_phi)
    c_theta = math.sqrt(0.5 * (1.0 + cos_theta))
    s_theta = sin_theta / (2.0 * c_theta)
    c_yaw, s_yaw = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    tilt_w, tilt_x = c_phi * c_theta, s_phi * c_theta
    tilt_y, tilt_z = c_phi * s_theta, s_phi * s_theta
    q_desired = [
        c_yaw * tilt_w - s_yaw * tilt_z,
        c_yaw * tilt_x - s_yaw * tilt_y,
        c_yaw * tilt_y + s_yaw * tilt_x,
        c_yaw * tilt_z + s_yaw * tilt_w,
    ]
    u0, u1 = cos_theta, sin_phi * sin_theta
    b1 = (cos_yaw * u0 - sin_yaw * u1, sin_yaw * u0 + cos_yaw * u1, -cos_phi * sin_theta)
    b2 = (-sin_yaw * cos_phi, cos_yaw * cos_phi, sin_phi)

    along_jerk = b3[0] * jerk[0] + b3[1] * jerk[1] + b3[2] * jerk[2]
    scale = mass / force_norm
    h = [scale * (jerk[i] - along_jerk * b3[i]) for i in range(3)]
    rate = [
        -(h[0] * b2[0] + h[1] * b2[1] + h[2] * b2[2]),
        h[0] * b1[0] + h[1] * b1[1] + h[2] * b1[2],
        yaw_rate * b3[2],
    ]
    return AttitudeCommand(
        thrust_n=np.array([thrust]),
        attitude=np.array([q_desired]),
        angular_velocity=np.array([rate]),
    )


def _body_axes(q: FloatArray) -> FloatArray:
    """(B, 4) quaternions -> (3, 3, B): ``axes[k]`` is body axis k in the world, (3, B)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    ww, xx, yy, zz = w * w, x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    return np.array(
        [
            [ww + xx - yy - zz, 2 * (xy + wz), 2 * (xz - wy)],
            [2 * (xy - wz), ww - xx + yy - zz, 2 * (yz + wx)],
            [2 * (xz + wy), 2 * (yz - wx), ww - xx - yy + zz],
        ]
    )
