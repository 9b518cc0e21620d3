"""Estimator, mocap and SE(3) controller, alone and in the paper's closed loop:
mocap at 150 Hz -> pose differentiation -> position control at 50 Hz (zero-order hold) ->
attitude firmware and physics at 1 kHz."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zform.control.estimator import PoseDifferentiator
from zform.control.se3 import PositionGains, position_control
from zform.errors import InvalidParameter
from zform.vehicle import quadrotor as quad
from zform.vehicle.mocap import LatencyBuffer, MocapConfig, Pose, measure
from zform.vehicle.params import GRAVITY_M_S2
from zform.vehicle.params_file import load_vehicle

PARAMS = load_vehicle()
DT = 1e-3
COMMAND_PERIOD_STEPS = 20  # 50 Hz
CIRCLE_STEADY_ERROR_M = 0.05
CIRCLE_SETTLE_S = 4.0
STEP_FINAL_ERROR_M = 0.01
STEP_OVERSHOOT_M = 0.15
ESTIMATOR_RAMP_TOL = 1e-9
NOISE_STD_TOL = 0.1  # relative


# ---------------------------------------------------------------------- estimator
def test_estimator_is_exact_on_a_constant_velocity_ramp_with_irregular_steps() -> None:
    rng = np.random.default_rng(0)
    est = PoseDifferentiator(3)
    velocity = np.array([[1.0, -2.0, 0.5], [0.0, 0.0, 0.0], [3.0, 1.0, -1.0]])
    times = np.cumsum(rng.uniform(0.003, 0.01, 400))
    for t in times:
        out = est.update(velocity * t, np.full(3, 0.2 * t), t)
    # the low-pass converges geometrically to the (exact) difference quotient of a ramp
    np.testing.assert_allclose(out.velocity, velocity, atol=ESTIMATOR_RAMP_TOL)
    np.testing.assert_allclose(out.acceleration, 0.0, atol=1e-6)
    np.testing.assert_allclose(out.yaw_rate, 0.2, atol=ESTIMATOR_RAMP_TOL)


def test_estimator_recovers_constant_acceleration() -> None:
    # p = a t^2 / 2 at 150 Hz: the velocity estimate becomes a ramp of slope a (lagging by a
    # constant), so the differenced-and-filtered acceleration converges to a exactly
    accel = np.array([[0.5, -1.0, 2.0]])
    est = PoseDifferentiator(1)
    for k in range(600):
        t = k / 150.0
        out = est.update(0.5 * accel * t**2, np.zeros(1), t)
    np.testing.assert_allclose(out.acceleration, accel, rtol=1e-6)
    lag = (accel * t - out.velocity) / accel  # constant velocity lag, s
    np.testing.assert_allclose(lag, lag[0, 0], rtol=1e-6)
    # lag = half a sample of the difference quotient + the filter's discrete time constant
    g = 1 - math.exp(-1 / (150.0 * est.velocity_tau_s))
    assert lag[0, 0] == pytest.approx(0.5 / 150.0 + (1 - g) / (g * 150.0), rel=1e-6)


def test_estimator_first_sample_reset_repeated_time_and_yaw_wrap() -> None:
    est = PoseDifferentiator(2)
    first = est.update(np.ones((2, 3)), np.array([3.1, 0.0]), 0.0)
    np.testing.assert_array_equal(first.velocity, 0.0)
    second = est.update(np.ones((2, 3)) * 1.01, np.array([-3.1, 0.0]), 0.01)
    # yaw went across +-pi: the rate is +0.083 rad / 0.01 s filtered, not -620 rad/s
    assert second.yaw_rate[0] > 0 and second.yaw_rate[0] < 10
    repeated = est.update(np.ones((2, 3)) * 5.0, np.zeros(2), 0.01)  # same time: ignored
    np.testing.assert_array_equal(repeated.position, second.position)
    after_reset = est.update(np.ones((2, 3)) * 2, np.zeros(2), 0.02, reset=np.array([True, False]))
    np.testing.assert_array_equal(after_reset.velocity[0], 0.0)
    assert np.all(after_reset.velocity[1] > 10)  # robot 1 still differentiates


def test_estimator_velocity_noise_matches_filter_theory() -> None:
    # white position noise sigma sampled at f: y_k = a y_{k-1} + g f (n_k - n_{k-1}), a = 1 - g.
    # H(z) = g f (1 - z^-1) / (1 - a z^-1); the sum of its squared impulse response gives
    # var(y) = (g f sigma)^2 * 2 / (1 + a).
    rng = np.random.default_rng(1)
    sigma, rate, n = 0.0005, 150.0, 20000
    est = PoseDifferentiator(1)
    out = []
    for k in range(n):
        e = est.update(rng.normal(0, sigma, (1, 3)), np.zeros(1), k / rate)
        out.append(e.velocity[0, 0])
    g = 1 - math.exp(-1 / (rate * est.velocity_tau_s))
    a = 1 - g
    expected = g * rate * sigma * math.sqrt(2 / (1 + a))
    assert np.std(out[100:]) == pytest.approx(expected, rel=NOISE_STD_TOL)


# ---------------------------------------------------------------------- mocap
def test_mocap_noise_statistics_and_unit_quaternions() -> None:
    rng = np.random.default_rng(2)
    state = quad.hover_state(np.tile([0.0, 0.0, 1.0], (20000, 1)), PARAMS)
    pose = measure(state, 1.0, MocapConfig(), rng)
    assert np.std(pose.position - state.position) == pytest.approx(0.0005, rel=NOISE_STD_TOL)
    np.testing.assert_allclose(np.linalg.norm(pose.attitude, axis=1), 1.0, atol=1e-12)
    yaw_error = quad.yaw_from_quaternion(pose.attitude)
    assert np.std(yaw_error) == pytest.approx(0.002, rel=NOISE_STD_TOL)
    exact = measure(state, 1.0, MocapConfig(position_noise_m=0, yaw_noise_rad=0), rng)
    np.testing.assert_array_equal(exact.position, state.position)


def test_latency_buffer_delays_poses() -> None:
    config = MocapConfig(latency_s=0.02)
    buffer = LatencyBuffer(config)
    period = config.period_s
    delivered = []
    for k in range(30):
        t = k * period
        buffer.push(Pose(np.full((1, 3), t), np.array([[1.0, 0, 0, 0]]), t))
        pose = buffer.latest(t)
        delivered.append(None if pose is None else pose.time)
    assert delivered[0] is None and delivered[2] is None  # 2 periods = 13.3 ms < 20 ms
    for k in range(4, 30):
        assert delivered[k] == pytest.approx(
            max(j * period for j in range(k + 1) if j * period <= k * period - 0.02 + 1e-12)
        )
    assert len(buffer) <= buffer.capacity


def test_mocap_config_validation() -> None:
    with pytest.raises(InvalidParameter):
        MocapConfig(rate_hz=0.0)
    with pytest.raises(InvalidParameter):
        MocapConfig(position_noise_m=-1.0)
    with pytest.raises(InvalidParameter):
        MocapConfig(latency_s=float("nan"))


# ---------------------------------------------------------------------- controller alone
def test_controller_hover_feedforward_and_flatness_rate() -> None:
    batch = 2
    state = quad.hover_state(np.zeros((batch, 3)), PARAMS)
    zeros = np.zeros((batch, 3))
    cmd = position_control(
        zeros,
        zeros,
        state.attitude,
        zeros,
        zeros,
        zeros,
        zeros,
        np.zeros(batch),
        np.zeros(batch),
        PARAMS,
    )
    np.testing.assert_allclose(cmd.thrust_n, PARAMS.weight_n)
    np.testing.assert_allclose(np.abs(cmd.attitude[:, 0]), 1.0, atol=1e-12)
    # a reference acceleration a tilts the force to m (a + g e3); a jerk j rotates it at the
    # rate |j_perp| / |a + g e3| (finite difference of the desired thrust direction)
    accel = np.array([[2.0, 0.0, 0.0], [0.0, -1.0, 0.5]])
    jerk = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.0]])
    cmd = position_control(
        zeros,
        zeros,
        state.attitude,
        zeros,
        zeros,
        accel,
        jerk,
        np.zeros(2),
        np.array([0.0, 0.3]),
        PARAMS,
    )
    b3 = quad.quaternion_to_rotation_matrix(cmd.attitude)[:, :, 2]
    expected = accel + np.array([0.0, 0.0, GRAVITY_M_S2])
    np.testing.assert_allclose(
        b3, expected / np.linalg.norm(expected, axis=1, keepdims=True), atol=1e-12
    )
    # Lee et al.'s construction: b2 is orthogonal to the heading b1c = (cos psi, sin psi, 0)
    yaws = np.array([0.4, np.pi])
    tilted = position_control(
        zeros, zeros, state.attitude, zeros, zeros, accel, jerk, yaws, np.zeros(2), PARAMS
    )
    rot_yaw = quad.quaternion_to_rotation_matrix(tilted.attitude)
    heading = np.stack([np.cos(yaws), np.sin(yaws), np.zeros(2)], axis=1)
    np.testing.assert_allclose(np.einsum("bi,bi->b", rot_yaw[:, :, 1], heading), 0.0, atol=1e-12)
    assert np.all(np.einsum("bi,bi->b", rot_yaw[:, :, 0], heading) > 0)
    np.testing.assert_allclose(np.linalg.norm(tilted.attitude, axis=1), 1.0, atol=1e-12)
    h = 1e-6
    later = position_control(
        zeros,
        zeros,
        state.attitude,
        zeros,
        zeros,
        accel + h * jerk,
        jerk,
        np.zeros(2),
        np.array([0.0, 0.3]) * 0,
        PARAMS,
    )
    rot = quad.quaternion_to_rotation_matrix(cmd.attitude)
    rot_later = quad.quaternion_to_rotation_matrix(later.attitude)
    # b3' = R (W x e3) => (R^T b3')_xy = (W_y, -W_x)
    db3 = rot.transpose(0, 2, 1) @ ((rot_later[:, :, 2] - rot[:, :, 2]) / h)[:, :, None]
    np.testing.assert_allclose(cmd.angular_velocity[:, 1], db3[:, 0, 0], atol=1e-5)
    np.testing.assert_allclose(cmd.angular_velocity[:, 0], -db3[:, 1, 0], atol=1e-5)


def test_gains_validation_and_bandwidth() -> None:
    gains = PositionGains.from_bandwidth(0.5, (4.0, 4.0, 5.0), 0.9)
    assert gains.kx == pytest.approx((8.0, 8.0, 12.5)) and gains.kv == pytest.approx(
        (3.6, 3.6, 4.5)
    )
    with pytest.raises(InvalidParameter):
        PositionGains(kx=(1.0, -1.0, 1.0))
    with pytest.raises(InvalidParameter):
        PositionGains(max_tilt_rad=2.0)


# ---------------------------------------------------------------------- closed loop
def _circle(t: float, radius: float, speed: float) -> tuple[np.ndarray, ...]:
    w = speed / radius
    c, s = math.cos(w * t), math.sin(w * t)
    centre = np.array([0.0, 0.0, 1.5])
    return (
        centre + radius * np.array([c, s, 0.0]),
        radius * w * np.array([-s, c, 0.0]),
        -radius * w**2 * np.array([c, s, 0.0]),
        radius * w**3 * np.array([s, -c, 0.0]),
    )


def _closed_loop(
    duration_s: float, reference: object, start: np.ndarray, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Simulate B robots; returns (times, tracking error (steps, B)) using the true positions."""
    rng = np.random.default_rng(seed)
    batch = start.shape[0]
    config = MocapConfig()
    state = quad.hover_state(start, PARAMS)
    est = PoseDifferentiator(batch)
    command = quad.hover_command(state, PARAMS)
    next_mocap = 0.0
    estimate = None
    n_steps = round(duration_s / DT)
    errors = np.empty((n_steps, batch))
    for k in range(n_steps):
        t = k * DT
        if t >= next_mocap - 1e-12:
            pose = measure(state, t, config, rng)
            estimate = est.update(pose.position, quad.yaw_from_quaternion(pose.attitude), t)
            next_mocap += config.period_s
            attitude = pose.attitude
        if k % COMMAND_PERIOD_STEPS == 0:
            assert estimate is not None
            p_ref, v_ref, a_ref, j_ref = reference(t)  # type: ignore[operator]
            command = position_control(
                estimate.position,
                estimate.velocity,
                attitude,
                p_ref,
                v_ref,
                a_ref,
                j_ref,
                np.zeros(batch),
                np.zeros(batch),
                PARAMS,
            )
        state = quad.step(state, command, PARAMS, DT)
        p_ref_now = reference(t + DT)[0]  # type: ignore[operator]
        errors[k] = np.linalg.norm(state.position - p_ref_now, axis=1)
    return np.arange(1, n_steps + 1) * DT, errors


def test_closed_loop_tracks_step_and_circle() -> None:
    start = np.array([[0.0, 0.0, 1.5], [1.0, 0.0, 1.5]])

    def reference(t: float) -> tuple[np.ndarray, ...]:
        p1, v1, a1, j1 = _circle(t, radius=1.0, speed=1.0)
        step_target = np.array([1.0, 0.0, 1.5])
        zero = np.zeros(3)
        return (
            np.stack([step_target, p1]),
            np.stack([zero, v1]),
            np.stack([zero, a1]),
            np.stack([zero, j1]),
        )

    times, errors = _closed_loop(8.0, reference, start)
    # robot 0: a 1 m step, no overshoot beyond 15 cm, settles to within 1 cm
    assert np.max(errors[times > 5.0, 0]) < STEP_FINAL_ERROR_M
    assert np.all(np.isfinite(errors))
    # robot 1: a 1 m radius circle at 1 m/s, steady-state error below 5 cm
    steady = np.max(errors[times > CIRCLE_SETTLE_S, 1])
    assert steady < CIRCLE_STEADY_ERROR_M


def test_closed_loop_step_overshoot() -> None:
    start = np.array([[0.0, 0.0, 1.5]])
    target = np.array([[1.0, 0.0, 1.5]])
    zero = np.zeros((1, 3))
    _, errors = _closed_loop(4.0, lambda t: (target, zero, zero, zero), start, seed=3)
    # signed progress along x: the error after crossing the target measures the overshoot
    crossed = np.argmax(errors[:, 0] < 0.02)
    assert crossed > 0
    assert np.max(errors[crossed:, 0]) < STEP_OVERSHOOT_M


# ---------------------------------------------------------------------- single-robot paths
# An agent process runs B = 1: estimator and controller then take Python-float paths
# (numpy's per-call overhead was their whole cost). They must equal the batched ones.


def _twice(a: np.ndarray) -> np.ndarray:
    """Row 0 duplicated: a batch of two identical robots takes the batched path."""
    a = np.asarray(a)
    return np.concatenate([a, a])


def test_single_robot_estimator_equals_the_batched_one() -> None:
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(40):
        one, two = PoseDifferentiator(1), PoseDifferentiator(2)
        t = 0.0
        for k in range(300):
            # regular, repeated, out-of-order, long-gap and tiny steps
            t += float(rng.choice([1 / 150, 0.0, -0.002, 0.05, 1e-6]))
            pos = rng.normal(size=(1, 3)) * 0.01 + k * 0.004
            yaw = rng.uniform(-7.0, 7.0, size=1)  # wraps across +-pi
            reset = np.array([True]) if rng.random() < 0.02 else None
            e1 = one.update(pos, yaw, t, reset)
            e2 = two.update(_twice(pos), _twice(yaw), t, None if reset is None else _twice(reset))
            for f in ("position", "velocity", "acceleration", "yaw", "yaw_rate", "time"):
                a, b = getattr(e1, f)[0], getattr(e2, f)[0]
                assert np.shape(a) == np.shape(b)
                worst = max(worst, float(np.max(np.abs(a - b) / (1.0 + np.abs(b)))))
    assert worst < 1e-12


def test_single_robot_controller_equals_the_batched_one() -> None:
    rng = np.random.default_rng(3)
    drag = load_vehicle()  # the Hummingbird has body drag: the compensation branch runs
    assert any(d != 0.0 for d in drag.body_drag)
    for gains in (PositionGains(), PositionGains(drag_compensation=False, max_tilt_rad=0.3)):
        worst = 0.0
        for _ in range(1000):
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            s = float(rng.choice([0.05, 1.0, 8.0]))  # small errors ... saturating ones
            args = [
                rng.normal(size=(1, 3)) * s,  # estimate position
                rng.normal(size=(1, 3)) * s,  # estimate velocity
                q[None, :],
                rng.normal(size=(1, 3)) * s,  # reference position
                rng.normal(size=(1, 3)) * s,  # reference velocity
                rng.normal(size=(1, 3)) * 3 * s,  # acceleration
                rng.normal(size=(1, 3)) * 10 * s,  # jerk
                rng.uniform(-4.0, 4.0, size=1),  # yaw
                rng.normal(size=1),  # yaw rate
            ]
            one = position_control(*args, drag, gains)
            two = position_control(*[_twice(a) for a in args], drag, gains)
            for f in ("thrust_n", "attitude", "angular_velocity"):
                a, b = getattr(one, f), getattr(two, f)[:1]
                assert a.shape == b.shape
                worst = max(worst, float(np.max(np.abs(a - b) / (1.0 + np.abs(b)))))
        assert worst < 1e-12


def test_the_yaw_of_one_robot_is_the_batched_yaw_bit_for_bit() -> None:
    """An agent's one-row yaw (floats) against the batched array form, random attitudes."""
    from zform.team.agent_core import yaw_of

    rng = np.random.default_rng(4)
    q = rng.normal(size=(5000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    batched = yaw_of(q)
    one = np.array([yaw_of(q[i : i + 1])[0] for i in range(q.shape[0])])
    np.testing.assert_array_equal(one, batched)
