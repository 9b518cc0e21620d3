"""The agent logic: estimation, the follower planner (Algorithm 1), trades (Algorithm 2), control.

:class:`AgentBatch` runs B independent robots at once, struct-of-arrays: the in-process
simulator puts every robot of every trial in one batch, an agent process holds a batch of
one. Both call exactly these methods; only the bus and the clock around them differ.

Per robot and per call:

- :meth:`AgentBatch.on_pose` (mocap rate, 150 Hz): differentiate poses into a state estimate
  (Sect. V: "the pose is numerically differentiated").
- :meth:`AgentBatch.plan` (40 Hz): from the neighbours' latest plans, shape points and slots
  (only those within range h, A3), build the target τ_i = Σ_j c_ij (α_j - γ_ij)
  (Sect. III-B with the sign of docs/model.md §1), solve the QP (6) in closed form, run one
  step of the trade handshake, and return the plan broadcast.
- :meth:`AgentBatch.command` (50 Hz): SE(3) control with flatness feed-forward from the plan.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from zform.assignment import (
    TradeState,
    initial_trade_state,
    pack_trade_state,
    unpack_trade_state,
)
from zform.confidence import (
    DISTANCE_WEIGHT_FLOOR,
    FOLLOWER_WEIGHT_BOUND,
    LEADER_WEIGHT_FLOOR,
    POLICIES,
)
from zform.control.estimator import PoseDifferentiator
from zform.control.se3 import PositionGains, position_control
from zform.errors import InfeasiblePlan, InvalidParameter
from zform.kernels import kernels
from zform.kernels.layout import (
    EXCHANGE_HOLD_AGE,
    EXCHANGE_OFF_GOAL,
    EXCHANGE_PARAMS,
    EXCHANGE_PERIOD,
    EXCHANGE_TIMEOUT,
    GATE_BAD_DISTANCE,
    GATE_DISTANCE_FLOOR,
    GATE_DISTANCE_POLICY,
    GATE_HAZARD_RADIUS,
    GATE_HOLD_WAITING,
    GATE_LATE_TOLERANCE,
    GATE_LEADER_FLOOR,
    GATE_MAX_HOLD_HOPS,
    GATE_PARAMS,
    GATE_PERIOD,
    GATE_RANGE,
    GATE_RELEASE,
    GATE_ROBOT_LEADER,
    GATE_STALE,
)
from zform.planner import (
    BoundedQP,
    FollowerSolver,
    PlanBounds,
    follower_solver,
    safe_plan,
    solve_constrained,
)
from zform.polynomials import shift_tables
from zform.team.broadcast import (
    ROLE_FOLLOWER,
    ROLE_LEADER,
    ROLE_VIRTUAL,
    NeighbourView,
    PlanBroadcast,
)
from zform.team.schedule import (
    ShapePoints,
    ShapeSchedule,
    project_trajectory,
    sampled_projection,
    window_polynomial,
)
from zform.team.separation import (
    ActivityLog,
    AssumptionMonitor,
    LayerCounters,
    Neighbours,
    SeparationConfig,
    SeparationLayer,
    positions_now,
    predict,
)
from zform.trajectory import Trajectory
from zform.vehicle.params import VehicleParams
from zform.vehicle.quadrotor import AttitudeCommand

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

AXES = 4  # x, y, z, yaw (eq. (1))
MAX_HOLD_HOPS = 3  # how far a safety hold spreads from robots next to a dead one
# Broadcast hold level of a robot that holds its shape point while a trade of its own is
# wanted or under way (beyond MAX_HOLD_HOPS: it spreads no hold to its neighbours).
HOLD_WAITING = MAX_HOLD_HOPS + 1
# A robot holds for its trades once the plans it hears are older than this many periods.
TRADE_HOLD_AGE_PERIODS = 2.0
OFF_GOAL_M = 0.05  # a shape point this far from its goal still needs Algorithm 2
# A plan up to this many periods older than one δ counts as on time (transport latency).
LATE_TOLERANCE_PERIODS = 0.2
# The held lateness drops by one plan period per 20 replans (0.5 s) once plans are on time.
LATENESS_RELEASE_PER_PLAN = 0.05
# Late neighbour plans are continued past their horizon for ages rounded to this, s (the
# prediction then errs by at most half of it times the neighbour's speed: < 1 mm).
CONTINUATION_QUANTUM_S = 0.0005
CONTINUATION_CACHE = 4096  # operators kept per batch (ages up to 2 s at the quantum)


@dataclass(frozen=True)
class AgentConfig:
    """Parameters every agent of a team shares (A1: identical robots, identical κ)."""

    order: int
    horizon_s: float
    kappa: tuple[float, ...]
    continuity: int
    continuity_source: str  # "plan": d from the previous plan; "state": position/velocity measured
    range_m: float  # h (A3)
    confidence: str  # "uniform" | "distance"
    leader_mode: str  # "virtual" | "robot"
    trade_timeout_s: float
    vehicle: VehicleParams
    gains: PositionGains = field(default_factory=PositionGains)
    bounds: PlanBounds | None = None  # eq. (6) inequality constraints; None: closed form (A5)
    hazard_radius_m: float = 1.4  # hold within this distance of a dead robot still flying (2 d_r)
    leader_weight_floor: float = LEADER_WEIGHT_FLOOR  # least c_i,leader when heard (confidence.py)
    stale_s: float = 0.5  # a neighbour plan older than this is not used (several lost messages)
    plan_period_s: float = 1.0 / 40.0  # δ: replan period, s (A2)
    separation: SeparationConfig = field(default_factory=SeparationConfig)  # zform.team.separation

    @property
    def solver(self) -> FollowerSolver:
        return follower_solver(
            order=self.order, horizon=self.horizon_s, kappa=self.kappa, continuity=self.continuity
        )


def _derivative_matrices(order: int, count: int) -> FloatArray:
    """D[k] maps monomial coefficients to those of the k-th derivative: (count, P, P)."""
    p = order + 1
    out = np.zeros((count, p, p))
    for k in range(count):
        for j in range(k, p):
            fact = 1.0
            for m in range(k):
                fact *= j - m
            out[k, j - k, j] = fact
    return out


def evaluate_rows(
    coefficients: FloatArray, local_t: FloatArray, derivatives: FloatArray
) -> FloatArray:
    """Evaluate per-row polynomials at per-row times.

    coefficients (B, A, P), local_t (B,), derivatives (D, P, P) from ``_derivative_matrices``;
    returns (D, B, A): value and derivatives 1..D-1 of each row at its own time.
    """
    p = coefficients.shape[-1]
    powers = local_t[:, None] ** np.arange(p)  # (B, P)
    # Batched matrix products, not einsum's generic loop (a third of the time per call).
    deriv_coeffs = np.matmul(coefficients[None], np.swapaxes(derivatives, -1, -2)[:, None])
    return np.matmul(deriv_coeffs, powers[None, :, :, None])[..., 0]  # (D, B, A, P) -> (D, B, A)


def yaw_of(attitude: FloatArray) -> FloatArray:
    """Yaw (rad) of scalar-first quaternions (..., 4)."""
    if attitude.shape == (1, 4):
        # One robot (an agent process, 150 Hz): the same arithmetic on floats. np.arctan2
        # still, not math.atan2: numpy's own arctan2 differs from the C library's in the
        # last bit for some 7 % of angles.
        w, x, y, z = attitude[0].tolist()
        return np.array([np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))])
    w, x, y, z = attitude[..., 0], attitude[..., 1], attitude[..., 2], attitude[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclass(frozen=True)
class _Gate:
    """What :meth:`AgentBatch._gate` decides per robot (B,) and sender (B, K)."""

    hold_level: IntArray  # 1..MAX_HOLD_HOPS near a dead or holding robot, HOLD_WAITING, 0
    distance: FloatArray  # m, to each sender's broadcast position
    usable: BoolArray  # fresh, alive, not the robot itself
    in_range: BoolArray  # robots within h (A3)
    mask: BoolArray  # weighed: in range, or the virtual leader
    weights: FloatArray  # c_ij, row-stochastic over the mask, the leader's floor applied


_FOLLOWER_BOUND = np.asarray(FOLLOWER_WEIGHT_BOUND, dtype=np.float64)


class AgentBatch:
    """B robots' onboard logic (see module docstring).

    Parameters
    ----------
    config : AgentConfig
    schedule : ShapeSchedule — the shape schedule (common knowledge)
    trajectory : Trajectory — the group trajectory g(t) (common knowledge)
    robot_ids : (B,) int, 1..N
    positions : (B, 3) m — initial positions (hovering)
    slots : (B,) int — initial slots of the first shape
    senders : int — K, the number of sender indices in views (N + 1: index 0 is the virtual leader)
    start_time : float, s
    """

    def __init__(
        self,
        config: AgentConfig,
        schedule: ShapeSchedule,
        trajectory: Trajectory,
        robot_ids: IntArray,
        positions: FloatArray,
        slots: IntArray,
        senders: int,
        start_time: float = 0.0,
    ) -> None:
        self.config = config
        self.schedule = schedule
        self.trajectory = trajectory
        self.solver = config.solver
        self.robot_ids = np.asarray(robot_ids, dtype=np.int64)
        b = self.robot_ids.shape[0]
        self.size = b
        self.senders = senders
        p = config.order + 1
        self._deriv = _derivative_matrices(config.order, max(4, config.continuity))
        positions = np.asarray(positions, dtype=float)
        yaw0 = trajectory.evaluate(start_time)[3]
        # Initial plan: hover where the robot is (the FSM hands over a hovering robot, Sect. V).
        coefficients = np.zeros((b, AXES, p))
        coefficients[:, :3, 0] = positions
        coefficients[:, 3, 0] = yaw0
        # (coefficients, t0) as one reference: a replan replaces both in one assignment, so
        # a command computed on another thread (zform.runtime.agent_process) never pairs a new
        # polynomial with the old time origin.
        self._plan: tuple[FloatArray, FloatArray] = (coefficients, np.full(b, start_time))
        self.slot = np.asarray(slots, dtype=np.int64).copy()
        self.shape_index = np.zeros(b, dtype=np.int64)
        self.shape_point = schedule.offsets[0, self.slot].copy()
        self.shape_time = np.full(b, start_time)
        self.trade: TradeState = initial_trade_state(self.slot)
        self.seq = np.zeros(b, dtype=np.int64)
        self.alive = np.ones(b, dtype=bool)
        self.estimator = PoseDifferentiator(b)
        self.estimate_position = positions.copy()
        self.estimate_velocity = np.zeros((b, 3))
        self.estimate_acceleration = np.zeros((b, 3))
        self.attitude = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (b, 1))
        self.role = np.full(b, ROLE_FOLLOWER, dtype=np.int64)
        if config.leader_mode == "robot":
            self.role[self.robot_ids == 1] = ROLE_LEADER
        self.leader_id = np.where(config.leader_mode == "robot", 1, 0) * np.ones(b, dtype=np.int64)
        self.neighbour_count = np.zeros(b, dtype=np.int64)
        self.orphan = np.zeros(b, dtype=bool)
        self.trades_completed = np.zeros(b, dtype=np.int64)
        self.infeasible_plans = np.zeros(b, dtype=np.int64)
        self.hazard = np.zeros(b, dtype=bool)
        self.lateness = np.zeros(b)  # held plan age of the followers heard, in extra periods
        self.hold_level = np.zeros(b, dtype=np.int64)
        self.waiting = np.zeros(b, dtype=bool)  # holding the shape point for a trade
        self.link_age_s = np.zeros(b)  # held age of the robots' plans heard, s
        self.separation = SeparationLayer(config.separation, self.solver)
        self._continuations: dict[int, FloatArray] = {}
        # The continuation operators rest on the solver's exact feasible projection, some
        # 15 ms of rational arithmetic the first time: done here, before the flight, not at
        # the first late plan in the middle of a replan (a planning deadline is 25 ms).
        self.solver.project_feasible(np.zeros((len(self.solver.kappa), self.solver.nodes.size)))
        self._no_continuation = np.zeros((1, 1, AXES, p))  # the target kernel's "none late"
        self._no_profile = np.zeros(p)
        self._qp = BoundedQP()  # the bounded replans' QP, set up once (planner.BoundedQP)
        self.safety = LayerCounters.zeros(b)
        self.activity = ActivityLog(b)  # what the layer and the holds did over time (plots)
        self.assumptions = AssumptionMonitor(
            config.separation, b, senders, config.order, config.horizon_s, config.plan_period_s
        )
        if not 0.0 <= config.leader_weight_floor <= 1.0:
            raise InvalidParameter(
                f"leader_weight_floor must be in [0, 1], got {config.leader_weight_floor!r}"
            )
        if config.confidence not in POLICIES:
            raise InvalidParameter(
                f"confidence must be one of {POLICIES}, got {config.confidence!r}"
            )
        gate = np.zeros(GATE_PARAMS)  # zform.kernels.confidence.gate
        gate[GATE_HAZARD_RADIUS] = config.hazard_radius_m
        gate[GATE_STALE] = config.stale_s
        gate[GATE_RANGE] = config.range_m
        gate[GATE_PERIOD] = config.plan_period_s
        gate[GATE_LATE_TOLERANCE] = LATE_TOLERANCE_PERIODS
        gate[GATE_RELEASE] = LATENESS_RELEASE_PER_PLAN
        gate[GATE_LEADER_FLOOR] = config.leader_weight_floor
        gate[GATE_DISTANCE_POLICY] = config.confidence == "distance"
        gate[GATE_ROBOT_LEADER] = config.leader_mode == "robot"
        gate[GATE_MAX_HOLD_HOPS] = MAX_HOLD_HOPS
        gate[GATE_HOLD_WAITING] = HOLD_WAITING
        gate[GATE_DISTANCE_FLOOR] = DISTANCE_WEIGHT_FLOOR
        self._gate_params = gate
        self._exchange_params = np.zeros(EXCHANGE_PARAMS)  # zform.kernels.trade.exchange
        self._exchange_params[EXCHANGE_TIMEOUT] = config.trade_timeout_s
        self._exchange_params[EXCHANGE_PERIOD] = config.plan_period_s
        self._exchange_params[EXCHANGE_OFF_GOAL] = OFF_GOAL_M
        self._exchange_params[EXCHANGE_HOLD_AGE] = TRADE_HOLD_AGE_PERIODS

    @property
    def plan_coefficients(self) -> FloatArray:
        """(B, 4, p+1) monomial coefficients of the current plans, local time from plan_t0."""
        return self._plan[0]

    @property
    def plan_t0(self) -> FloatArray:
        """(B,) time origins of the current plans, s."""
        return self._plan[1]

    # ------------------------------------------------------------------ mocap
    def on_pose(self, t: float, position: FloatArray, attitude: FloatArray) -> None:
        """Feed mocap poses (B, 3) m and (B, 4) quaternions taken at time t."""
        est = self.estimator.update(position, yaw_of(attitude), t)
        self.estimate_position = est.position
        self.estimate_velocity = est.velocity
        self.estimate_acceleration = est.acceleration
        self.attitude = attitude

    # ------------------------------------------------------------------ planning
    def plan(
        self,
        t: float,
        view: NeighbourView,
        flying_dead: BoolArray | None = None,
        dead_position: FloatArray | None = None,
    ) -> PlanBroadcast:
        """One 40 Hz replan for every robot of the batch; returns the plan broadcasts.

        ``flying_dead`` (B, K) marks senders declared dead whose vehicles are still in the
        air (failsafe hover and descent, reported by the world). A dead robot is an
        obstacle the formation knows nothing about: a robot within ``hazard_radius_m`` of
        one freezes its shape point where its plan is (no shape progress, no trade) and keeps
        following the group, until the dead robot has landed or is out of that radius;
        holds spread to robots near a holding one (up to MAX_HOLD_HOPS), as a holding robot
        leaves the common schedule. ``dead_position`` (B, K, 3) is where each dead vehicle
        is (the world's mocap); NaN rows, or None, fall back to its last broadcast position.
        """
        cfg = self.config
        sched = self.schedule
        solver = self.solver
        b = self.size
        k = self.senders
        latest = view.latest
        ids = np.arange(k)
        tb = np.full(b, t)
        # The state this replan starts from, read once: poses may keep arriving meanwhile.
        position, velocity = self.estimate_position, self.estimate_velocity
        coefficients, plan_t0 = self._plan

        # Slot map at a transition start (ShapeSchedule.slot_maps: the trades the shapes decide).
        idx = sched.active(float(t))
        new_shape = idx > self.shape_index
        if np.any(new_shape):
            # Every slot number this robot holds, its own and those of a trade under way,
            # moves to the new shape's numbering together (the handshake goes on unchanged).
            until = np.maximum(self.shape_index, idx)
            relabel = lambda v: sched.relabel(v, self.shape_index, until)  # noqa: E731
            self.slot = relabel(self.slot)
            self.trade = replace(
                self.trade, slot=self.slot.copy(), give=relabel(self.trade.give),
                take=relabel(self.trade.take),
            )  # fmt: skip
            self.shape_index = until

        # One compiled pass (zform.kernels.confidence.gate) for who this robot hears and
        # how much it trusts each:
        # - Near a dead robot still in the air: hold where the plan is now (see docstring).
        #   A holding robot no longer follows the schedule the others assume (Algorithm 2's
        #   synchronous interpolation), so robots near it hold too: level 1 near a dead
        #   robot, level k + 1 near a holding robot of level k, up to MAX_HOLD_HOPS. The cap
        #   also dissolves holds that only support each other once the dead robot has landed.
        # - Who leads: the lowest-id live robot when the leader is a robot (failover).
        # - Neighbourhood N_i: robots within h (A3), by broadcast states; the virtual leader
        #   is a reference every robot is given, not a body: it is never range-gated.
        # - Stability at δ = 1/40 s needs enough confidence in the leader (confidence.py),
        #   the more so the older the followers' plans are: late plans weigh less (the
        #   weight goes to the leader, whose reference every robot shares). Their lateness
        #   is held, and released slowly (LATENESS_RELEASE_PER_PLAN): with losses the age
        #   jumps from tick to tick, and weights switching at that rate destabilise the loop
        #   the floor is meant to keep stable.
        was = self.hazard
        gate = self._gate(t, position, view, flying_dead, dead_position)
        self.hold_level = gate.hold_level
        self.hazard = (gate.hold_level > 0) & (gate.hold_level <= MAX_HOLD_HOPS)
        usable, in_range, mask, c = gate.usable, gate.in_range, gate.mask, gate.weights
        distance = gate.distance
        leader = self.role == ROLE_LEADER
        entering = self.hazard & ~was
        if np.any(entering):
            # The plan lags the shape point (by 2/3 s at constant speed with κ of Sect. V):
            # holding the shape point would carry the robot on toward the obstacle.
            here = evaluate_rows(coefficients, t - plan_t0, self._deriv[:1])[0]
            g_now = self.trajectory.evaluate(t)
            held = sched.to_body(here - g_now[None, :], t)  # shape points are in its frame
            self.shape_point = np.where(entering[:, None], held, self.shape_point)

        # Own shape point q_i(t) by eq. (8) toward the goal of the owned slot (hold in transit).
        # Eq. (8) with Algorithm 2 assumes trades take no time; while a trade of this robot is
        # wanted or under way, it holds its shape point rather than fly on toward a goal it
        # may be about to give away (docs/safety.md §5), and catches up by eq. (8) after.
        # Neighbours' shape points at t from their broadcast ones (eq. (8) is common knowledge):
        # a message sent before a change's start numbers the slots of the shape before it; a
        # holding neighbour stays at its broadcast shape point (it froze it). Trades (eq. (9))
        # compare the goals of the slots, also of a robot waiting for one; a robot holding
        # near a dead one offers its shape point, as it cannot move on.
        points = sched.shape_points(
            t, self.shape_index, self.shape_point, self.shape_time, self.slot, self.hazard,
            self.waiting, latest, MAX_HOLD_HOPS,
        )  # fmt: skip
        q, goal = points.q, points.goal
        self.shape_point, self.shape_time = q, tb
        robot_sender = latest.role != ROLE_VIRTUAL

        # Continuity values d (eq. (6) constraints): derivatives 0..l-1 at t_c.
        local = t - plan_t0
        own = evaluate_rows(coefficients, local, self._deriv)  # (D, B, 4)
        d = np.moveaxis(own[: cfg.continuity], 0, -1)  # (B, 4, l)
        if cfg.continuity_source == "state":
            d = d.copy()
            d[:, :3, 0] = position
            if cfg.continuity >= 2:
                d[:, :3, 1] = velocity

        # Target τ_i = Σ_j c_ij (α_j - γ_ij), γ_ij = Q_j - Q_i over the horizon (docs/model.md §1),
        # with the shape terms over the horizon; in the heading frame their combination is
        # turned by R(ψ) at each time of the horizon (ShapeSchedule.horizon_offsets).
        heading = sched.heading is not None
        goal_next = points.goal_next
        if heading:
            beta1 = beta2 = self._no_profile
        else:
            beta1, beta2 = sched.horizon_profiles(t, solver)  # (P,), (P,)
        tau, dq, dg, dn = self._target(t, latest, c, mask, points, beta1, beta2, not heading)
        if heading:
            tau += sched.horizon_offsets(t, solver, dq, dg, dn)

        # The leader tracks the group trajectory from its slot (Sect. II-C).
        if np.any(leader):
            g = project_trajectory(self.trajectory, t, solver)  # (4, P)
            if heading:
                lt = g[None] + sched.horizon_offsets(t, solver, q, goal - q, goal_next - goal)
            else:
                lt = (
                    g[None]
                    + (goal - q)[:, :, None] * beta1
                    + (goal_next - goal)[:, :, None] * beta2
                )
                lt[..., 0] += q
            tau = np.where(leader[:, None, None], lt, tau)
        # An orphan (no neighbour, no leader in range) holds where its plan is now.
        if np.any(self.orphan):
            hold = np.zeros_like(tau)
            hold[..., 0] = own[0]
            tau = np.where(self.orphan[:, None, None], hold, tau)

        alpha = solver.solve(tau, d) if cfg.bounds is None else self._solve_bounded(tau, d)
        # The separation layer (zform.team.separation): keep apart from every robot heard,
        # by its last plan and the age of that plan, whatever the formation asks for.
        # Heard robots, gated by h at where their plans put them now (their broadcast
        # position is as old as the message: a fast neighbour would slip out of the gate).
        now_j = positions_now(latest.coefficients, t - latest.t0, solver.horizon)
        predicted_gap = np.linalg.norm(now_j - position[:, None, :], axis=-1)
        keep_apart = (
            view.valid
            & view.alive
            & robot_sender
            & (ids[None, :] != self.robot_ids[:, None])
            & (np.minimum(distance, predicted_gap) <= cfg.range_m)
        )
        outcome = self.separation.apply(
            alpha, d, Neighbours(latest.coefficients, t - latest.t0, keep_apart)
        )
        alpha = outcome.coefficients
        self.safety.record(outcome, self.alive, cfg.plan_period_s)
        shifted_by = np.where(outcome.filtered & self.alive, outcome.shift_m, 0.0)
        self.activity.update(t, shifted_by, np.where(self.alive, self.hold_level, 0))
        self.assumptions.check(
            t, latest, keep_apart & self.alive[:, None], own[0, :, :3], position, self.safety
        )
        self._plan = (
            np.where(self.alive[:, None, None], alpha, coefficients),
            np.where(self.alive, t, plan_t0),
        )

        # Algorithm 2 with the two-sided handshake (zform.assignment).
        self._trade(t, view, latest, usable, in_range, points)

        self.seq += 1
        return self.broadcast(position, velocity)

    def _gate(
        self,
        t: float,
        position: FloatArray,
        view: NeighbourView,
        flying_dead: BoolArray | None,
        dead_position: FloatArray | None,
    ) -> _Gate:
        """The gating and weights of a replan (zform.kernels.confidence.gate); updates the
        role, the leader, the held lateness and link age, the neighbour count and orphans."""
        b, k = self.size, self.senders
        latest = view.latest
        out = _Gate(
            hold_level=np.empty(b, dtype=np.int64), distance=np.empty((b, k)),
            usable=np.empty((b, k), dtype=bool), in_range=np.empty((b, k), dtype=bool),
            mask=np.empty((b, k), dtype=bool), weights=np.empty((b, k)),
        )  # fmt: skip
        role, leader_id = self.role.copy(), self.leader_id.copy()
        lateness, link_age = self.lateness.copy(), self.link_age_s.copy()
        count = np.empty(b, dtype=np.int64)
        orphan = np.empty(b, dtype=bool)
        if flying_dead is None:
            flying_dead = np.zeros((b, k), dtype=bool)
        if dead_position is None:
            dead_position = np.full((b, k, 3), np.nan)
        status = kernels().confidence_gate(
            float(t), self.robot_ids, position, self.waiting, view.valid, view.alive,
            latest.position, latest.t0, latest.role, latest.hold, latest.seq,
            np.asarray(flying_dead, dtype=bool), np.asarray(dead_position, dtype=np.float64),
            _FOLLOWER_BOUND, self._gate_params, out.hold_level, role, leader_id, lateness,
            link_age, out.distance, out.usable, out.in_range, out.mask, out.weights, count,
            orphan,
        )  # fmt: skip
        if status == GATE_BAD_DISTANCE:
            raise InvalidParameter("distances of masked neighbours must be finite and >= 0 m")
        self.role, self.leader_id = role, leader_id
        self.lateness, self.link_age_s = lateness, link_age
        self.neighbour_count, self.orphan = count, orphan
        return out

    def _target(
        self,
        t: float,
        latest: PlanBroadcast,
        c: FloatArray,
        weighed: BoolArray,
        points: ShapePoints,
        beta1: FloatArray,
        beta2: FloatArray,
        shape_terms: bool,
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """The target τ (B, 4, P) of the senders ``weighed`` (B, K) by ``c``, and the shape
        terms' weights dq, dg, dn (B, 4), in one compiled pass (zform.kernels.target); with
        ``shape_terms`` τ includes ``dq e_0 + dg β1 + dn β2``.

        A plan up to one period late is shifted (eq. (7)'s Y: the paper evaluates it one δ past
        its horizon, which is harmless). An older plan of a robot (the leader robot too) is
        evaluated only up to the end of its own horizon and continued past it at its final
        velocity (``separation.predict``): the QP leaves a robot's plan free after t_h, and an
        order-10 polynomial diverges there (metres within half a second). The virtual
        leader's plan is shifted at any age: it is the projection of g, an order-7 spline, so
        its extrapolation is g's own within a spline piece (docs/safety.md §6). The senders
        not weighed have confidence 0 and are skipped: a sender never heard, or dead, has a
        plan that only grows older, and continuing it would build a new operator on every
        replan for nothing.
        """
        coefficients = latest.coefficients
        b, k, _, p = coefficients.shape
        age = t - latest.t0
        limit = self.config.plan_period_s * (1.0 + LATE_TOLERANCE_PERIODS)
        late = (age > limit) & (latest.role != ROLE_VIRTUAL) & weighed
        continued = self._no_continuation
        if np.any(late):
            continued = np.zeros((b, k, AXES, p))
            keys = np.rint(age[late] / CONTINUATION_QUANTUM_S).astype(np.int64)
            rows = coefficients[late]  # (L, 4, P)
            result = np.empty_like(rows)
            for key in np.unique(keys):
                pick = keys == key
                result[pick] = rows[pick] @ self._continuation(int(key)).T
            continued[late] = result
        tau = np.empty((b, AXES, p))
        dq, dg, dn = np.empty((b, AXES)), np.empty((b, AXES)), np.empty((b, AXES))
        binom, exponent = shift_tables(p)
        kernels().target(
            c, coefficients, age, weighed, late, continued, binom, exponent, points.q,
            points.goal, points.goal_next, points.q_j, points.goal_j, points.goal_next_j,
            beta1, beta2, shape_terms, tau, dq, dg, dn,
        )  # fmt: skip
        return tau, dq, dg, dn

    def _continuation(self, key: int) -> FloatArray:
        """(P, P) map from a plan's coefficients to the follower-QP image of its continuation
        (``FollowerSolver.project_feasible``), for an age of ``key`` quanta (cached: ages repeat
        from one replan to the next). The QP responds to the image exactly as to the
        continued trajectory itself."""
        op = self._continuations.get(key)
        if op is None:
            solver = self.solver
            basis = np.eye(solver.order + 1)[:, None, :]  # (P, 1, P): one monomial per row
            p, v, a = predict(
                basis,
                np.full(basis.shape[0], key * CONTINUATION_QUANTUM_S),
                solver.nodes,
                solver.horizon,
            )
            samples = np.stack([p, v, a][: len(solver.kappa)], axis=-1)  # (P, Q, 1, D)
            samples = np.moveaxis(samples[:, :, 0], 1, -1)  # (P, D, Q)
            op = solver.project_feasible(samples).T  # column m: the image of monomial m
            if len(self._continuations) < CONTINUATION_CACHE:
                self._continuations[key] = op
        return op

    def _solve_bounded(self, tau: FloatArray, d: FloatArray) -> FloatArray:
        """piqp per robot when bounds apply; the safe plan when the QP is infeasible."""
        bounds = self.config.bounds
        assert bounds is not None
        out = np.empty_like(tau)
        for b in range(tau.shape[0]):
            try:
                out[b] = solve_constrained(tau[b], d[b], bounds, self.solver, self._qp)
            except InfeasiblePlan:
                self.infeasible_plans[b] += 1
                out[b] = safe_plan(d[b], self.solver)
        return out

    def _trade(
        self,
        t: float,
        view: NeighbourView,
        latest: PlanBroadcast,
        usable: BoolArray,
        in_range: BoolArray,
        points: ShapePoints,
    ) -> None:
        """Algorithm 2's handshake step, on the shape points, goals and slots of ``points``
        (the neighbours' slots moved to this robot's shape), in one compiled pass
        (zform.kernels.trade.exchange):

        - eq. (9) for every neighbour in range: trade iff v_ij . w_ij < 0. Every robot trades,
          the leader included: its slot is an offset from g(t) like any other (a leader that
          could not trade would block the followers' paths through it).
        - Algorithm 2 runs while a transition is under way, and also while a robot is still
          off its goal after one (a safety hold delayed it): crossing paths need trades then
          too. A robot holding near a dead one proposes nothing.
        - A proposal waits for the partner's answer: one round trip, two of the link's ages.
        - On a link as fast as the paper's, a trade completes in a few plan periods and nobody
          needs to wait for it (Algorithm 2 as published); on a slower one a robot whose trade
          is wanted or under way holds its shape point (``waiting``, docs/safety.md §5).
        """
        state = self.trade
        packed = pack_trade_state(state)
        out = np.empty_like(packed)
        since = np.empty(self.size)
        waiting = np.empty(self.size, dtype=bool)
        busy = kernels().trade_exchange(
            float(t), self.robot_ids, self.role, self.slot, self.alive, self.hazard,
            self.link_age_s, bool(self.schedule.in_transition(t)), points.q,
            points.trade_goal, points.q_j, points.trade_goal_j, usable, in_range, view.alive,
            latest.role, latest.slot, points.slot_j, latest.trade_phase, latest.trade_partner,
            latest.trade_epoch, points.give_j, points.take_j, self._exchange_params,
            packed, state.since, out, since, waiting,
        )  # fmt: skip
        if busy:
            self.trade = unpack_trade_state(out, since)
            self.trades_completed += self.trade.trades - state.trades
            self.slot = self.trade.slot.copy()
        self.waiting = waiting

    def broadcast(
        self, position: FloatArray | None = None, velocity: FloatArray | None = None
    ) -> PlanBroadcast:
        """The current plan messages of the batch; the state broadcast is the estimate, or
        ``position``/``velocity`` (the state the last replan started from)."""
        tr = self.trade
        coefficients, plan_t0 = self._plan
        return PlanBroadcast(
            robot_id=self.robot_ids.copy(),
            seq=self.seq.copy(),
            t0=plan_t0.copy(),
            coefficients=coefficients.copy(),
            position=(self.estimate_position if position is None else position).copy(),
            velocity=(self.estimate_velocity if velocity is None else velocity).copy(),
            slot=self.slot.copy(),
            shape_point=self.shape_point.copy(),
            goal_point=np.where(
                (self.hold_level > 0)[:, None],
                self.shape_point,
                self.schedule.goal(self.shape_index, self.slot, hold=self.shape_point),
            ),
            role=self.role.copy(),
            trade_phase=np.asarray(tr.phase, dtype=np.int64).copy(),
            trade_partner=np.asarray(tr.partner, dtype=np.int64).copy(),
            trade_epoch=np.asarray(tr.epoch, dtype=np.int64).copy(),
            trade_give=np.asarray(tr.give, dtype=np.int64).copy(),
            trade_take=np.asarray(tr.take, dtype=np.int64).copy(),
            hold=self.hold_level.copy(),
        )

    # ------------------------------------------------------------------ control
    def reference(self, t: float) -> FloatArray:
        """Plan derivatives 0..3 at t: (4, B, 4) — position, velocity, acceleration, jerk."""
        coefficients, t0 = self._plan  # one read: see __init__
        return evaluate_rows(coefficients, t - t0, self._deriv[:4])

    def command(self, t: float) -> AttitudeCommand:
        """SE(3) control toward the plan at t (Lee et al. 2010, flatness feed-forward)."""
        ref = self.reference(t)
        return position_control(
            self.estimate_position,
            self.estimate_velocity,
            self.attitude,
            ref[0, :, :3],
            ref[1, :, :3],
            ref[2, :, :3],
            ref[3, :, :3],
            ref[0, :, 3],
            ref[1, :, 3],
            self.config.vehicle,
            self.config.gains,
        )


def virtual_leader_reference(
    trajectory: Trajectory, solver: FollowerSolver, t: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The virtual leader's plan at t: the projection of g over the horizon (docs/model.md
    §6) as (4, p+1) coefficients, with g(t) and g'(t), (3,) each."""
    exact = window_polynomial(trajectory, float(t), float(solver.horizon), solver.order)
    if exact is not None:
        # g is this polynomial over the horizon: its first two coefficients are g(t), g'(t).
        return exact, exact[:3, 0].copy(), exact[:3, 1].copy()
    coefficients = sampled_projection(trajectory, t, solver)
    return coefficients, trajectory.evaluate(t)[:3], trajectory.evaluate(t, 1)[:3]


def virtual_leader_broadcast(
    trajectory: Trajectory, solver: FollowerSolver, t: float, seq: int, shape: tuple[int, ...] = ()
) -> PlanBroadcast:
    """The virtual leader's plan message (:func:`virtual_leader_reference`), as rows of a
    broadcast batch of ``shape``."""
    out = PlanBroadcast.empty(shape, solver.order)
    coefficients, position, velocity = virtual_leader_reference(trajectory, solver, t)
    out.coefficients[...] = coefficients
    out.position[...] = position
    out.velocity[...] = velocity
    out.t0[...] = t
    out.seq[...] = seq
    out.role[...] = ROLE_VIRTUAL
    out.robot_id[...] = 0
    out.slot[...] = -1
    return out
