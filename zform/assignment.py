"""Slot reassignment for shape changes (paper Sect. IV, Algorithm 2, eq. (9)).

A formation has S *slots* (rows of a target shape's offsets).  Robot ``i`` has a current
shape point ``q_i`` (its desired position relative to the group reference now, the eq. (8)
interpolation) and a goal ``G_i = slot_positions[slot_i]``.  With ``v_ij = q_j - q_i`` and
``w_ij = G_j - G_i`` (only x, y, z count: robots are spheres, A4), trading goals is
beneficial iff ``v_ij . w_ij < 0`` (eq. (9)), and a trade changes
``sum_k ||q_k - G_k||^2`` by exactly ``+2 v_ij . w_ij`` (docs/model.md §8):

    after - before = ||q_i - G_j||^2 + ||q_j - G_i||^2 - ||q_i - G_i||^2 - ||q_j - G_j||^2
                   = 2 (q_i.G_i + q_j.G_j - q_i.G_j - q_j.G_i) = 2 (q_j - q_i).(G_j - G_i).

So Algorithm 2 is local descent on the sum of squared distances, each trade strictly lowers
it, and it terminates.  Its global minimiser is the optimal (CAPT) assignment.

The module has three parts:

* pure references: :func:`want_trade`, :func:`local_descent`, :func:`optimal_assignment`,
  :func:`kinematic_min_distance`, :func:`algorithm2_kinematic`, and the
  :class:`AssignmentRule` interface (:class:`LocalRule`, :class:`OptimalRule`);
* the decentralised two-sided handshake :func:`trade_step`, a pure, state-based protocol
  (compiled: zform.kernels.trade) that keeps the assignment a partial permutation at every
  instant (docs/model.md §8: both robots switch, or neither);
* :func:`simulate_trades`, a message-level kinematic replica (delay, loss, range gating,
  robot death) used by the tests and by Monte Carlo studies, and the ownership checkers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from zform.errors import InvalidParameter
from zform.kernels import kernels
from zform.kernels.layout import (
    ACCEPTING,
    COMMITTED,
    IDLE,
    PROPOSING,
    TRADE_EPOCH,
    TRADE_GIVE,
    TRADE_PARTNER,
    TRADE_PHASE,
    TRADE_PROPOSALS,
    TRADE_SLOT,
    TRADE_TAKE,
    TRADE_TRADES,
)

__all__ = [
    "ACCEPTING",
    "COMMITTED",
    "IDLE",
    "PROPOSING",
    "Algorithm2Result",
    "AssignmentRule",
    "LocalRule",
    "OptimalRule",
    "TradeEvent",
    "TradeSimResult",
    "TradeState",
    "TradeView",
    "algorithm2_kinematic",
    "initial_trade_state",
    "kinematic_min_distance",
    "local_descent",
    "optimal_assignment",
    "owned_slots_are_unique",
    "ownership_violations",
    "pack_trade_state",
    "resolved_slot_map",
    "rule_by_name",
    "shape_sum_of_squares",
    "simulate_trades",
    "slot_tokens",
    "trade_step",
    "unpack_trade_state",
    "want_trade",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: Phases of the trade handshake (broadcast as small integers): IDLE, PROPOSING, ACCEPTING,
#: COMMITTED (zform.kernels.layout).

#: Only x, y, z take part in eq. (9); yaw (4th component) is ignored (A4: spheres).
_SPATIAL = 3


def _xyz(a: ArrayLike) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape[-1] not in (3, 4):
        raise InvalidParameter(f"points must have 3 or 4 components, got shape {arr.shape}")
    return arr[..., :_SPATIAL]


# ---------------------------------------------------------------------------------------
# Pure references
# ---------------------------------------------------------------------------------------


def want_trade(q_i: ArrayLike, g_i: ArrayLike, q_j: ArrayLike, g_j: ArrayLike) -> BoolArray:
    """Eq. (9): whether robots i and j should trade goals.

    Parameters
    ----------
    q_i, g_i, q_j, g_j : (..., 3) or (..., 4) arrays, m
        Current shape points and goals of i and j (broadcast together); yaw is ignored.

    Returns
    -------
    (...) bool array
        ``(q_j - q_i) . (g_j - g_i) < 0``.
    """
    v = _xyz(q_j) - _xyz(q_i)
    w = _xyz(g_j) - _xyz(g_i)
    return np.asarray(np.einsum("...k,...k->...", v, w) < 0.0)


def shape_sum_of_squares(q: ArrayLike, goals: ArrayLike) -> FloatArray:
    """``sum_k ||q_k - G_k||^2`` over x, y, z, the quantity Algorithm 2 descends.

    Parameters
    ----------
    q, goals : (..., N, 3|4) arrays, m

    Returns
    -------
    (...) array, m^2
    """
    d = _xyz(q) - _xyz(goals)
    return np.asarray(np.einsum("...nk,...nk->...", d, d))


def _pair_products(q: FloatArray, goals: FloatArray) -> FloatArray:
    """(N, N) matrix of ``v_ij . w_ij`` with ``v = q_j - q_i`` and ``w = G_j - G_i``."""
    v = q[None, :, :] - q[:, None, :]
    w = goals[None, :, :] - goals[:, None, :]
    return np.asarray(np.einsum("ijk,ijk->ij", v, w))


def local_descent(
    q: ArrayLike,
    goals_slots_positions: ArrayLike,
    assignment: ArrayLike,
    neighbour_mask: ArrayLike | None = None,
    rng: np.random.Generator | None = None,
    tolerance_m2: float = 0.0,
) -> tuple[IntArray, int]:
    """Centralised kinematic replica of Algorithm 2 with the shape points held fixed.

    Repeatedly swaps the goals of a neighbouring pair satisfying eq. (9) until no such pair
    is left.  Each swap lowers ``sum ||q - G||^2`` by ``-2 v.w > 0``, so the loop ends.
    Without ``rng`` the pair with the most negative ``v.w`` is swapped first (steepest
    descent); with ``rng`` a uniformly random eligible pair is swapped.

    The paper bounds the number of swaps by N(N-1)/2.  That bound is exact in 1-D (each
    swap removes at least one inversion) but the paper gives no proof in 3-D; we track the
    count and return it instead of asserting it (the tests measure it).

    Parameters
    ----------
    q : (N, 3|4) array, m
        Current shape points.
    goals_slots_positions : (S, 3|4) array, m
        Slot positions of the target shape, S >= N.
    assignment : (N,) int array
        Distinct slot index of every robot.
    neighbour_mask : (N, N) bool array, optional
        Pairs allowed to trade (symmetric; e.g. ``||q_i - q_j|| <= h``).  Default: all.
    rng : numpy Generator, optional
        Selects the random pivot rule.
    tolerance_m2 : float, m^2
        A pair trades only if ``v.w < -tolerance_m2``: pairs at ``v.w = 0`` in exact
        arithmetic then do not trade on one machine's rounding and not on another's.

    Returns
    -------
    assignment : (N,) int array
        A local-descent-stable assignment (no eligible pair with ``v.w < 0``).
    trades : int
        Number of swaps made.
    """
    qx = _xyz(q)
    slots = _xyz(goals_slots_positions)
    sigma = np.array(assignment, dtype=np.int64)
    n = qx.shape[0]
    if sigma.shape != (n,) or len(set(sigma.tolist())) != n:
        raise InvalidParameter("assignment must hold N distinct slot indices")
    if neighbour_mask is None:
        mask = ~np.eye(n, dtype=bool)
    else:
        mask = np.asarray(neighbour_mask, dtype=bool) & ~np.eye(n, dtype=bool)
        mask = mask & mask.T
    upper = np.triu(mask, 1)
    trades = 0
    # Strict decrease of a finite-valued function guarantees termination; this cap only
    # guards against floating-point ties that could make the loop cycle.
    cap = max(1, n * n * n * n)
    while trades < cap:
        prod = _pair_products(qx, slots[sigma])
        eligible = upper & (prod < -tolerance_m2)
        if not eligible.any():
            break
        if rng is None:
            flat = int(np.argmin(np.where(eligible, prod, np.inf)))
            i, j = divmod(flat, n)
        else:
            ii, jj = np.nonzero(eligible)
            pick = int(rng.integers(ii.size))
            i, j = int(ii[pick]), int(jj[pick])
        sigma[i], sigma[j] = sigma[j], sigma[i]
        trades += 1
    return sigma, trades


#: Ties of eq. (9) below this, m^2, do not trade when a slot map is resolved from the shapes.
RESOLVE_TOLERANCE_M2 = 1e-9


def resolved_slot_map(previous: ArrayLike, following: ArrayLike) -> IntArray:
    """The trades of Algorithm 2 that two shapes alone decide, as a slot map.

    At the start of a change every robot sits at its slot of the previous shape and heads
    for the same slot of the next one, so eq. (9) for every pair depends only on the two
    shapes' offsets, which every robot knows. Running Algorithm 2 to its end on them
    (:func:`local_descent` from the identity, steepest pair first, no range limit since no
    message is needed) gives the same map on every robot; applying it at the change's start
    is the same as making all those trades at once, which the paper assumes trades take.

    After it no pair has ``v.w < 0`` at b = 0, hence none along the synchronised change,
    where ``v(b).w = (1 - b) v(0).w + b |w|^2 >= 0``; with both shapes' points at least Δ
    apart, every pair then stays at least Δ/√2 apart (docs/model.md §8).

    Parameters
    ----------
    previous, following : (S, 3|4) arrays, m — slot offsets of the two shapes

    Returns
    -------
    (S,) int array: slot k of ``previous`` leads to slot ``map[k]`` of ``following``.
    """
    start = _xyz(previous)
    n = start.shape[0]
    sigma, _ = local_descent(start, following, np.arange(n), tolerance_m2=RESOLVE_TOLERANCE_M2)
    return sigma


def optimal_assignment(positions: ArrayLike, goals: ArrayLike) -> IntArray:
    """Global minimiser of ``sum_k ||x_k - g_sigma(k)||^2`` (CAPT, Hungarian algorithm).

    Parameters
    ----------
    positions : (N, 3|4) array, m
    goals : (S, 3|4) array, m, S >= N

    Returns
    -------
    (N,) int array
        ``sigma[k]`` = index of the goal given to robot k.
    """
    x = _xyz(positions)
    g = _xyz(goals)
    if g.shape[0] < x.shape[0]:
        raise InvalidParameter(f"need at least as many goals as robots, got {g.shape[0]}")
    cost = np.einsum("ngk,ngk->ng", x[:, None, :] - g[None], x[:, None, :] - g[None])
    rows, cols = linear_sum_assignment(cost)
    sigma = np.empty(x.shape[0], dtype=np.int64)
    sigma[rows] = cols
    return sigma


def kinematic_min_distance(starts: ArrayLike, goals: ArrayLike) -> FloatArray:
    """Minimum pairwise distance of synchronised straight-line motion, in closed form.

    Robot k moves along ``x_k(b) = (1 - b) starts_k + b goals_k``, ``b in [0, 1]`` (all
    robots share b, as with one b(t) in eq. (8)).  For a pair, ``d(b) = ||u + b (w - u)||``
    with ``u = s_j - s_i`` and ``w = g_j - g_i``; its minimiser is the paper's
    ``b* = u.(u - w) / ||u - w||^2`` clipped to [0, 1].  Any two robots moving linearly over
    the same time interval fit this form, so it also gives the exact minimum over one step
    of a time-stepped kinematic replica.

    Parameters
    ----------
    starts, goals : (..., N, 3|4) arrays, m

    Returns
    -------
    (...) array, m
        Minimum over all pairs i < j and all b in [0, 1] (``inf`` if N < 2).
    """
    s = _xyz(starts)
    g = _xyz(goals)
    n = s.shape[-2]
    if n < 2:
        return np.full(s.shape[:-2], np.inf)
    i, j = np.triu_indices(n, 1)
    u = s[..., j, :] - s[..., i, :]
    w = g[..., j, :] - g[..., i, :]
    dw = u - w
    den = np.einsum("...k,...k->...", dw, dw)
    num = np.einsum("...k,...k->...", u, dw)
    with np.errstate(invalid="ignore", divide="ignore"):
        b = np.where(den > 0.0, num / np.where(den > 0.0, den, 1.0), 0.0)
    b = np.clip(b, 0.0, 1.0)
    closest = u - b[..., None] * dw
    d = np.sqrt(np.einsum("...k,...k->...", closest, closest))
    return np.asarray(d.min(axis=-1))


class AssignmentRule(Protocol):
    """A rule that picks slots for robots at their current shape points."""

    def assign(self, q: ArrayLike, slot_positions: ArrayLike, current: ArrayLike) -> IntArray:
        """Return the (N,) slot index of every robot given (N, 3|4) points q, m."""
        ...


@dataclass(frozen=True)
class LocalRule:
    """Algorithm 2 (local descent on eq. (9)) among robots within ``sensing_range`` (m)."""

    sensing_range: float = float("inf")

    def assign(self, q: ArrayLike, slot_positions: ArrayLike, current: ArrayLike) -> IntArray:
        """Local-descent-stable assignment reached from ``current`` (see :func:`local_descent`)."""
        qx = _xyz(q)
        dist = np.linalg.norm(qx[:, None, :] - qx[None, :, :], axis=-1)
        sigma, _ = local_descent(qx, slot_positions, current, dist <= self.sensing_range)
        return sigma


@dataclass(frozen=True)
class OptimalRule:
    """Centralised optimal (CAPT) assignment; ignores the current assignment."""

    def assign(self, q: ArrayLike, slot_positions: ArrayLike, current: ArrayLike) -> IntArray:
        """Hungarian minimiser of ``sum ||q_k - G_sigma(k)||^2`` (:func:`optimal_assignment`)."""
        return optimal_assignment(q, slot_positions)


def rule_by_name(name: str, *, sensing_range: float = float("inf")) -> AssignmentRule:
    """Return the rule called ``"local"`` (Algorithm 2) or ``"optimal"`` (Hungarian)."""
    if name == "local":
        return LocalRule(sensing_range=sensing_range)
    if name == "optimal":
        return OptimalRule()
    raise InvalidParameter(f"assignment rule must be 'local' or 'optimal', got {name!r}")


@dataclass(frozen=True)
class Algorithm2Result:
    """Outcome of :func:`algorithm2_kinematic`.

    Attributes
    ----------
    assignment : (N,) int array, final slots
    trades : int, total swaps over the transition
    min_distance : float, m, exact minimum pairwise distance over the whole motion
    positions : (steps + 1, N, 3) array, m, positions at every step
    """

    assignment: IntArray
    trades: int
    min_distance: float
    positions: FloatArray


def algorithm2_kinematic(
    starts: ArrayLike,
    slot_positions: ArrayLike,
    assignment: ArrayLike,
    *,
    steps: int,
    sensing_range: float = float("inf"),
    rng: np.random.Generator | None = None,
) -> Algorithm2Result:
    """Centralised kinematic replica of Algorithm 2 over one shape transition.

    Kinematic robots (x' = u) sit on their shape points.  b(t) is linear (paper Sect. V),
    from 0 to 1 in ``steps`` updates of delta.  At each update, every pair within
    ``sensing_range`` satisfying eq. (9) trades (local descent with the current points),
    then each robot interpolates for delta along eq. (8):
    ``x(t + delta) = x(t) + (b(t + delta) - b(t)) / (1 - b(t)) (G - x(t))``.
    The minimum distance over each step is exact (:func:`kinematic_min_distance`).

    Parameters
    ----------
    starts : (N, 3|4) array, m
    slot_positions : (S, 3|4) array, m
    assignment : (N,) int array, initial slots
    steps : int, number of updates over the transition (t_s2 - t_s1 = steps * delta)
    sensing_range : float, m (h of A3)
    rng : optional Generator for the random pivot rule of :func:`local_descent`

    Returns
    -------
    Algorithm2Result
    """
    if steps < 1:
        raise InvalidParameter(f"steps must be >= 1, got {steps}")
    x = _xyz(starts).copy()
    slots = _xyz(slot_positions)
    sigma = np.array(assignment, dtype=np.int64)
    trades = 0
    history = [x.copy()]
    d_min = float("inf")
    for n in range(steps):
        dist = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1)
        sigma, k = local_descent(x, slots, sigma, dist <= sensing_range, rng)
        trades += k
        b_now, b_next = n / steps, (n + 1) / steps
        f = (b_next - b_now) / (1.0 - b_now)  # eq. (8) over one delta
        x_next = x + f * (slots[sigma] - x)
        d_min = min(d_min, float(kinematic_min_distance(x, x_next)))
        x = x_next
        history.append(x.copy())
    return Algorithm2Result(sigma, trades, d_min, np.stack(history))


# ---------------------------------------------------------------------------------------
# Decentralised two-sided handshake
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TradeState:
    """Trade state of B robots, broadcast inside every plan message.

    All fields are (B,) arrays.

    Attributes
    ----------
    slot : int, owned slot, -1 = none ("in transit": the robot holds its shape point)
    phase : int, IDLE / PROPOSING / ACCEPTING / COMMITTED
    partner : int, id of the trade partner, -1 none
    epoch : int, the proposer's trade counter identifying the current trade
    give : int, slot the proposer gives
    take : int, slot the proposer takes
    since : float, s, time the current phase was entered
    trades : int, completed trades
    proposals : int, proposals this robot has made.  Not in the task brief: the epoch field
        is overwritten with the *proposer's* epoch while accepting, so a separate monotone
        counter is needed for "a late ACCEPT for an aborted epoch is ignored forever"
        (a proposer's epochs must never repeat).
    """

    slot: IntArray
    phase: IntArray
    partner: IntArray
    epoch: IntArray
    give: IntArray
    take: IntArray
    since: FloatArray
    trades: IntArray
    proposals: IntArray


@dataclass(frozen=True)
class TradeView:
    """What B receivers know about K senders (latest message per sender), all (B, K).

    Attributes
    ----------
    valid : bool, fresh message from a neighbour within range h
    alive : bool, sender not declared dead (presence / liveliness).  SAFETY ASSUMPTION:
        ``alive`` may turn False only for a robot that has really stopped for good
        (fail-stop with an accurate failure detector, e.g. a liveliness token).  A live
        robot wrongly declared dead can break slot uniqueness.
    slot, phase, partner, epoch, give, take : int, the sender's last broadcast fields.  For
        a dead sender the caller keeps the last message but sets ``slot`` to -1 (a dead
        robot owns nothing).
    want : bool, eq. (9) for (receiver, sender) computed by the caller.
    """

    valid: BoolArray
    alive: BoolArray
    slot: IntArray
    phase: IntArray
    partner: IntArray
    epoch: IntArray
    give: IntArray
    take: IntArray
    want: BoolArray


def initial_trade_state(slots: ArrayLike) -> TradeState:
    """IDLE state owning ``slots`` ((B,) int array, -1 for none)."""
    s = np.array(slots, dtype=np.int64)
    minus = np.full_like(s, -1)
    zero = np.zeros_like(s)
    return TradeState(
        slot=s,
        phase=zero.copy(),
        partner=minus.copy(),
        epoch=zero.copy(),
        give=minus.copy(),
        take=minus.copy(),
        since=np.zeros(s.shape, dtype=np.float64),
        trades=zero.copy(),
        proposals=zero.copy(),
    )


def trade_step(
    state: TradeState,
    my_id: ArrayLike,
    t: float,
    view: TradeView,
    *,
    may_propose: ArrayLike,
    score: ArrayLike,
    propose_timeout: float | ArrayLike = 0.25,
) -> TradeState:
    """One tick of the two-sided trade handshake for B robots (pure; zform.kernels.trade).

    Slots are ownership tokens; a proposer keeps ``give`` until it sees the acceptor's
    ACCEPT (which released ``take``), and the acceptor takes ``give`` only after it sees the
    proposer's COMMIT.  Rules (lower ids propose to higher ids):

    IDLE, slot a >= 0
        1. If a valid k is PROPOSING to me with take == a and give == k's slot >= 0, ACCEPT
           the lowest such k: release a (slot = -1), remember k's epoch and give.
        2. Else, if ``may_propose`` and some valid, alive k > me wants to trade (eq. (9)),
           is IDLE and owns a slot, PROPOSE to the one with the lowest ``score``.
    PROPOSING (owns give)
        COMMIT (slot = take, trades += 1) when the partner is seen ACCEPTING my epoch;
        else ABORT to IDLE (keep give) after ``propose_timeout`` or if the partner is dead.
        A late ACCEPT of an aborted epoch never matches again (epochs strictly increase).
    COMMITTED (owns take)
        IDLE once the partner is seen holding my give or no longer ACCEPTING my epoch, or is
        dead.  No timeout: staying COMMITTED only blocks new trades.
    ACCEPTING (owns nothing; in transit)
        Take give (trades += 1) once the proposer is seen COMMITTED to this epoch (or owning
        my old slot); reclaim take if it is seen doing anything but PROPOSING this epoch;
        if it is dead, decide from its last message.  LIMITATION: if the proposer is alive
        but out of range, the acceptor waits in transit until they meet again.

    Parameters
    ----------
    state : TradeState, (B,) fields
    my_id : (B,) int array, each robot's sender index in 0..K-1
    t : float, s, current (synchronised) time
    view : TradeView, (B, K) fields; the column of a robot's own id is ignored
    may_propose : (B,) bool array, robots allowed to start a proposal this tick
    score : (B, K) array, lower is a better partner (e.g. ``v.w``)
    propose_timeout : float or (B,) array, s: how long a proposer waits for the answer

    Returns
    -------
    TradeState
        The new state (inputs are not modified).
    """
    me = np.asarray(my_id, dtype=np.int64)
    b_count, k_count = np.shape(view.slot)
    packed = pack_trade_state(state)
    out = np.empty_like(packed)
    since = np.empty(b_count)
    busy = kernels().trade_step(
        float(t), np.broadcast_to(me, (b_count,)), packed, _f8(state.since, b_count),
        _b1(view.valid, (b_count, k_count)), _b1(view.alive, (b_count, k_count)),
        *(_i8(getattr(view, f), (b_count, k_count)) for f in _VIEW_FIELDS),
        _b1(view.want, (b_count, k_count)), _b1(may_propose, (b_count,)),
        _f8(score, (b_count, k_count)), _f8(propose_timeout, (b_count,)), out, since,
    )  # fmt: skip
    if busy == 0:
        # Nobody inside a handshake and nobody starting one: the tick changes nothing (the
        # common case outside transitions, at every replan of every robot).
        return state
    return unpack_trade_state(out, since)


_VIEW_FIELDS = ("slot", "phase", "partner", "epoch", "give", "take")
_STATE_ROWS = {
    "slot": TRADE_SLOT, "phase": TRADE_PHASE, "partner": TRADE_PARTNER, "epoch": TRADE_EPOCH,
    "give": TRADE_GIVE, "take": TRADE_TAKE, "trades": TRADE_TRADES, "proposals": TRADE_PROPOSALS,
}  # fmt: skip


def pack_trade_state(state: TradeState) -> IntArray:
    """The integer fields of ``state`` as the rows of one (8, B) array (zform.kernels.trade)."""
    packed = np.empty((len(_STATE_ROWS), np.shape(state.slot)[0]), dtype=np.int64)
    for name, row in _STATE_ROWS.items():
        packed[row] = getattr(state, name)
    return packed


def unpack_trade_state(packed: IntArray, since: FloatArray) -> TradeState:
    """The state of :func:`pack_trade_state`'s rows and ``since`` (views of them)."""
    return TradeState(since=since, **{name: packed[row] for name, row in _STATE_ROWS.items()})


def _i8(value: ArrayLike, shape: tuple[int, ...]) -> IntArray:
    return np.broadcast_to(np.asarray(value, dtype=np.int64), shape)


def _f8(value: ArrayLike, shape: tuple[int, ...] | int) -> FloatArray:
    return np.broadcast_to(np.asarray(value, dtype=np.float64), shape)


def _b1(value: ArrayLike, shape: tuple[int, ...]) -> BoolArray:
    return np.broadcast_to(np.asarray(value, dtype=np.bool_), shape)


def owned_slots_are_unique(slots_of_live_robots: ArrayLike) -> bool:
    """Whether the owned slots (entries >= 0) of live robots are pairwise distinct."""
    s = np.asarray(slots_of_live_robots, dtype=np.int64)
    owned = s[s >= 0]
    return bool(np.unique(owned).size == owned.size)


def slot_tokens(state: TradeState, live: ArrayLike) -> IntArray:
    """The slot each robot holds or has in transit, from the GLOBAL state of N robots.

    For an IDLE, PROPOSING or COMMITTED robot it is the owned slot.  For an ACCEPTING robot
    k with proposer m and epoch e it is m's old slot ``give`` if m is COMMITTED to (k, e)
    (m released give), else k's own released slot ``take`` (m still owns give, or m
    aborted).  -1 for dead robots; -2 for an ACCEPTING robot whose proposer is dead (it
    will take one of give / take, both free of live owners).  Robot ids are indices into
    the state (B = K = N).
    """
    alive = np.asarray(live, dtype=bool)
    n = state.slot.shape[0]
    tok = np.where(alive, state.slot, -1)
    acc = alive & (state.phase == ACCEPTING)
    m = np.minimum(np.maximum(state.partner, 0), n - 1)
    m_committed = (
        (state.phase[m] == COMMITTED)
        & (state.epoch[m] == state.epoch)
        & (state.partner[m] == np.arange(n))
    )
    transit = np.where(m_committed, state.give, state.take)
    transit = np.where(alive[m], transit, -2)
    return np.asarray(np.where(acc, transit, tok), dtype=np.int64)


def ownership_violations(
    state: TradeState, live: ArrayLike, expected_slots: ArrayLike | None = None
) -> list[str]:
    """Invariants of the handshake over N robots' GLOBAL state; empty list if all hold.

    Checked:

    1. live owners are distinct (:func:`owned_slots_are_unique`);
    2. a live robot owns no slot only while ACCEPTING;
    3. tokens (owned or in-transit slots, :func:`slot_tokens`) of live robots are distinct,
       so no slot can end up with two owners;
    4. if ``expected_slots`` is given (no robot has died): the tokens are exactly that set
       (no slot is lost or created).
    """
    alive = np.asarray(live, dtype=bool)
    problems: list[str] = []
    if not owned_slots_are_unique(state.slot[alive]):
        problems.append(f"duplicate owners: slots {state.slot[alive].tolist()}")
    homeless = alive & (state.slot < 0) & (state.phase != ACCEPTING)
    if homeless.any():
        problems.append(f"robots {np.nonzero(homeless)[0].tolist()} own no slot and not ACCEPTING")
    tok = slot_tokens(state, alive)
    known = tok[tok >= 0]
    if np.unique(known).size != known.size:
        problems.append(f"duplicate tokens {tok.tolist()}")
    if expected_slots is not None:
        want = np.sort(np.asarray(expected_slots, dtype=np.int64))
        got = np.sort(tok[alive])
        if got.shape != want.shape or not np.array_equal(got, want):
            problems.append(f"tokens {got.tolist()} != slots {want.tolist()}")
    return problems


@dataclass(frozen=True)
class TradeEvent:
    """A committed trade (logged at the proposer's COMMIT).

    Attributes
    ----------
    tick : int
    proposer, acceptor : int, robot ids
    give, take : int, slots before the trade (proposer had give, acceptor had take)
    vw : float, m^2, ``v.w`` at commit time from true positions; the pair's share of
        ``sum ||q - G||^2`` changes by ``2 vw``.
    """

    tick: int
    proposer: int
    acceptor: int
    give: int
    take: int
    vw: float


@dataclass(frozen=True)
class TradeSimResult:
    """History of :func:`simulate_trades` (T = ticks).

    Attributes
    ----------
    states : tuple of T + 1 TradeState, (N,) fields; ``states[0]`` is the initial state
    positions : (T + 1, N, 3) array, m
    live : (T + 1, N) bool array, robot still running at the tick
    events : tuple of TradeEvent
    min_distance : float, m, exact minimum pairwise distance between live robots over the
        motion (robots move linearly within a tick)
    """

    states: tuple[TradeState, ...]
    positions: FloatArray
    live: BoolArray
    events: tuple[TradeEvent, ...]
    min_distance: float


def simulate_trades(
    starts: ArrayLike,
    slot_positions: ArrayLike,
    initial_slots: ArrayLike,
    *,
    ticks: int,
    rng: np.random.Generator,
    dt: float = 1.0 / 40.0,
    transition_ticks: int | None = None,
    sensing_range: float = float("inf"),
    loss: float = 0.0,
    max_delay_ticks: int = 0,
    death_ticks: Sequence[int] | None = None,
    lease_ticks: int = 10,
    fresh_ticks: int = 10,
    propose_timeout: float = 0.25,
) -> TradeSimResult:
    """Message-level kinematic replica of the decentralised handshake for N robots.

    Every tick each running robot broadcasts (sequence number = tick, TradeState, shape
    point).  Each (sender, receiver) delivery is lost with probability ``loss``, otherwise
    arrives 1 + U{0..max_delay_ticks} ticks later, and only if the two are within
    ``sensing_range`` when it is sent (A3).  A receiver keeps the message with the highest
    sequence number per sender.  ``valid`` = latest message at most ``fresh_ticks`` old;
    ``alive`` drops ``lease_ticks`` after a robot's death tick (an accurate failure
    detector; see :class:`TradeView`).  ``want`` and ``score`` come from eq. (9) with the
    receiver's own point and the sender's broadcast point and slot.

    Motion: with ``transition_ticks=None`` the shape points stay fixed (the setting of the
    pure reference :func:`local_descent`).  Otherwise b(t) is linear from 0 to 1 over
    ``transition_ticks`` and each robot owning a slot moves along eq. (8) for one tick; a
    robot in transit holds its point; after the transition a robot owning a slot jumps to
    it (kinematic idealisation).  Dead robots stop moving and sending.

    Parameters
    ----------
    starts : (N, 3|4) array, m
    slot_positions : (S, 3|4) array, m
    initial_slots : (N,) int array, distinct
    ticks : int, number of 40 Hz ticks to run
    rng : numpy Generator (loss and delays)
    dt : float, s, tick period
    transition_ticks : int or None
    sensing_range : float, m
    loss : float in [0, 1)
    max_delay_ticks : int >= 0
    death_ticks : (N,) ints, tick at which each robot stops (-1 never), optional
    lease_ticks, fresh_ticks : int
    propose_timeout : float, s

    Returns
    -------
    TradeSimResult
    """
    x = _xyz(starts).copy()
    slots = _xyz(slot_positions)
    n = x.shape[0]
    if not 0.0 <= loss < 1.0:
        raise InvalidParameter(f"loss must be in [0, 1), got {loss}")
    if max_delay_ticks < 0:
        raise InvalidParameter(f"max_delay_ticks must be >= 0, got {max_delay_ticks}")
    death = np.full(n, -1, dtype=np.int64) if death_ticks is None else np.asarray(death_ticks)
    never = death < 0
    death_at = np.where(never, np.iinfo(np.int64).max // 2, death)

    ids = np.arange(n)
    state = initial_trade_state(initial_slots)
    states = [state]
    positions = [x.copy()]
    lives = [np.ones(n, dtype=bool)]
    events: list[TradeEvent] = []
    # Broadcast history, indexed by sequence number (= tick sent).
    names = ("slot", "phase", "partner", "epoch", "give", "take")
    hist = {name: np.full((max(ticks, 1), n), -1, dtype=np.int64) for name in names}
    hist_x = np.zeros((max(ticks, 1), n, 3))
    latest = np.full((n, n), -1, dtype=np.int64)  # [receiver, sender] highest seq received
    ring = max_delay_ticks + 2
    pending = np.full((ring, n, n), -1, dtype=np.int64)
    d_min = float("inf")

    for m in range(ticks):
        live = m < death_at
        # Deliveries arriving now; older-than-latest messages are discarded by the max.
        latest = np.maximum(latest, pending[m % ring])
        pending[m % ring] = -1
        have = latest >= 0
        seq = np.maximum(latest, 0)

        def gather(
            name: str, default: int, seq: IntArray = seq, have: BoolArray = have
        ) -> IntArray:
            return np.where(have, hist[name][seq, ids[None, :]], default)

        alive_view = np.broadcast_to(m < death_at + lease_ticks, (n, n))
        v_slot = gather("slot", -1)
        v_slot = np.where(alive_view, v_slot, -1)  # a dead robot owns nothing
        v_phase = gather("phase", IDLE)
        v_x = hist_x[seq, ids[None, :], :]  # (n, n, 3): sender's point as received
        valid = have & (m - latest <= fresh_ticks)
        # eq. (9) from the receiver's point of view.
        my_goal = slots[np.maximum(state.slot, 0)]
        their_goal = slots[np.maximum(v_slot, 0)]
        vw = np.einsum("rsk,rsk->rs", v_x - x[:, None, :], their_goal - my_goal[:, None, :])
        want = (vw < 0.0) & (state.slot[:, None] >= 0) & (v_slot >= 0)
        view = TradeView(
            valid=valid,
            alive=alive_view,
            slot=v_slot,
            phase=v_phase,
            partner=gather("partner", -1),
            epoch=gather("epoch", -1),
            give=gather("give", -1),
            take=gather("take", -1),
            want=want,
        )
        stepped = trade_step(
            state, ids, m * dt, view, may_propose=live, score=vw, propose_timeout=propose_timeout
        )
        # Dead robots keep their frozen state.
        new = TradeState(
            **{
                fld.name: np.where(live, getattr(stepped, fld.name), getattr(state, fld.name))
                for fld in fields(TradeState)
            }
        )
        committing = live & (new.phase == COMMITTED) & (state.phase == PROPOSING)
        for i in np.nonzero(committing)[0]:
            j = int(new.partner[i])
            v = x[j] - x[i]
            w = slots[state.take[i]] - slots[state.give[i]]
            events.append(
                TradeEvent(m, int(i), j, int(state.give[i]), int(state.take[i]), float(v @ w))
            )
        state = new
        # Broadcast (seq = m) with loss, delay and range gating.
        for name in names:
            hist[name][m] = getattr(state, name)
        hist_x[m] = x
        dist = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1)
        ok = (rng.random((n, n)) >= loss) & (dist <= sensing_range) & live[None, :]
        delay = rng.integers(0, max_delay_ticks + 1, size=(n, n))
        for dly in range(max_delay_ticks + 1):
            slot_idx = (m + 1 + dly) % ring
            arrive = ok & (delay == dly)
            pending[slot_idx] = np.where(
                arrive, np.maximum(pending[slot_idx], m), pending[slot_idx]
            )
        # Motion (eq. (8) with linear b).
        if transition_ticks is None:
            x_next = x
        else:
            if m < transition_ticks:
                f = (1.0 / transition_ticks) / (1.0 - m / transition_ticks)
            else:
                f = 1.0
            owns = (state.slot >= 0) & live
            target = slots[np.maximum(state.slot, 0)]
            x_next = np.where(owns[:, None], x + f * (target - x), x)
        live_idx = np.nonzero(live)[0]
        if live_idx.size >= 2:
            d_min = min(d_min, float(kinematic_min_distance(x[live_idx], x_next[live_idx])))
        x = x_next
        states.append(state)
        positions.append(x.copy())
        lives.append((m + 1) < death_at)
    return TradeSimResult(
        states=tuple(states),
        positions=np.stack(positions),
        live=np.stack(lives),
        events=tuple(events),
        min_distance=d_min,
    )
