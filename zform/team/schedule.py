"""The mission every robot knows: group trajectory g(t) and the shape schedule.

Both are common knowledge (they come from the scenario file), so every agent can evaluate
them for any time and for any neighbour. What robots *exchange* is only their plan, their
state, their slot and their current and goal shape points (Sect. V: "the only information
exchanged between robots is its trajectory β, current shape v_ij and goal shape w_ij").

Shape points. Robot i's *shape point* q_i(t) is its desired position relative to the group
reference, i.e. the shape vector s_{0,i}(t) from the (virtual) leader. Pairwise shape
vectors follow as s_ij = q_j - q_i (docs/model.md §1). During a transition toward goal
G_i = offsets[slot_i] of the next shape, eq. (8) re-based at the latest update time is

    q_i(t) = q_i(t_c) + β(t) (G_i - q_i(t_c)),   β(t) = (b(t) - b(t_c)) / (1 - b(t_c)),

which is linear in (q, G): a goal change after a trade simply re-bases the interpolation.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zform import polynomials as poly
from zform.assignment import optimal_assignment, resolved_slot_map
from zform.kernels import kernels
from zform.kernels.layout import PROGRESS_CONSTANT_SNAP, PROGRESS_LINEAR
from zform.planner import FollowerSolver
from zform.scenario import Scenario, TrajectorySpec
from zform.shapes import Progress, constant_snap_table, progress, progress_derivatives
from zform.team.broadcast import PlanBroadcast
from zform.team.heading import HeadingFrame
from zform.trajectory import (
    ConstantTrajectory,
    MinSnapTrajectory,
    PiecewisePolynomialTrajectory,
    Trajectory,
)

FloatArray = NDArray[np.float64]

#: Speed at which a shape point held past the end of its change goes on to its goal, m/s.
TAIL_SPEED_MPS = 0.8
_PROGRESS_CODES = {Progress.LINEAR: PROGRESS_LINEAR, Progress.CONSTANT_SNAP: PROGRESS_CONSTANT_SNAP}


def build_group_trajectory(scenario: Scenario) -> Trajectory:
    """The group trajectory g(t) of a scenario, in mission time (its start offset applied)."""
    return trajectory_of(scenario.trajectory)


def trajectory_of(spec: TrajectorySpec) -> Trajectory:
    """g(t) of a trajectory section, in mission time.

    ``csv-waypoints``: the min-snap spline reaches waypoint k at ``start_s + times[k]``
    (it holds the first waypoint until ``start_s + times[0]``). ``crazyswarm``: the pieces
    as given, from ``start_s``. Both are scaled by ``speed_factor`` like ``waypoints``.

    Raises
    ------
    InvalidParameter
        when the section's data cannot make a trajectory (the loader reports it).
    """
    points = np.asarray(spec.waypoints, dtype=float)
    if spec.kind == "hover":
        return ConstantTrajectory(points[0])
    traj: MinSnapTrajectory | PiecewisePolynomialTrajectory
    delay = spec.start_s
    if spec.kind == "crazyswarm":
        rows = np.asarray(spec.pieces, dtype=float)
        traj = PiecewisePolynomialTrajectory.from_pieces(
            rows[:, 0], rows[:, 1:].reshape(rows.shape[0], 4, -1)
        )
    elif spec.kind == "csv-waypoints":
        times = np.asarray(spec.times, dtype=float)
        traj = MinSnapTrajectory.from_waypoints(points, durations=np.diff(times), order=spec.order)
        delay += float(times[0]) / spec.speed_factor
    else:
        traj = MinSnapTrajectory.from_waypoints(
            points, mean_speed=spec.mean_speed_mps, order=spec.order
        )
    if spec.speed_factor != 1.0:
        traj = traj.time_scaled(spec.speed_factor)
    return _Delayed(traj, delay)


@dataclass(frozen=True)
class _Delayed:
    """A trajectory that starts ``delay_s`` into the mission (holds its start before)."""

    inner: MinSnapTrajectory | PiecewisePolynomialTrajectory
    delay_s: float

    @property
    def duration(self) -> float:
        return self.inner.duration + self.delay_s

    def evaluate(self, t: ArrayLike, derivative: int = 0) -> FloatArray:
        return self.inner.evaluate(np.asarray(t, dtype=float) - self.delay_s, derivative)


@dataclass(frozen=True)
class ShapePoints:
    """The shape points of one replan (:meth:`ShapeSchedule.shape_points`), B robots and K
    senders. Own, (B, 4): ``q`` the shape point now, ``goal`` the goal it heads for,
    ``goal_next`` its goal in the next shape, ``trade_goal`` the goal its trades compare.
    Per sender, (B, K): ``sender_index`` the shape its message numbers slots in, ``slot`` its
    slot in the shape in force, ``give`` and ``take`` its trade slots in the receiver's
    shape; (B, K, 4): ``goal``, ``q``, ``trade_goal``, ``goal_next`` as the robot's own."""

    q: FloatArray
    goal: FloatArray
    goal_next: FloatArray
    trade_goal: FloatArray
    sender_index: NDArray[np.int64]
    slot_j: NDArray[np.int64]
    give_j: NDArray[np.int64]
    take_j: NDArray[np.int64]
    goal_j: FloatArray
    q_j: FloatArray
    trade_goal_j: FloatArray
    goal_next_j: FloatArray


@dataclass(frozen=True)
class ShapeSchedule:
    """Shape offsets and transition times of a scenario.

    Attributes
    ----------
    offsets : (S, N, 4) array, m, m, m, rad
        slot offsets of each scheduled shape; ``offsets[0]`` is the initial shape.
    starts, ends : (S,) arrays, s
        transition k (k >= 1) moves toward ``offsets[k]`` over [starts[k], ends[k]];
        entries 0 are -inf (the initial shape is already in place).
    kind : Progress
        b(t) profile (linear in the experiments, Sect. V).
    slot_maps : (S, N) int array
        slot k of shape s-1 leads to slot slot_maps[s, k] of shape s, applied by every robot
        at the change's start: the trades of Algorithm 2 that the two shapes decide for the
        ``local`` rule (``zform.assignment.resolved_slot_map``), the Hungarian assignment
        (CAPT) for ``optimal``, the identity for ``live``, whose trades all go through the
        handshake. Trades the shapes cannot foresee (a robot off its slot) use the handshake
        under every rule.
    heading : HeadingFrame or None
        ``None``: offsets and shape points are in world axes (``formation.frame = "world"``).
        Otherwise they are in the heading frame, and the world offset of a shape point q at
        time t is R(ψ(t)) q (:meth:`to_world`, docs/model.md §13). Eq. (8), the slot maps and
        the trades (eq. (9)) work on the shape points as they are: a rotation keeps the
        dot products v_ij · w_ij, so Algorithm 2 decides the same trades in either frame.
    """

    offsets: FloatArray
    starts: FloatArray
    ends: FloatArray
    kind: Progress
    slot_maps: NDArray[np.int64]
    heading: HeadingFrame | None = None

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> ShapeSchedule:
        n = scenario.robots
        shapes = [s.build(n).offsets for s in scenario.formation.shapes]
        offsets = np.stack([np.asarray(o, dtype=float) for o in shapes])
        starts = np.array([-np.inf] + [s.start_s for s in scenario.transitions])
        ends = np.array([-np.inf] + [s.start_s + s.duration_s for s in scenario.transitions])
        kind = (
            Progress.LINEAR if scenario.formation.progress == "linear" else Progress.CONSTANT_SNAP
        )
        maps = np.tile(np.arange(n), (len(shapes), 1))
        rule = scenario.formation.assignment
        for s in range(1, len(shapes)):
            if rule == "optimal":
                maps[s] = optimal_assignment(offsets[s - 1, :, :3], offsets[s, :, :3])
            elif rule == "local":
                maps[s] = resolved_slot_map(offsets[s - 1, :, :3], offsets[s, :, :3])
        heading = None
        if scenario.formation.frame == "heading":
            heading = HeadingFrame.of(
                build_group_trajectory(scenario), horizon_s=scenario.planner.horizon_s
            )
        return cls(
            offsets=offsets, starts=starts, ends=ends, kind=kind, slot_maps=maps, heading=heading
        )

    def to_world(self, points: FloatArray, t: FloatArray | float) -> FloatArray:
        """Shape points or offsets (..., D >= 3) at times ``t`` as world offsets from g(t):
        ``points`` themselves in the world frame, R(ψ(t)) points in the heading frame."""
        if self.heading is None:
            return points
        return self.heading.to_world(points, t)

    def to_body(self, points: FloatArray, t: FloatArray | float) -> FloatArray:
        """World offsets from g(t) (..., D >= 3) as shape points: the inverse of
        :meth:`to_world`."""
        if self.heading is None:
            return points
        return self.heading.to_body(points, t)

    def relabel(
        self, slot: NDArray[np.int64], since: NDArray[np.int64], until: NDArray[np.int64]
    ) -> NDArray[np.int64]:
        """Slot numbers of shape ``since`` as the same slots of shape ``until`` (>= since):
        the slot maps of every change started in between, in order; -1 stays -1.

        A slot number means nothing without its shape: a message sent before a change's
        start names the slots of the shape before it (a trade, an ownership check)."""
        since = np.asarray(since)
        until = np.asarray(until)
        if not np.any(since < until):
            # No change started in between (nearly every message heard): decided before
            # broadcasting, which only repeats the same comparisons.
            return np.array(slot, dtype=np.int64)
        out = np.asarray(slot, dtype=np.int64).copy()
        since = np.broadcast_to(since, out.shape)
        until = np.broadcast_to(until, out.shape)
        for k in range(1, self.offsets.shape[0]):
            step = (since < k) & (k <= until) & (out >= 0)
            if np.any(step):
                out[step] = self.slot_maps[k, out[step]]
        return out

    @property
    def slots(self) -> int:
        return int(self.offsets.shape[1])

    def active(self, t: FloatArray | float) -> NDArray[np.int64]:
        """Index of the shape in force at t: the latest transition that has started."""
        if isinstance(t, float):
            # One time (every replan asks): bisect sorts NaN last too, as searchsorted does.
            return np.int64(bisect.bisect_right(self._start_times, t) - 1)  # type: ignore[return-value]
        return (
            np.searchsorted(self.starts, np.asarray(t, dtype=float), side="right").astype(np.int64)
            - 1
        )

    @cached_property
    def _start_times(self) -> tuple[float, ...]:
        return tuple(float(v) for v in self.starts)

    def b(
        self, index: NDArray[np.int64] | int, t: FloatArray | float, derivative: int = 0
    ) -> FloatArray:
        """b(t) of transition ``index`` (1 for the initial shape), vectorised."""
        idx = np.asarray(index)
        t = np.asarray(t, dtype=float)
        s1 = self.starts[idx]
        s2 = self.ends[idx]
        initial = ~np.isfinite(s1)
        s1 = np.where(initial, 0.0, s1)
        s2 = np.where(initial, 1.0, s2)
        span = s2 - s1
        # b is a fixed profile of normalised time u = (t - t_s1)/(t_s2 - t_s1); the k-th
        # derivative in t scales by span^-k.
        val = progress(self.kind, (t - s1) / span, 0.0, 1.0, derivative) / span**derivative
        if derivative == 0:
            return np.where(initial, 1.0, val)
        return np.where(initial, 0.0, val)

    def b_derivatives(
        self, index: NDArray[np.int64] | int, t: FloatArray, count: int
    ) -> FloatArray:
        """``b(index, t, k)`` for k = 0 .. count - 1, stacked on axis -2: (..., count, T).

        ``index`` has the leading shape of ``t`` without its last axis (one transition per
        row of times). The same values as :meth:`b`, one piece lookup for all derivatives.
        """
        idx = np.asarray(index)[..., None]
        t = np.asarray(t, dtype=float)
        s1 = self.starts[idx]
        initial = ~np.isfinite(s1)
        s1 = np.where(initial, 0.0, s1)
        span = np.where(initial, 1.0, self.ends[idx]) - s1
        vals = progress_derivatives(self.kind, (t - s1) / span, count)  # (count, ..., T)
        vals = np.moveaxis(vals, 0, -2)  # (..., count, T)
        scale = span[..., None, :] ** -np.arange(count, dtype=float)[:, None]
        vals = vals * scale
        held = np.zeros(count)
        held[0] = 1.0
        return np.where(initial[..., None, :], held[:, None], vals)

    def in_transition(self, t: FloatArray | float) -> NDArray[np.bool_]:
        """True while a transition is under way (Algorithm 2, line 2: t < t_s2)."""
        idx = self.active(t)
        return (idx > 0) & (np.asarray(t) < self.ends[idx])

    def goal(
        self, index: NDArray[np.int64], slot: NDArray[np.int64], hold: FloatArray
    ) -> FloatArray:
        """Goal points offsets[index, slot] (..., 4); ``hold`` where slot < 0 (in transit)."""
        idx = np.minimum(np.maximum(index, 0), self.offsets.shape[0] - 1)
        g = self.offsets[idx, np.minimum(np.maximum(slot, 0), self.slots - 1)]
        return np.where((slot >= 0)[..., None], g, hold)

    def advance(
        self, q: FloatArray, goal: FloatArray, t_from: FloatArray | float, t_to: FloatArray | float
    ) -> FloatArray:
        """eq. (8): move shape points q (..., 4) known at ``t_from`` to ``t_to`` toward ``goal``.

        ``t_from`` may precede the start of the transition in force at ``t_to``; then
        b(t_from) = 0 and the point is the previous goal, as it should be.

        Eq. (8) brings a moving point to its goal exactly when its change ends. A point held
        past the end (a robot that waited for a trade, or near a dead robot) has b = 1 behind
        it, where eq. (8) would move it the whole remaining way at once; it goes on instead
        along the straight line to its goal at :data:`TAIL_SPEED_MPS`. Both compose: moving
        from t0 to t1 and then to t2 lands where moving from t0 to t2 does, so a neighbour
        that moves a broadcast point on agrees with the robot that moved it.
        """
        # One compiled pass over the points (zform.kernels.schedule).
        q = np.asarray(q, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        t_from = np.asarray(t_from, dtype=np.float64)
        t_to = np.asarray(t_to, dtype=np.float64)
        lead = np.broadcast_shapes(q.shape[:-1], goal.shape[:-1], t_from.shape, t_to.shape)
        dims = q.shape[-1]
        rows = math.prod(lead)
        out = np.empty((rows, dims))
        breaks, data = constant_snap_table()
        kernels().schedule_advance(
            np.broadcast_to(q, (*lead, dims)).reshape(rows, dims),
            np.broadcast_to(goal, (*lead, dims)).reshape(rows, dims),
            np.broadcast_to(t_from, lead).reshape(rows),
            np.broadcast_to(t_to, lead).reshape(rows),
            self.starts, self.ends, _PROGRESS_CODES[self.kind], breaks, data, TAIL_SPEED_MPS, out,
        )  # fmt: skip
        return out.reshape(*lead, dims)

    def shape_points(
        self,
        t: float,
        shape_index: NDArray[np.int64],
        point: FloatArray,
        point_time: FloatArray,
        slot: NDArray[np.int64],
        hazard: NDArray[np.bool_],
        waiting: NDArray[np.bool_],
        latest: PlanBroadcast,
        max_hold_hops: int,
    ) -> ShapePoints:
        """Every shape point a replan at t uses, in one compiled pass (zform.kernels.schedule
        .neighbourhood): the robots' own ``point`` (B, 4), known at ``point_time``, moved on
        by eq. (8) toward their ``slot``'s goal (held while ``hazard`` or ``waiting``), and
        the senders' broadcast ones of ``latest`` (B, K), their slots moved to the shape in
        force (:meth:`relabel`), their goals (:meth:`goal`, :meth:`next_goal`). A sender
        holding within ``max_hold_hops`` of a dead robot offers its shape point in trades.
        ``shape_index`` (B,) is the shape each robot numbers its slots in now."""
        b, k = latest.slot.shape
        dims = point.shape[1]
        out = ShapePoints(
            q=np.empty((b, dims)), goal=np.empty((b, dims)), goal_next=np.empty((b, dims)),
            trade_goal=np.empty((b, dims)), sender_index=np.empty((b, k), dtype=np.int64),
            slot_j=np.empty((b, k), dtype=np.int64), give_j=np.empty((b, k), dtype=np.int64),
            take_j=np.empty((b, k), dtype=np.int64), goal_j=np.empty((b, k, dims)),
            q_j=np.empty((b, k, dims)), trade_goal_j=np.empty((b, k, dims)),
            goal_next_j=np.empty((b, k, dims)),
        )  # fmt: skip
        breaks, data = constant_snap_table()
        kernels().schedule_neighbourhood(
            float(t), shape_index, point, point_time, slot, hazard, waiting, latest.slot,
            latest.t0, latest.shape_point, latest.hold, latest.role, latest.trade_give,
            latest.trade_take, max_hold_hops, self.offsets, self.slot_maps,
            self.starts, self.ends, _PROGRESS_CODES[self.kind], breaks, data, TAIL_SPEED_MPS,
            out.q, out.goal, out.goal_next, out.trade_goal, out.sender_index, out.slot_j,
            out.give_j, out.take_j, out.goal_j, out.q_j, out.trade_goal_j, out.goal_next_j,
        )  # fmt: skip
        return out

    def horizon_profiles(
        self, t: FloatArray | float, solver: FollowerSolver
    ) -> tuple[FloatArray, FloatArray]:
        """Projected interpolation profiles over the horizon [t, t + t_h] (docs/model.md §6).

        Returns (β1, β2), each (..., p+1) monomial coefficients in local time: β1 carries the
        transition in force from its current value to 1 (eq. (8)), β2 is b of the *next*
        transition if it starts within the horizon. A shape point over the horizon is then
        q(t+s) = q + β1(s) (G - q) + β2(s) (G' - G).
        """
        if isinstance(t, float) or np.ndim(t) == 0:
            t = float(t)
            beta1, beta2 = np.zeros(solver.order + 1), np.zeros(solver.order + 1)
            if not self._settled_over_horizon(t, float(solver.nodes[-1])):
                # Sampled and projected in one compiled pass (zform.kernels.schedule). Between
                # shape changes both profiles are 0 (one replan per robot at 40 Hz).
                stage1, stage2 = solver.projection_stages
                breaks, data = constant_snap_table()
                kernels().schedule_projected_profiles(
                    t, solver.nodes, self.starts, self.ends, _PROGRESS_CODES[self.kind], breaks,
                    data, stage1, stage2, beta1, beta2,
                )  # fmt: skip
            return beta1, beta2
        s1, s2 = self._profile_samples(np.asarray(t, dtype=float), solver)
        return solver.project(s1), solver.project(s2)

    def _profile_samples(
        self, t: FloatArray, solver: FollowerSolver
    ) -> tuple[FloatArray, FloatArray]:
        """β1 and β2 of :meth:`horizon_profiles` and their derivatives 0..len(κ)-1 at the
        horizon's quadrature nodes, (..., len(κ), Q) each, before projection."""
        # One compiled pass per time (zform.kernels.schedule).
        k = len(solver.kappa)
        times = np.asarray(t, dtype=np.float64).reshape(-1)
        s1 = np.empty((times.size, k, solver.nodes.size))
        s2 = np.empty_like(s1)
        breaks, data = constant_snap_table()
        kernels().schedule_profiles(
            times, solver.nodes, self.starts, self.ends, _PROGRESS_CODES[self.kind], breaks,
            data, s1, s2,
        )  # fmt: skip
        shape = (*np.shape(t), k, solver.nodes.size)
        return s1.reshape(shape), s2.reshape(shape)

    def horizon_offsets(
        self,
        t: float,
        solver: FollowerSolver,
        now: FloatArray,
        toward: FloatArray,
        then: FloatArray,
    ) -> FloatArray:
        """Projected world offsets over the horizon [t, t + t_h] (docs/model.md §6, §13).

        The shape-point combination ``now + β1(s) toward + β2(s) then`` (each (B, 4), in the
        schedule's frame; β1, β2 as in :meth:`horizon_profiles`) is interpolated in that
        frame by eq. (8) and then turned into world axes at each time of the horizon,
        ``R(ψ(t + s)) (now + β1(s) toward + β2(s) then)``: its projection onto order-p
        polynomials, (B, 4, p+1) monomial coefficients in local time. The rotation is taken
        as a function of time over the horizon, so a plan leads a turn of the formation
        rather than follows it. In the world frame (R = I) this is
        ``now e_0 + β1 toward + β2 then``.
        """
        heading = self.heading
        if heading is None:
            beta1, beta2 = self.horizon_profiles(t, solver)
            out = toward[..., None] * beta1 + then[..., None] * beta2
            out[..., 0] += now
            return out
        k = len(solver.kappa)
        tt = np.asarray(t, dtype=float)
        if self._settled_over_horizon(float(t), float(solver.nodes.max())):
            zeros = np.zeros((k, solver.nodes.size))
            s1, s2 = zeros, zeros
        else:
            s1, s2 = self._profile_samples(tt, solver)
        one = np.zeros((k, solver.nodes.size))
        one[0] = 1.0
        f = np.stack([one, s1, s2])  # (3, k, Q): 1, β1, β2 and their derivatives
        cos, sin = heading.rotation(tt + solver.nodes, k)  # (k, Q) each
        # Leibniz: (c f)^(n) = Σ_j C(n, j) c^(j) f^(n-j)
        cf = np.zeros_like(f)
        sf = np.zeros_like(f)
        for n in range(k):
            for j in range(n + 1):
                cf[:, n] += math.comb(n, j) * cos[j] * f[:, n - j]
                sf[:, n] += math.comb(n, j) * sin[j] * f[:, n - j]
        p_f, p_cf, p_sf = solver.project(f), solver.project(cf), solver.project(sf)  # (3, P)
        weights = np.stack([now, toward, then])  # (3, B, 4)
        out = np.einsum("fba,fp->bap", weights, p_f)  # z and yaw are not turned
        out[:, 0] = np.einsum("fb,fp->bp", weights[..., 0], p_cf) - np.einsum(
            "fb,fp->bp", weights[..., 1], p_sf
        )
        out[:, 1] = np.einsum("fb,fp->bp", weights[..., 0], p_sf) + np.einsum(
            "fb,fp->bp", weights[..., 1], p_cf
        )
        return out

    def _settled_over_horizon(self, t: float, horizon: float) -> bool:
        """True if b of the shape in force is 1 at t (its transition is over, or it is the
        initial shape) and the next transition starts after t + horizon."""
        idx = int(self.active(t))
        done = idx == 0 or t >= float(self.ends[idx])
        nxt = idx + 1
        return done and (nxt >= self.offsets.shape[0] or t + horizon < float(self.starts[nxt]))

    def next_goal(
        self, t: FloatArray | float, slot: NDArray[np.int64], goal: FloatArray
    ) -> FloatArray:
        """G' = goal in the next shape (through the slot map), or ``goal`` if none / in transit.

        A replan takes it from :meth:`shape_points`, compiled; this numpy form is the one
        tests/test_kernels.py holds that kernel to."""
        idx = self.active(t)
        nxt = idx + 1
        has_next = nxt < self.offsets.shape[0]
        nxt_c = np.minimum(nxt, self.offsets.shape[0] - 1)
        mapped = self.slot_maps[nxt_c, np.minimum(np.maximum(slot, 0), self.slots - 1)]
        g2 = self.offsets[nxt_c, mapped]
        ok = has_next & (slot >= 0)
        return np.where(ok[..., None], g2, goal)


def project_trajectory(traj: Trajectory, t: float, solver: FollowerSolver) -> FloatArray:
    """H-weighted projection of g over [t, t + t_h] onto one order-p polynomial (docs/model.md §6).

    Returns (4, p+1) monomial coefficients in local time (x, y, z, yaw).

    Where g is one polynomial of degree <= p over the whole horizon (a hover, a window inside
    one piece of a piecewise polynomial, or past either end where g holds still), its
    projection is g itself: that piece re-expanded about t, exactly, without sampling it.
    """
    exact = window_polynomial(traj, float(t), float(solver.horizon), solver.order)
    return exact if exact is not None else sampled_projection(traj, t, solver)


def sampled_projection(traj: Trajectory, t: float, solver: FollowerSolver) -> FloatArray:
    """:func:`project_trajectory` by sampling g and its derivatives at the solver's nodes
    (whatever g is over the horizon)."""
    nodes = t + solver.nodes
    k = len(solver.kappa)
    samples = np.stack([traj.evaluate(nodes, d) for d in range(k)], axis=0)  # (k, Q, 4)
    return solver.project(np.moveaxis(samples, -1, 0))  # (4, k, Q) -> (4, p+1)


def window_polynomial(traj: Trajectory, t: float, horizon: float, order: int) -> FloatArray | None:
    """g over [t, t + horizon] as (4, order+1) coefficients in u = time - t, when it is one
    polynomial of degree <= order there; else None."""
    if isinstance(traj, _Delayed):
        return window_polynomial(traj.inner, t - traj.delay_s, horizon, order)
    out = np.zeros((4, order + 1))
    if isinstance(traj, ConstantTrajectory):
        out[:, 0] = traj.point
        return out
    if not isinstance(traj, MinSnapTrajectory | PiecewisePolynomialTrajectory):
        return None
    knots, coefficients = traj.knots, traj.coefficients
    size = coefficients.shape[-1]
    if size > order + 1:
        return None
    if t + horizon <= knots[0] or t >= knots[-1]:
        # Before the start or after the end g holds its end point (derivatives zero).
        out[:, 0] = traj.evaluate(knots[0] if t < knots[0] else knots[-1])
        return out
    k = int(np.searchsorted(knots, t, side="right")) - 1
    if k < 0 or t + horizon > knots[k + 1]:
        return None  # the horizon meets a knot: g is not one polynomial over it
    out[:, :size] = poly.shift(coefficients[k], t - float(knots[k]))
    return out
