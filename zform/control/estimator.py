"""The agent's state estimate from mocap poses, by filtered differentiation (paper, Sect. V).

"The pose is numerically differentiated to compute the linear and angular velocities of the
robot." :class:`PoseDifferentiator` does exactly that for B robots at once: a first-order low-pass
on the difference quotient of successive poses gives the velocity, and the same filter on the
difference quotient of the velocity estimate gives the acceleration. The filter is discretised
exactly for each (possibly irregular) time step: with ``tau = 1 / (2 pi f_c)``,

    v_k = v_{k-1} + (1 - exp(-dt_k / tau)) ((p_k - p_{k-1}) / dt_k - v_{k-1})

Defaults and why: the mocap gives 150 Hz with ~0.5 mm noise per axis, so the raw difference
quotient has a noise of ``sqrt(2) 0.5e-3 * 150 = 0.11 m/s``. A 10 Hz velocity cut-off
(tau = 16 ms, gain 0.34 at 150 Hz) cuts it to about 0.05 m/s while adding a lag of ~16 ms plus the
half-sample delay of the difference (3.3 ms): at 1 m/s^2 that is ~2 cm/s of velocity error,
small next to the 50 Hz command hold. The acceleration cut-off is 5 Hz (it mostly feeds the
planner's continuity constraints, docs/model.md §3, where smoothness matters more than lag).
Yaw is differentiated the same way after unwrapping the difference to (-pi, pi].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zform.errors import InvalidParameter

__all__ = ["Estimate", "PoseDifferentiator"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Estimate:
    """State estimate of B robots.

    Attributes
    ----------
    position : (B, 3) array, m (the latest measured position).
    velocity : (B, 3) array, m/s.
    acceleration : (B, 3) array, m/s^2.
    yaw : (B,) array, rad, in (-pi, pi] (the latest measured yaw).
    yaw_rate : (B,) array, rad/s.
    time : (B,) array, s, time of the last sample each robot's estimate is based on.
    """

    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    yaw: FloatArray
    yaw_rate: FloatArray
    time: FloatArray


def _wrap(angle: FloatArray) -> FloatArray:
    """Angles to (-pi, pi], rad."""
    result: FloatArray = np.pi - np.mod(np.pi - angle, 2.0 * np.pi)
    return result


def _wrap_one(angle: float) -> float:
    """:func:`_wrap` of one angle (Python's % has numpy's np.mod sign convention)."""
    return math.pi - (math.pi - angle) % (2.0 * math.pi)


class PoseDifferentiator:
    """Filtered finite differences of mocap poses for B robots (it has a memory: a class).

    Parameters
    ----------
    n_robots : B.
    velocity_cutoff_hz : cut-off of the first-order low-pass on the velocity, Hz (default 10).
    acceleration_cutoff_hz : cut-off for the acceleration, Hz (default 5).

    Notes
    -----
    First sample (or after a reset) of a robot: position and yaw are taken, velocity,
    acceleration and yaw rate are zero. A sample whose time is not after the robot's previous
    one (repeated or out of order) is ignored for that robot.
    """

    def __init__(
        self,
        n_robots: int,
        velocity_cutoff_hz: float = 10.0,
        acceleration_cutoff_hz: float = 5.0,
    ) -> None:
        if n_robots < 1:
            raise InvalidParameter(f"n_robots must be >= 1, got {n_robots}")
        for name, value in (
            ("velocity_cutoff_hz", velocity_cutoff_hz),
            ("acceleration_cutoff_hz", acceleration_cutoff_hz),
        ):
            if not math.isfinite(value) or value <= 0:
                raise InvalidParameter(f"{name}: expected finite > 0 Hz, got {value!r}")
        self.n_robots = n_robots
        self.velocity_tau_s = 1.0 / (2.0 * math.pi * velocity_cutoff_hz)
        self.acceleration_tau_s = 1.0 / (2.0 * math.pi * acceleration_cutoff_hz)
        self._initialised = np.zeros(n_robots, dtype=bool)
        self._time = np.full(n_robots, -np.inf)
        self._position = np.zeros((n_robots, 3))
        self._velocity = np.zeros((n_robots, 3))
        self._acceleration = np.zeros((n_robots, 3))
        self._yaw = np.zeros(n_robots)
        self._yaw_rate = np.zeros(n_robots)

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Forget the history of the robots in ``mask`` ((B,) bool; default all)."""
        selected = (
            np.ones(self.n_robots, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        )
        self._initialised &= ~selected
        self._time[selected] = -np.inf

    def estimate(self) -> Estimate:
        """The current estimate (copies)."""
        return Estimate(
            position=self._position.copy(),
            velocity=self._velocity.copy(),
            acceleration=self._acceleration.copy(),
            yaw=self._yaw.copy(),
            yaw_rate=self._yaw_rate.copy(),
            time=self._time.copy(),
        )

    def update(
        self,
        pose_position: ArrayLike,
        yaw: ArrayLike,
        time: ArrayLike,
        reset: ArrayLike | None = None,
    ) -> Estimate:
        """Feed one pose per robot and return the new estimate.

        Parameters
        ----------
        pose_position : (B, 3) array, m.
        yaw : (B,) array, rad.
        time : scalar or (B,) array, s, measurement time.
        reset : (B,) bool array; those robots restart as on their first sample.

        Returns
        -------
        Estimate
        """
        position = np.asarray(pose_position, dtype=np.float64)
        heading = np.asarray(yaw, dtype=np.float64)
        if position.shape != (self.n_robots, 3) or heading.shape != (self.n_robots,):
            raise InvalidParameter(
                f"expected positions {(self.n_robots, 3)} and yaw {(self.n_robots,)}, "
                f"got {position.shape} and {heading.shape}"
            )
        if self.n_robots == 1 and reset is None and isinstance(time, float):
            # An agent's own robot at 150 Hz: no arrays for the time (see _update_one).
            return self._update_one(position[0].tolist(), float(heading[0]), time)
        now = np.broadcast_to(np.asarray(time, dtype=np.float64), (self.n_robots,))
        if reset is not None:
            self.reset(reset)
        if self.n_robots == 1:
            return self._update_one(position[0].tolist(), float(heading[0]), float(now[0]))
        fresh = ~self._initialised
        dt = now - self._time
        valid = self._initialised & (dt > 0)
        safe_dt = np.where(valid, dt, 1.0)

        velocity_raw = (position - self._position) / safe_dt[:, None]
        gain_v = np.where(valid, -np.expm1(-safe_dt / self.velocity_tau_s), 0.0)
        velocity = self._velocity + gain_v[:, None] * (velocity_raw - self._velocity)
        acceleration_raw = (velocity - self._velocity) / safe_dt[:, None]
        gain_a = np.where(valid, -np.expm1(-safe_dt / self.acceleration_tau_s), 0.0)
        acceleration = self._acceleration + gain_a[:, None] * (
            acceleration_raw - self._acceleration
        )
        yaw_rate_raw = _wrap(heading - self._yaw) / safe_dt
        yaw_rate = self._yaw_rate + gain_v * (yaw_rate_raw - self._yaw_rate)

        take = valid | fresh  # rows whose sample is accepted
        self._position = np.where(take[:, None], position, self._position)
        self._yaw = np.where(take, _wrap(heading), self._yaw)
        self._time = np.where(take, now, self._time)
        self._velocity = np.where(fresh[:, None], 0.0, velocity)
        self._acceleration = np.where(fresh[:, None], 0.0, acceleration)
        self._yaw_rate = np.where(fresh, 0.0, yaw_rate)
        self._initialised |= fresh
        return self.estimate()

    def _update_one(self, position: list[float], heading: float, now: float) -> Estimate:
        """:meth:`update` for one robot, the same operations on Python floats.

        Why: an agent process estimates one robot at 150 Hz on its latency-critical path,
        where numpy's per-call overhead was the whole cost. tests/test_control.py checks both
        paths agree to 1e-12 over long irregular pose streams with repeats and resets.
        """
        initialised = bool(self._initialised[0])
        fresh = not initialised
        last_time = float(self._time[0])
        dt = now - last_time
        valid = initialised and dt > 0
        p_old = self._position[0].tolist()
        v_old = self._velocity[0].tolist()
        a_old = self._acceleration[0].tolist()
        yaw_old, yaw_rate_old = float(self._yaw[0]), float(self._yaw_rate[0])
        if valid:
            gain_v = -math.expm1(-dt / self.velocity_tau_s)
            gain_a = -math.expm1(-dt / self.acceleration_tau_s)
            velocity = [
                v_old[i] + gain_v * ((position[i] - p_old[i]) / dt - v_old[i]) for i in range(3)
            ]
            acceleration = [
                a_old[i] + gain_a * ((velocity[i] - v_old[i]) / dt - a_old[i]) for i in range(3)
            ]
            yaw_rate = yaw_rate_old + gain_v * (_wrap_one(heading - yaw_old) / dt - yaw_rate_old)
        else:  # ignored sample (not after the previous one) or the first one
            velocity, acceleration, yaw_rate = v_old, a_old, yaw_rate_old
        if valid or fresh:
            self._position = np.array([position])
            self._yaw = np.array([_wrap_one(heading)])
            self._time = np.array([now])
        if fresh:
            velocity, acceleration, yaw_rate = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.0
        self._velocity = np.array([velocity])
        self._acceleration = np.array([acceleration])
        self._yaw_rate = np.array([yaw_rate])
        self._initialised = np.array([True])
        return self.estimate()
