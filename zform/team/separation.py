"""The separation layer: every robot keeps its distance from what it hears, however late.

Algorithm 2 keeps robots apart only while trades happen at once; with a slow or lossy link a
trade completes after the two robots have closed in (docs/safety.md). This layer is the
guarantee behind it. It runs inside each robot's replan (:meth:`AgentBatch.plan`), after the
follower QP, from the robot's own plan and the plans its neighbours broadcast, each with its
sender's time stamp t0, so the age of every piece of information is known. It never reads
another robot's true position.

Per robot i and replan at t (docs/safety.md, sections 2-4):

1. **Predict.** A neighbour j's position over i's horizon is j's last plan heard, evaluated
   in j's local time ``t - t0_j + s`` up to the end of j's own horizon and continued past it
   at the end state's velocity (:func:`predict`); never the raw polynomial beyond its horizon,
   where an order-10 polynomial diverges.
2. **Margin.** The prediction errs by at most ``rho_j = e_j + A_dev a_j^2 / 2 + |v_j| c``:
   tracking error, a neighbour departing from its last plan heard with an acceleration of
   at most A_dev for the age ``a_j = t - t0_j``, and the residual clock offset c. Robot i
   keeps its own plan at least ``D_ij = D_sep + e_i + rho_j`` from the prediction.
3. **Barrier.** With ``h = |p_i - p_j| - D_ij``, the plan must satisfy
   ``h'' + 2 k h' + k^2 h >= 0`` (a second-order control barrier function, critically
   damped): h can then only approach 0, never cross it. The flight box and the minimum
   altitude are barriers of the same form.
4. **Filter.** If the QP's plan satisfies every barrier over the horizon it is kept
   unchanged. Otherwise the robot's reference is simulated as a double integrator over the
   horizon, tracking the QP's plan and filtered at each step by the least change of
   acceleration that satisfies every barrier (Hildreth's projections), within an
   acceleration authority A; the filtered trajectory is projected back onto an order-p plan
   with the QP's continuity (:meth:`FollowerSolver.project_feasible`,
   :meth:`FollowerSolver.solve`).
   So the plan a robot broadcasts is the one it flies, and its neighbours predict it.

Each robot takes the whole constraint on itself, without relying on its neighbour to do its
share: two robots that both run it keep apart with margin to spare, and a robot whose
neighbour does not react (late, or its layer off) still keeps apart as long as the
neighbour stays within its margin. The assumptions (maximum age, A_dev, tracking error,
clock offset) are checked at run time by :class:`AssumptionMonitor`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from zform.kernels import kernels, layout
from zform.planner import FollowerSolver
from zform.polynomials import common_value
from zform.scenario import SeparationConfig
from zform.team.broadcast import PlanBroadcast

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

XYZ = 3
#: Tolerance of the barrier check on the QP's plan, m/s^2: a plan within it is kept as is.
CHECK_TOLERANCE = 1e-9
#: Hildreth sweeps per step; each sweep projects onto every neighbour's half-space in turn.
PROJECTION_SWEEPS = 3
#: Gains with which the simulated reference tracks the QP's plan (double pole at -4 1/s).
TRACK_KP = 16.0
TRACK_KD = 8.0


@dataclass
class FilterOutcome:
    """What the layer did at one replan, per robot (B,).

    Attributes
    ----------
    coefficients : (B, 4, p+1) the plans to fly (the QP's where ``filtered`` is False)
    filtered : bool, the plan was changed
    change_mps2 : largest change of the acceleration reference over the horizon, m/s^2
    shift_m : largest distance between the filtered plan and the QP's over the horizon, m
    """

    coefficients: FloatArray
    filtered: BoolArray
    change_mps2: FloatArray
    shift_m: FloatArray


@dataclass(frozen=True)
class Neighbours:
    """The neighbours a robot keeps apart from, (B, K) rows.

    Attributes
    ----------
    coefficients : (B, K, 4, p+1) last plan heard per sender, local time from its t0
    age_s : (B, K) t - t0 of that plan, s
    mask : (B, K) bool, senders to keep apart from (robots heard, alive, not self)
    """

    coefficients: FloatArray
    age_s: FloatArray
    mask: BoolArray


def predict(
    coefficients: FloatArray,
    age_s: FloatArray,
    times_s: FloatArray,
    horizon_s: float,
    extrapolation_s: float = 0.0,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Position, velocity and acceleration of plans at ``age + times``, continued past t_h.

    A plan is evaluated in its own local time ``u = age + s`` while ``u <= t_h``; beyond its
    horizon the sender is assumed to go on at the velocity its plan ends with (acceleration
    0): a bounded continuation, where the polynomial itself would diverge.

    Parameters
    ----------
    coefficients : (..., A, p+1) monomial coefficients (A axes)
    age_s : (...) s, broadcast against the leading axes
    times_s : (S,) s, offsets from now
    horizon_s : t_h

    Returns
    -------
    three (..., S, A) arrays: position, velocity, acceleration.
    """
    terms = coefficients.shape[-1]
    age = np.asarray(age_s, dtype=np.float64)
    shared = common_value(age, coefficients.shape[:-2])
    if shared is not None:
        # One age for every plan (the simulator's synchronous replans): one (S, n) basis,
        # and one matrix product for all the plans instead of a small one per plan.
        basis = time_basis(np.asarray(shared), times_s, horizon_s, terms, extrapolation_s)
        return _predict_shared(basis, coefficients)
    basis = time_basis(age, times_s, horizon_s, terms, extrapolation_s)
    return predict_on(basis, coefficients)


def positions_now(coefficients: FloatArray, age_s: FloatArray, horizon_s: float) -> FloatArray:
    """:func:`predict`'s positions of plans (B, K, 4, p+1) at their ages (B, K) and no offset:
    where each sender is now by its plan, (B, K, 3); compiled (zform.kernels.separation)."""
    out = np.empty((*age_s.shape, XYZ))
    kernels().separation_positions(coefficients, age_s, horizon_s, out)
    return out


@dataclass(frozen=True)
class TimeBasis:
    """What :func:`predict` evaluates plans with at given ages and sample times: the monomials
    and their first two derivatives at the local times (clamped to the end of the horizon),
    and how far past that end each time lies. It depends on the times only, so a caller whose
    times repeat (its own new plan, at age 0) keeps one (SeparationLayer)."""

    powers: FloatArray  # (..., S, n)
    d1: FloatArray
    d2: FloatArray
    beyond: FloatArray  # (..., S) s past t_h (+ extrapolation), 0 inside


def time_basis(
    age_s: FloatArray,
    times_s: FloatArray,
    horizon_s: float,
    terms: int,
    extrapolation_s: float = 0.0,
) -> TimeBasis:
    """The :class:`TimeBasis` of :func:`predict`'s arguments (``terms`` = p + 1)."""
    u = age_s[..., None] + times_s  # (..., S)
    end = horizon_s + extrapolation_s
    inside = np.minimum(u, end)
    beyond = np.maximum(u - end, 0.0)
    k = np.arange(terms, dtype=np.float64)
    # u^0 .. u^p by repeated products: a pow per element cost most of the simulator's
    # predictions of its thousands of neighbour plans.
    powers = np.empty((*inside.shape, terms))  # (..., S, n)
    powers[..., 0] = 1.0
    for j in range(1, terms):
        np.multiply(powers[..., j - 1], inside, out=powers[..., j])
    d1 = np.zeros_like(powers)
    d1[..., 1:] = k[1:] * powers[..., :-1]
    d2 = np.zeros_like(powers)
    d2[..., 2:] = (k[2:] * (k[2:] - 1.0)) * powers[..., :-2]
    return TimeBasis(powers=powers, d1=d1, d2=d2, beyond=beyond)


def predict_on(
    basis: TimeBasis, coefficients: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`predict` with its times' basis given: (..., S, A) position, velocity,
    acceleration of ``coefficients`` (..., A, p+1)."""
    # Batched matrix products (..., S, n) @ (..., n, A): einsum's generic loop was half of the
    # simulator's time in the separation layer.
    c = np.swapaxes(coefficients, -1, -2)
    p = np.matmul(basis.powers, c)
    v = np.matmul(basis.d1, c)
    a = np.matmul(basis.d2, c)
    return _continued(basis, p, v, a)


def _continued(
    basis: TimeBasis, p: FloatArray, v: FloatArray, a: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The samples past the horizon on at the plan's end velocity (acceleration 0); the
    extra passes only where some sample lies past it (most windows end inside)."""
    past = basis.beyond > 0.0
    if not np.any(past):
        return p, v, a
    return p + basis.beyond[..., None] * v, v, np.where(past[..., None], 0.0, a)


def _predict_shared(
    basis: TimeBasis, coefficients: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`predict_on` for one (S, n) basis that every plan shares."""
    samples, terms = basis.powers.shape
    stacked = np.concatenate([basis.powers, basis.d1, basis.d2]).T  # (n, 3S)
    out = coefficients.reshape(-1, terms) @ stacked  # (... * A, 3S)
    out = np.moveaxis(out.reshape(*coefficients.shape[:-1], 3, samples), -3, -1)
    return _continued(basis, out[..., 0, :, :], out[..., 1, :, :], out[..., 2, :, :])


def _barrier_bounds(
    config: SeparationConfig,
    p: FloatArray,
    v: FloatArray,
    pj: FloatArray,
    vj: FloatArray,
    aj: FloatArray,
    margin: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Half-spaces ``n . u >= b`` on robot i's acceleration u, one per neighbour.

    p, v : (..., 3) robot i; pj, vj, aj : (..., K, 3) neighbours' predictions; margin (..., K).
    Returns unit normals n (..., K, 3) pointing from j to i, and b (..., K), from
    ``h'' + 2 k h' + k^2 h >= 0`` with ``h = |p - pj| - margin``.
    """
    dp = p[..., None, :] - pj
    dv = v[..., None, :] - vj
    dist = np.sqrt(np.einsum("...i,...i->...", dp, dp))
    dist = np.maximum(dist, 1e-6)
    n = dp / dist[..., None]
    h = dist - margin
    hd = np.einsum("...i,...i->...", n, dv)
    tangential = (np.einsum("...i,...i->...", dv, dv) - hd * hd) / dist
    k = config.gain
    b = np.einsum("...i,...i->...", n, aj) - tangential - 2.0 * k * hd - k * k * h
    return n, b


def _wall_bounds(
    config: SeparationConfig, p: FloatArray, v: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Per-axis acceleration bounds lo <= u <= hi that keep the box (same barrier form)."""
    k = config.gain
    lo_wall = np.asarray(config.box_min) + config.wall_margin_m
    hi_wall = np.asarray(config.box_max) - config.wall_margin_m
    # h = p - lo_wall >= 0: u >= -2 k v - k^2 h; h = hi_wall - p: u <= -2 k v + k^2 h.
    lo = -2.0 * k * v - k * k * (p - lo_wall)
    hi = -2.0 * k * v + k * k * (hi_wall - p)
    return lo, np.maximum(hi, lo)


def _project(
    u_nom: FloatArray,
    n: FloatArray,
    b: FloatArray,
    active: BoolArray,
    lo: FloatArray,
    hi: FloatArray,
    limit: float,
) -> FloatArray:
    """The least change of u_nom (R, 3) with ``n . u >= b`` where active, inside the box
    bounds and the authority ``|u| <= limit`` (Hildreth's method, a few sweeps)."""
    u = u_nom.copy()
    lam = np.zeros(b.shape)
    b = np.where(active, b, -np.inf)
    for _ in range(PROJECTION_SWEEPS):
        for j in range(b.shape[-1]):
            nj = n[:, j]
            gap = b[:, j] - np.einsum("ri,ri->r", nj, u)
            new = np.maximum(0.0, lam[:, j] + np.where(np.isfinite(gap), gap, -np.inf))
            u = u + (new - lam[:, j])[:, None] * nj
            lam[:, j] = new
        u = np.minimum(np.maximum(u, lo), hi)
    norm = np.sqrt(np.einsum("ri,ri->r", u, u))
    scale = np.minimum(1.0, limit / np.maximum(norm, 1e-12))
    return u * scale[:, None]


def check_params(config: SeparationConfig) -> FloatArray:
    """``config`` packed as the check kernel reads it (zform.kernels.separation)."""
    params = np.zeros(layout.SEPARATION_PARAMS)
    params[layout.GAIN] = config.gain
    params[layout.SEPARATION] = config.separation_m
    params[layout.TRACKING] = config.tracking_error_m
    params[layout.DEVIATION] = config.deviation_accel
    params[layout.CLOCK] = config.clock_offset_s
    params[layout.WALL_MARGIN] = config.wall_margin_m
    params[layout.TOLERANCE] = CHECK_TOLERANCE
    params[layout.BOX_MIN : layout.BOX_MIN + 3] = config.box_min
    params[layout.BOX_MAX : layout.BOX_MAX + 3] = config.box_max
    return params


@dataclass
class SeparationLayer:
    """The layer for one solver (order, horizon): precomputed sample times and operators."""

    config: SeparationConfig
    solver: FollowerSolver
    _steps: FloatArray = field(init=False, repr=False)
    _node_step: NDArray[np.intp] = field(init=False, repr=False)
    _node_offset: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        count = max(2, math.ceil(self.solver.horizon / self.config.step_s))
        h = self.solver.horizon / count
        self._steps = np.arange(count, dtype=np.float64) * h
        nodes = self.solver.nodes
        step = np.minimum(np.maximum((nodes / h).astype(np.intp), 0), count - 1)
        self._node_step = step
        self._node_offset = nodes - self._steps[step]
        # New plans at age 0 on the layer's steps: the same basis at every replan, (1, S, n),
        # broadcast over however many plans are evaluated at once.
        self._own_basis = time_basis(
            np.zeros(1), self._steps, self.solver.horizon, self.solver.order + 1
        )
        self._params = check_params(self.config)

    def _own_samples(self, alpha: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:func:`predict` of new plans (R, 3, p+1) at age 0 on the layer's steps."""
        return predict_on(self._own_basis, alpha)

    @property
    def step_s(self) -> float:
        return float(self._steps[1] - self._steps[0])

    def apply(self, alpha: FloatArray, d: FloatArray, neighbours: Neighbours) -> FilterOutcome:
        """Filter the QP's plans ``alpha`` (B, 4, p+1).

        ``d`` (B, 4, l) are the plans' continuity values (position, velocity, acceleration
        at local time 0); the filtered plans keep them.
        """
        b = alpha.shape[0]
        out = FilterOutcome(
            coefficients=alpha,
            filtered=np.zeros(b, dtype=bool),
            change_mps2=np.zeros(b),
            shift_m=np.zeros(b),
        )
        cfg = self.config
        if not cfg.enabled or b == 0:
            return out
        # The plans on the layer's steps, the neighbours' predictions and margins, and the
        # barriers over the horizon, in one compiled pass (zform.kernels.separation).
        k_count = neighbours.mask.shape[1]
        count = self._steps.shape[0]
        own = np.empty((3, b, 1, count, XYZ))
        pj, vj, aj = (np.empty((b, k_count, count, XYZ)) for _ in range(3))
        margin = np.empty((b, k_count))
        bad = np.empty(b, dtype=bool)
        kernels().separation_check(
            alpha[:, None], neighbours.coefficients, neighbours.age_s, neighbours.mask,
            self._steps, self.solver.horizon, self._params,
            own[0], own[1], own[2], pj, vj, aj, margin, bad,
        )  # fmt: skip
        own_p, own_v, own_a = own[:, :, 0]
        if not np.any(bad):
            return out
        idx = np.nonzero(bad)[0]
        return self._simulate(alpha, d, idx, own_p, own_v, own_a, neighbours, margin, pj, vj, aj)

    def _simulate(
        self,
        alpha: FloatArray,
        d: FloatArray,
        idx: NDArray[np.intp],
        own_p: FloatArray,
        own_v: FloatArray,
        own_a: FloatArray,
        neighbours: Neighbours,
        margin: FloatArray,
        pj_all: FloatArray,
        vj_all: FloatArray,
        aj_all: FloatArray,
    ) -> FilterOutcome:
        cfg = self.config
        b = alpha.shape[0]
        steps = self._steps
        h = self.step_s
        count = steps.shape[0]
        r_count = idx.shape[0]
        # Neighbour predictions of the rows being filtered (zeros in rows without any
        # neighbour: those only meet the walls).
        pj, vj, aj = pj_all[idx], vj_all[idx], aj_all[idx]
        active = neighbours.mask[idx]
        marg = margin[idx]
        p = d[idx, :XYZ, 0].copy()
        v = d[idx, :XYZ, 1].copy() if d.shape[-1] > 1 else own_v[idx, 0].copy()
        traj_p = np.empty((r_count, count, XYZ))
        traj_v = np.empty_like(traj_p)
        traj_a = np.empty_like(traj_p)
        change = np.zeros(r_count)
        for s in range(count):
            u_nom = own_a[idx, s] + TRACK_KP * (own_p[idx, s] - p) + TRACK_KD * (own_v[idx, s] - v)
            n, bound = _barrier_bounds(cfg, p, v, pj[:, :, s], vj[:, :, s], aj[:, :, s], marg)
            lo, hi = _wall_bounds(cfg, p, v)
            u = _project(u_nom, n, bound, active, lo, hi, cfg.max_accel)
            change = np.maximum(
                change, np.sqrt(np.einsum("ri,ri->r", u - own_a[idx, s], u - own_a[idx, s]))
            )
            traj_p[:, s], traj_v[:, s], traj_a[:, s] = p, v, u
            p = p + v * h + 0.5 * u * h * h
            v = v + u * h
        # Samples at the projection's nodes from the piecewise-constant acceleration.
        k = self._node_step
        sigma = self._node_offset[None, :, None]
        node_p = traj_p[:, k] + traj_v[:, k] * sigma + 0.5 * traj_a[:, k] * sigma**2
        node_v = traj_v[:, k] + traj_a[:, k] * sigma
        node_a = traj_a[:, k]
        derivs = len(self.solver.kappa)
        samples = np.stack([node_p, node_v, node_a][:derivs], axis=-1)  # (R, Q, 3, D)
        samples = np.moveaxis(samples, 1, -1)  # (R, 3, D, Q)
        tau = self.solver.project_feasible(samples)
        new = alpha.copy()
        new[idx, :XYZ] = self.solver.solve(tau, d[idx, :XYZ])
        moved_p, _, _ = self._own_samples(new[idx, :XYZ])
        shift = np.max(np.linalg.norm(moved_p - own_p[idx], axis=-1), axis=1)
        filtered = np.zeros(b, dtype=bool)
        filtered[idx] = True
        change_all = np.zeros(b)
        change_all[idx] = change
        shift_all = np.zeros(b)
        shift_all[idx] = shift
        return FilterOutcome(
            coefficients=new, filtered=filtered, change_mps2=change_all, shift_m=shift_all
        )


@dataclass
class LayerCounters:
    """What the layer did and which of its assumptions failed, per robot, (B,) arrays.

    Attributes
    ----------
    interventions : replans whose plan the layer changed
    filtered_s : time flown on changed plans (interventions x δ), s
    max_change_mps2 : largest change of the acceleration reference, m/s^2
    max_shift_m : largest distance between a changed plan and the QP's, m
    stale : replans x neighbours kept apart from with information older than max_age_s
    mispredicted : new plans heard whose sender was farther from its previous plan's
        prediction than the margin allows (A_dev, tracking error or clock offset broken)
    max_prediction_error_m : largest such distance, m (also below the margin)
    off_plan : replans at which the robot was farther from its own plan than tracking_error_m
    max_off_plan_m : largest distance of the robot from its own plan, m
    future_stamps : plans heard stamped later than now + clock_offset_s + one plan period
    """

    interventions: IntArray
    filtered_s: FloatArray
    max_change_mps2: FloatArray
    max_shift_m: FloatArray
    stale: IntArray
    mispredicted: IntArray
    max_prediction_error_m: FloatArray
    off_plan: IntArray
    max_off_plan_m: FloatArray
    future_stamps: IntArray

    @classmethod
    def zeros(cls, b: int) -> LayerCounters:
        zi, zf = np.zeros(b, dtype=np.int64), np.zeros(b)
        return cls(
            interventions=zi.copy(),
            filtered_s=zf.copy(),
            max_change_mps2=zf.copy(),
            max_shift_m=zf.copy(),
            stale=zi.copy(),
            mispredicted=zi.copy(),
            max_prediction_error_m=zf.copy(),
            off_plan=zi.copy(),
            max_off_plan_m=zf.copy(),
            future_stamps=zi.copy(),
        )

    def row(self, index: int) -> dict[str, float | int]:
        """One robot's counters by name (the agent process's report)."""
        return {
            name: (int if value.dtype.kind == "i" else float)(value[index])
            for name, value in vars(self).items()
        }

    def record(self, outcome: FilterOutcome, alive: BoolArray, period_s: float) -> None:
        hit = outcome.filtered & alive
        self.interventions += hit
        self.filtered_s += hit * period_s
        self.max_change_mps2 = np.maximum(
            self.max_change_mps2, np.where(hit, outcome.change_mps2, 0.0)
        )
        self.max_shift_m = np.maximum(self.max_shift_m, np.where(hit, outcome.shift_m, 0.0))


class AssumptionMonitor:
    """Checks at run time what the layer's argument assumes (docs/safety.md §3).

    - **Age**: every neighbour kept apart from was heard within ``max_age_s``.
    - **Departure**: when a sender's next plan arrives, its broadcast position at the new
      t0 is within ``2 e + A_dev dt^2 / 2 + |v| c`` of where its previous plan put it
      (dt between the two plans' t0). This tests A_dev, the tracking error and the clock
      offset together, from what the receiver hears.
    - **Tracking**: the robot itself is within ``e`` of its own plan.
    - **Clock**: no plan is stamped in the future beyond ``clock_offset_s`` and one plan
      period (robots replan at different phases of the same clock).
    """

    def __init__(
        self,
        config: SeparationConfig,
        b: int,
        senders: int,
        order: int,
        horizon_s: float,
        period_s: float,
    ) -> None:
        self.config = config
        self.horizon_s = horizon_s
        self.period_s = period_s
        # The plans held at the replan before, per (robot, sender).
        self._coefficients = np.zeros((b, senders, XYZ, order + 1))
        self._t0 = np.zeros((b, senders))
        self._seq = np.full((b, senders), -1, dtype=np.int64)
        self._params = np.zeros(layout.MONITOR_PARAMS)
        self._params[layout.MONITOR_MAX_AGE] = config.max_age_s
        self._params[layout.MONITOR_CLOCK] = config.clock_offset_s
        self._params[layout.MONITOR_PERIOD] = period_s
        self._params[layout.MONITOR_TRACKING] = config.tracking_error_m
        self._params[layout.MONITOR_DEVIATION] = config.deviation_accel
        self._params[layout.MONITOR_HORIZON] = horizon_s

    def check(
        self,
        t: float,
        latest: PlanBroadcast,
        mask: BoolArray,
        own_reference: FloatArray,
        position: FloatArray,
        counters: LayerCounters,
    ) -> None:
        """One replan at t: ``latest`` the held messages (B, K), ``mask`` the neighbours kept
        apart from, ``own_reference`` (B, 3) the robot's plan now, ``position`` its estimate."""
        # One compiled pass over the robots and their neighbours (zform.kernels.separation).
        kernels().separation_monitor(
            t, latest.t0, latest.seq, latest.position, latest.coefficients, mask,
            own_reference, position, self._params, self._coefficients, self._t0, self._seq,
            counters.stale, counters.future_stamps, counters.mispredicted,
            counters.max_prediction_error_m, counters.off_plan, counters.max_off_plan_m,
        )  # fmt: skip


ACTIVITY_HZ = 20.0
"""Rate of :class:`ActivityLog`'s samples (the simulator's recording rate)."""


class ActivityLog:
    """What the layer and the holds did over time, per robot (B,), for plots.

    Each sample covers the replans since the previous one: the largest distance the layer
    moved a plan (m, 0 where it kept the QP's) and the highest hold level broadcast (0: none;
    1..MAX_HOLD_HOPS near a dead robot; above: waiting for a trade).
    """

    def __init__(self, b: int, rate_hz: float = ACTIVITY_HZ) -> None:
        self.period_s = 1.0 / rate_hz
        self.times: list[float] = []
        self.shift_m: list[FloatArray] = []
        self.hold: list[IntArray] = []
        self._next = -math.inf
        self._shift = np.zeros(b)
        self._hold = np.zeros(b, dtype=np.int64)

    def update(self, t: float, shift_m: FloatArray, hold: IntArray) -> None:
        """One replan at t: the layer's shift of each robot's plan and its hold level."""
        self._shift = np.maximum(self._shift, shift_m)
        self._hold = np.maximum(self._hold, hold)
        if t >= self._next - 1e-6 * self.period_s:  # a replan exactly on a tick opens it
            self.times.append(t)
            self.shift_m.append(self._shift)
            self.hold.append(self._hold)
            self._shift = np.zeros_like(self._shift)
            self._hold = np.zeros_like(self._hold)
            self._next = (math.floor(t / self.period_s + 1e-9) + 1) * self.period_s

    def arrays(self, rows: slice | None = None) -> dict[str, FloatArray]:
        """``activity_time`` (S,), ``layer_shift_m`` and ``hold`` (S, B') of ``rows``."""
        pick = slice(None) if rows is None else rows
        b = self._shift.shape[0]
        shift = np.asarray(self.shift_m).reshape(-1, b)[:, pick]
        hold = np.asarray(self.hold, dtype=np.float64).reshape(-1, b)[:, pick]
        return {"activity_time": np.asarray(self.times), "layer_shift_m": shift, "hold": hold}
