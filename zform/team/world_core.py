"""The world logic: vehicle physics, onboard failsafe, mocap and safety monitoring.

:class:`WorldBatch` integrates every vehicle at the physics rate (1 kHz), holding the latest
command each vehicle received (zero-order hold, as the radio link delivers them at 50 Hz).
The in-process simulator runs all vehicles of all trials in one batch; the world process runs
one team. Both use these methods.

Onboard failsafe (the robot's firmware, not the agent): when a vehicle has received no command
for ``command_timeout_s``, it levels and holds altitude for ``failsafe_hover_s``, then
descends at ``failsafe_descent_mps`` until it touches the ground, where its rotors stop. It
stays in collision checks until landed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from zform.vehicle import compiled
from zform.vehicle.model import saturation_tally
from zform.vehicle.params import VehicleParams
from zform.vehicle.quadrotor import (
    AttitudeCommand,
    VehicleState,
    hover_state,
    step,
    step_numpy,
)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

GRAVITY = 9.81

FAILSAFE_NONE = 0
FAILSAFE_HOVER = 1
FAILSAFE_DESCEND = 2
FAILSAFE_LANDED = 3
FAILSAFE_STATES: tuple[str, ...] = ("off", "hover", "descend", "landed")
"""The name of each failsafe state, by its number (the world's log and report)."""


@dataclass(frozen=True)
class FailsafeConfig:
    command_timeout_s: float = 0.25
    # A short level-off, then a brisk descent: a dead robot must leave the formation's plane
    # quickly (0.54 m below it about 0.8 s after its last command), since the live robots,
    # following the group trajectory, may come its way; the robots near it hold their shape
    # until it has landed (zform.team.agent_core), so its descent time is their delay.
    hover_s: float = 0.2
    descent_mps: float = 1.5
    velocity_gain: float = 2.0  # 1/s, onboard velocity hold (IMU + baro)


class WorldBatch:
    """All vehicles of one or many teams.

    Parameters
    ----------
    params : VehicleParams
    positions : (B, 3) m — initial hover positions
    yaw : (B,) rad
    dt : physics step, s
    use_compiled : the 1 kHz tick in the numba kernel (zform.vehicle.compiled) when numba
        imports; False: numpy calls per tick, the reference the kernel is tested against
    """

    def __init__(
        self,
        params: VehicleParams,
        positions: FloatArray,
        yaw: FloatArray | None = None,
        *,
        dt: float = 1e-3,
        failsafe: FailsafeConfig | None = None,
        start_time: float = 0.0,
        use_compiled: bool = True,
    ) -> None:
        self.params = params
        self.dt = dt
        self.failsafe_config = failsafe or FailsafeConfig()
        self.state: VehicleState = hover_state(np.asarray(positions, dtype=float), params, yaw=yaw)
        b = self.state.position.shape[0]
        self.size = b
        hover_thrust = params.mass_kg * GRAVITY
        self.command = AttitudeCommand(
            thrust_n=np.full(b, hover_thrust),
            attitude=self.state.attitude.copy(),
            angular_velocity=np.zeros((b, 3)),
        )
        self.last_command_time = np.full(b, start_time)
        self.failsafe = np.zeros(b, dtype=np.int64)
        self.failsafe_since = np.zeros(b)
        self.time = start_time
        # Per vehicle: ticks its mixer desaturated, the current and the longest run of them
        # (zform.vehicle.model.saturation_tally); counted only, never fed back.
        self.saturation = saturation_tally(b)
        if use_compiled:
            compiled.warm_up(params, dt)  # before any clock runs (once per process)
        # The numba kernel when asked for and it compiled here; else numpy calls per tick.
        self.compiled = use_compiled and compiled.AVAILABLE

    def apply(self, command: AttitudeCommand, mask: BoolArray | None = None) -> None:
        """A command arrives for the vehicles in ``mask`` (all if None)."""
        if mask is None:
            mask = np.ones(self.size, dtype=bool)
        ok = mask & (self.failsafe != FAILSAFE_LANDED)
        self.command = AttitudeCommand(
            thrust_n=np.where(ok, command.thrust_n, self.command.thrust_n),
            attitude=np.where(ok[:, None], command.attitude, self.command.attitude),
            angular_velocity=np.where(
                ok[:, None], command.angular_velocity, self.command.angular_velocity
            ),
        )
        self.last_command_time = np.where(ok, self.time, self.last_command_time)
        # A command ends a hover failsafe (the link came back); a descent is final.
        self.failsafe = np.where(
            ok & (self.failsafe == FAILSAFE_HOVER), FAILSAFE_NONE, self.failsafe
        )

    def _failsafe_command(self, active: BoolArray) -> AttitudeCommand:
        cfg = self.failsafe_config
        p = self.params
        v = self.state.velocity
        vz_target = np.where(self.failsafe == FAILSAFE_DESCEND, -cfg.descent_mps, 0.0)
        # Level attitude with yaw kept; tilt slightly against horizontal velocity.
        acc = np.zeros((self.size, 3))
        acc[:, :2] = -cfg.velocity_gain * v[:, :2]
        # Feed-forward of the body drag at the target descent rate, so the vehicle really
        # descends at descent_mps (drag is linear in velocity, params.body_drag).
        drag_z = float(np.asarray(p.body_drag)[2]) / p.mass_kg
        acc[:, 2] = GRAVITY + cfg.velocity_gain * (vz_target - v[:, 2]) + drag_z * vz_target
        acc[:, :2] = np.clip(acc[:, :2], -2.0, 2.0)
        thrust = p.mass_kg * np.linalg.norm(acc, axis=1)
        zb = acc / np.linalg.norm(acc, axis=1, keepdims=True)
        q = self.state.attitude
        w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
        yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        att = _attitude_from_z_and_yaw(zb, yaw)
        landed = self.failsafe == FAILSAFE_LANDED
        thrust = np.where(landed, 0.0, thrust)
        return AttitudeCommand(
            thrust_n=np.where(active, thrust, self.command.thrust_n),
            attitude=np.where(active[:, None], att, self.command.attitude),
            angular_velocity=np.where(active[:, None], 0.0, self.command.angular_velocity),
        )

    def step(self, n_steps: int = 1) -> None:
        """Advance physics by ``n_steps`` fixed steps of ``dt``."""
        self.advance(n_steps)

    def advance(self, n_steps: int) -> tuple[FloatArray, BoolArray]:
        """Advance physics by ``n_steps`` fixed steps of ``dt``.

        Returns
        -------
        (ndarray, ndarray)
            Positions (n_steps, B, 3) m and the not-landed flags (n_steps, B) before each step:
            what the safety monitor checks at every physics step.
        """
        if n_steps > 0 and self.compiled and self._failsafe_quiet(n_steps):
            # No vehicle is or goes into failsafe during these steps: the held commands are
            # the inputs of every step, so all of them run in one compiled call.
            flying = np.broadcast_to(~self.landed, (n_steps, self.size))
            self.state, positions = compiled.step_held(
                self.state, self.command, self.params, self.dt, n_steps, self.saturation
            )
            for _ in range(n_steps):  # the same float sum of dt as the per-step loop
                self.time += self.dt
            return positions, flying
        positions = np.empty((n_steps, self.size, 3))
        flying_steps = np.empty((n_steps, self.size), dtype=bool)
        for k in range(n_steps):
            positions[k] = self.state.position
            flying_steps[k] = ~self.landed
            self._step_with_failsafe()
        return positions, flying_steps

    def _failsafe_quiet(self, n_steps: int) -> bool:
        """No failsafe is active, and none starts within the next ``n_steps`` steps."""
        if self.failsafe.any():
            return False
        last_start = self.time
        for _ in range(n_steps - 1):
            last_start += self.dt
        return (
            last_start - float(self.last_command_time.min())
            <= self.failsafe_config.command_timeout_s
        )

    def _step_with_failsafe(self) -> None:
        """One physics step, the onboard failsafe (its commands computed each step) first."""
        cfg = self.failsafe_config
        # Scalar pre-checks first: at 1 kHz the array tests cost more than the step's
        # arithmetic for a handful of vehicles, and they are almost always false.
        if self.time - float(self.last_command_time.min()) > cfg.command_timeout_s:
            stale = (self.time - self.last_command_time) > cfg.command_timeout_s
            enter = stale & (self.failsafe == FAILSAFE_NONE)
            if np.any(enter):
                self.failsafe = np.where(enter, FAILSAFE_HOVER, self.failsafe)
                self.failsafe_since = np.where(enter, self.time, self.failsafe_since)
        if self.failsafe.any():  # FAILSAFE_NONE is 0
            to_descend = (self.failsafe == FAILSAFE_HOVER) & (
                self.time - self.failsafe_since > cfg.hover_s
            )
            self.failsafe = np.where(to_descend, FAILSAFE_DESCEND, self.failsafe)
            landed = (self.failsafe == FAILSAFE_DESCEND) & (self.state.position[:, 2] <= 0.02)
            self.failsafe = np.where(landed, FAILSAFE_LANDED, self.failsafe)
            command = self._failsafe_command(self.failsafe != FAILSAFE_NONE)
        else:
            command = self.command
        advance = step if self.compiled else step_numpy
        self.state = advance(self.state, command, self.params, self.dt, saturation=self.saturation)
        self.time += self.dt

    @property
    def landed(self) -> BoolArray:
        return self.failsafe == FAILSAFE_LANDED


def _attitude_from_z_and_yaw(zb: FloatArray, yaw: FloatArray) -> FloatArray:
    """Quaternion (scalar first) of the rotation whose third column is zb, with heading yaw."""
    xc = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
    yb = np.cross(zb, xc)
    yb /= np.linalg.norm(yb, axis=1, keepdims=True)
    xb = np.cross(yb, zb)
    r = np.stack([xb, yb, zb], axis=2)  # columns
    return _quaternion_from_matrix(r)


def _quaternion_from_matrix(r: FloatArray) -> FloatArray:
    """Batched rotation matrices (B, 3, 3) to scalar-first quaternions (Shepperd's method)."""
    tr = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    q = np.empty((r.shape[0], 4))
    s = np.sqrt(np.maximum(1.0 + tr, 1e-12)) * 2.0
    q[:, 0] = 0.25 * s
    q[:, 1] = (r[:, 2, 1] - r[:, 1, 2]) / s
    q[:, 2] = (r[:, 0, 2] - r[:, 2, 0]) / s
    q[:, 3] = (r[:, 1, 0] - r[:, 0, 1]) / s
    # Near-180° rotations do not occur for a level failsafe attitude (tr > 0 there).
    return q / np.linalg.norm(q, axis=1, keepdims=True)
