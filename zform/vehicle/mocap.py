"""Motion-capture-like pose output (the paper's VICON at 150 Hz, Sect. V), batched.

:func:`measure` turns the true :class:`~zform.vehicle.quadrotor.VehicleState` into a noisy
:class:`Pose`; :class:`LatencyBuffer` delays poses by a fixed latency. Deciding *when* to sample
(every ``1 / rate_hz`` seconds) is the caller's loop; :attr:`MocapConfig.period_s` gives the period.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from zform.errors import InvalidParameter
from zform.vehicle.quadrotor import (
    VehicleState,
    quaternion_from_rotation_vector,
    quaternion_multiply,
)

__all__ = ["LatencyBuffer", "MocapConfig", "Pose", "measure"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class MocapConfig:
    """Motion-capture model.

    Attributes
    ----------
    rate_hz : pose rate, Hz (150 in the paper), > 0.
    position_noise_m : standard deviation of the white position noise on each axis, m, >= 0.
    yaw_noise_rad : standard deviation, rad, >= 0, of each component of a small random rotation
        vector applied in the body frame (so it perturbs yaw, and roll and pitch alike).
    latency_s : transport delay applied by :class:`LatencyBuffer`, s, >= 0.
    """

    rate_hz: float = 150.0
    position_noise_m: float = 0.0005
    yaw_noise_rad: float = 0.002
    latency_s: float = 0.0

    def __post_init__(self) -> None:
        checks = {
            "rate_hz": (self.rate_hz, False),
            "position_noise_m": (self.position_noise_m, True),
            "yaw_noise_rad": (self.yaw_noise_rad, True),
            "latency_s": (self.latency_s, True),
        }
        for name, (value, zero_ok) in checks.items():
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InvalidParameter(f"MocapConfig.{name}: expected a number, got {value!r}")
            if not math.isfinite(value) or value < 0 or (value == 0 and not zero_ok):
                bound = ">= 0" if zero_ok else "> 0"
                raise InvalidParameter(
                    f"MocapConfig.{name}: expected finite {bound}, got {value!r}"
                )

    @property
    def period_s(self) -> float:
        """Sampling period ``1 / rate_hz``, s."""
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class Pose:
    """A batch of measured poses taken at one instant.

    Attributes
    ----------
    position : (B, 3) array, m, world frame.
    attitude : (B, 4) array, unit quaternion [w, x, y, z], body to world.
    time : measurement time, s (when the pose was true, not when it is delivered).
    """

    position: FloatArray
    attitude: FloatArray
    time: float


def measure(
    state: VehicleState, time: float, config: MocapConfig, rng: np.random.Generator
) -> Pose:
    """Noisy pose of every vehicle at ``time``.

    Parameters
    ----------
    state : true vehicle state, B vehicles.
    time : s.
    config : noise model.
    rng : random generator (the only source of randomness, for reproducible runs).

    Returns
    -------
    Pose
        ``position + N(0, sigma_p^2 I)`` and ``attitude ⊗ exp(delta / 2)`` with
        ``delta ~ N(0, sigma_r^2 I)`` a body-frame rotation vector.
    """
    batch = state.batch_size
    position = np.array(state.position, dtype=np.float64)
    attitude = np.array(state.attitude, dtype=np.float64)
    if config.position_noise_m > 0:
        position += rng.normal(0.0, config.position_noise_m, size=(batch, 3))
    if config.yaw_noise_rad > 0:
        delta = rng.normal(0.0, config.yaw_noise_rad, size=(batch, 3))
        attitude = quaternion_multiply(attitude, quaternion_from_rotation_vector(delta))
        attitude /= np.linalg.norm(attitude, axis=1, keepdims=True)
    return Pose(position=position, attitude=attitude, time=float(time))


class LatencyBuffer:
    """Delays poses by ``latency_s``: a ring of the most recent poses.

    :meth:`push` stores a pose; :meth:`latest` returns the newest pose whose measurement time is
    at least ``latency_s`` old at the query time, or ``None`` if there is none yet. The ring holds
    ``ceil(latency_s * rate_hz) + 2`` poses, enough for poses pushed at the configured rate; the
    oldest pose is dropped when it is full.

    Parameters
    ----------
    config : mocap configuration (latency and rate).
    """

    def __init__(self, config: MocapConfig) -> None:
        self.latency_s = config.latency_s
        self.capacity = math.ceil(config.latency_s * config.rate_hz) + 2
        self._poses: deque[Pose] = deque(maxlen=self.capacity)
        self._delivered: Pose | None = None

    def push(self, pose: Pose) -> None:
        """Store a new pose (times must not decrease)."""
        if self._poses and pose.time < self._poses[-1].time:
            raise InvalidParameter(
                f"pose time {pose.time} is older than the last pushed {self._poses[-1].time}"
            )
        self._poses.append(pose)

    def latest(self, time: float) -> Pose | None:
        """Newest pose with ``pose.time + latency_s <= time``, s; ``None`` before the first."""
        # small tolerance so a pose is due exactly at time + latency despite float sums
        due = time - self.latency_s + 1e-12
        while self._poses and self._poses[0].time <= due:
            self._delivered = self._poses.popleft()
        return self._delivered

    def __len__(self) -> int:
        """Number of poses waiting (pushed and not yet due)."""
        return len(self._poses)
