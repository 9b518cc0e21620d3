"""Algorithm 2's two-sided trade handshake (zform.assignment.trade_step), for numba, and the
agent's whole trade step around it (AgentBatch._trade: eq. (9)'s test, who may propose,
the view of the partners heard, and whether the robot waits for its trade).

The rules are those of :func:`zform.assignment.trade_step`'s docstring, robot by robot
instead of as (B, K) masks; the integer state goes in and out packed as rows of an (8, B)
array (``TRADE_*`` of zform.kernels.layout). tests/test_kernels.py checks the kernel
against the numpy form of the same rules on random states and views. Compiled ahead of time
with the other kernels (zform.kernels).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from zform.kernels.layout import (
    ACCEPTING,
    COMMITTED,
    EXCHANGE_HOLD_AGE,
    EXCHANGE_OFF_GOAL,
    EXCHANGE_PERIOD,
    EXCHANGE_TIMEOUT,
    IDLE,
    PROPOSING,
    ROLE_VIRTUAL,
    TRADE_EPOCH,
    TRADE_GIVE,
    TRADE_PARTNER,
    TRADE_PHASE,
    TRADE_PROPOSALS,
    TRADE_SLOT,
    TRADE_TAKE,
    TRADE_TRADES,
)


@numba.njit(cache=False, inline="always")
def _step_row(
    b: int, t: float, me: int, state: np.ndarray, since: np.ndarray, valid: np.ndarray,
    alive: np.ndarray, v_slot: np.ndarray, v_phase: np.ndarray, v_partner: np.ndarray,
    v_epoch: np.ndarray, v_give: np.ndarray, v_take: np.ndarray, want: np.ndarray,
    may_propose: bool, score: np.ndarray, timeout: float, out: np.ndarray,
    out_since: np.ndarray,
) -> bool:  # fmt: skip
    """One robot's tick of the handshake: row ``b`` of the packed ``state`` and ``since``
    into ``out`` and ``out_since``, from its (K,) views of the senders (``valid``, ``alive``
    and ``want`` masks; the column ``me`` is ignored). True if the robot is inside a
    handshake or starts one (else the tick changes nothing)."""
    k_count = v_slot.shape[0]
    slot = state[TRADE_SLOT, b]
    phase = state[TRADE_PHASE, b]
    partner = state[TRADE_PARTNER, b]
    epoch = state[TRADE_EPOCH, b]
    give = state[TRADE_GIVE, b]
    take = state[TRADE_TAKE, b]
    for f in range(state.shape[0]):
        out[f, b] = state[f, b]
    out_since[b] = since[b]

    # IDLE: accept the lowest-id proposer asking for my slot, else propose to the best.
    idle = phase == IDLE and slot >= 0
    k_accept = -1
    k_propose = 0  # numpy's argmin over the scores, +inf for the senders not proposable to
    best = math.inf
    proposable = False
    for k in range(k_count):
        ok = k != me and valid[k]
        if (
            ok
            and k_accept < 0
            and v_phase[k] == PROPOSING
            and v_partner[k] == me
            and v_take[k] == slot
            and v_give[k] == v_slot[k]
            and v_give[k] >= 0
        ):
            k_accept = k
        candidate = (
            ok
            and may_propose
            and alive[k]
            and k > me
            and want[k]
            and v_phase[k] == IDLE
            and v_slot[k] >= 0
        )
        proposable = proposable or candidate
        s = score[k] if candidate else math.inf
        if best == best and (s < best or s != s):  # the first minimum; the first NaN wins
            k_propose = k
            best = s
    do_accept = idle and k_accept >= 0
    do_propose = idle and not do_accept and proposable
    if phase == IDLE and not do_accept and not do_propose:
        return False

    # The partner's fields (a partner index beyond the senders reads the last one).
    has_p = partner >= 0
    p = min(max(partner, 0), k_count - 1)
    p_valid = has_p and p != me and valid[p]
    p_alive = has_p and p != me and alive[p]
    p_phase = v_phase[p]
    p_slot = v_slot[p]
    p_epoch = v_epoch[p]
    p_points_me = v_partner[p] == me

    proposing = phase == PROPOSING
    seen_accept = p_valid and p_phase == ACCEPTING and p_points_me and p_epoch == epoch
    do_commit = proposing and seen_accept
    do_abort = proposing and not seen_accept and ((t - since[b]) > timeout or not p_alive)

    still_accepting = p_phase == ACCEPTING and p_epoch == epoch and p_points_me
    do_release = phase == COMMITTED and (
        (p_valid and (p_slot == give or not still_accepting)) or not p_alive
    )

    accepting = phase == ACCEPTING
    p_committed = (p_phase == COMMITTED and p_epoch == epoch and p_points_me) or p_slot == take
    p_proposing = p_phase == PROPOSING and p_epoch == epoch and p_points_me
    do_take = accepting and p_committed and (p_valid or not p_alive)
    do_reclaim = accepting and not do_take and ((p_valid and not p_proposing) or not p_alive)

    to_idle = do_abort or do_release or do_take or do_reclaim
    proposals = state[TRADE_PROPOSALS, b] + (1 if do_propose else 0)
    out[TRADE_PROPOSALS, b] = proposals
    if do_accept:
        out[TRADE_SLOT, b] = -1
        out[TRADE_PHASE, b] = ACCEPTING
        out[TRADE_PARTNER, b] = k_accept
        out[TRADE_EPOCH, b] = v_epoch[k_accept]
        out[TRADE_GIVE, b] = v_give[k_accept]
        out[TRADE_TAKE, b] = slot
    elif do_propose:
        out[TRADE_PHASE, b] = PROPOSING
        out[TRADE_PARTNER, b] = k_propose
        out[TRADE_EPOCH, b] = proposals
        out[TRADE_GIVE, b] = slot
        out[TRADE_TAKE, b] = v_slot[k_propose]
    elif do_commit:
        out[TRADE_SLOT, b] = take
        out[TRADE_PHASE, b] = COMMITTED
        out[TRADE_TRADES, b] += 1
    elif to_idle:
        if do_take:
            out[TRADE_SLOT, b] = give
            out[TRADE_TRADES, b] += 1
        elif do_reclaim:
            out[TRADE_SLOT, b] = take
        out[TRADE_PHASE, b] = IDLE
        out[TRADE_PARTNER, b] = -1
    if do_accept or do_propose or do_commit or to_idle:
        out_since[b] = t
    return True


def step(
    t: float,
    me: np.ndarray,
    state: np.ndarray,
    since: np.ndarray,
    valid: np.ndarray,
    alive: np.ndarray,
    v_slot: np.ndarray,
    v_phase: np.ndarray,
    v_partner: np.ndarray,
    v_epoch: np.ndarray,
    v_give: np.ndarray,
    v_take: np.ndarray,
    want: np.ndarray,
    may_propose: np.ndarray,
    score: np.ndarray,
    timeout: np.ndarray,
    out: np.ndarray,
    out_since: np.ndarray,
) -> int:
    """One tick of the handshake for B robots (zform.assignment.trade_step): the packed
    state (8, B) and ``since`` (B,) into ``out`` and ``out_since``, from the (B, K) views.
    Returns how many robots are inside a handshake or start one."""
    busy = 0
    for b in range(me.shape[0]):
        if _step_row(b, t, me[b], state, since, valid[b], alive[b], v_slot[b], v_phase[b],
                     v_partner[b], v_epoch[b], v_give[b], v_take[b], want[b], may_propose[b],
                     score[b], timeout[b], out, out_since):  # fmt: skip
            busy += 1
    return busy


def exchange(
    t: float,
    me: np.ndarray,
    role: np.ndarray,
    slot: np.ndarray,
    alive_self: np.ndarray,
    hazard: np.ndarray,
    link_age: np.ndarray,
    in_transition: bool,
    q: np.ndarray,
    goal: np.ndarray,
    q_j: np.ndarray,
    goal_j: np.ndarray,
    usable: np.ndarray,
    in_range: np.ndarray,
    alive: np.ndarray,
    nb_role: np.ndarray,
    nb_slot: np.ndarray,
    slot_j: np.ndarray,
    nb_phase: np.ndarray,
    nb_partner: np.ndarray,
    nb_epoch: np.ndarray,
    give_j: np.ndarray,
    take_j: np.ndarray,
    params: np.ndarray,
    state: np.ndarray,
    since: np.ndarray,
    out: np.ndarray,
    out_since: np.ndarray,
    waiting: np.ndarray,
) -> int:
    """A replan's trade step for B robots (AgentBatch._trade): eq. (9)'s test of every
    sender in range against the robot's shape point ``q`` and trade goal ``goal`` (B, 4)
    and the senders' ``q_j``, ``goal_j`` (B, K, 4); who may propose (a change under way, or
    off its goal, and neither dead nor holding near a dead robot); then one tick of the
    handshake (:func:`step`) on the state (8, B) and ``since``, into ``out`` and
    ``out_since``, and whether each robot waits for its trade into ``waiting`` (B,).

    ``params``: trade timeout, plan period, the distance off its goal that still needs
    trades, and the link age in plan periods beyond which a robot
    waits (``EXCHANGE_*`` of zform.kernels.layout). The senders' slots ``slot_j``,
    ``give_j`` and ``take_j`` are in the receiver's shape; ``nb_slot`` as broadcast. Returns
    how many robots are inside a handshake or start one."""
    timeout_s = params[EXCHANGE_TIMEOUT]
    period = params[EXCHANGE_PERIOD]
    k_count = q_j.shape[1]
    valid = np.empty(k_count, dtype=np.bool_)
    want = np.empty(k_count, dtype=np.bool_)
    score = np.empty(k_count)
    sender_slot = np.empty(k_count, dtype=np.int64)
    busy = 0
    for b in range(me.shape[0]):
        pending = False
        for k in range(k_count):
            # eq. (9): trade iff v_ij . w_ij < 0. Every robot trades, the leader included.
            s = 0.0
            for a in range(3):
                s += (q_j[b, k, a] - q[b, a]) * (goal_j[b, k, a] - goal[b, a])
            score[k] = s
            robot = nb_role[b, k] != ROLE_VIRTUAL
            want[k] = (
                s < 0.0
                and in_range[b, k]
                and robot
                and role[b] != ROLE_VIRTUAL
                and slot[b] >= 0
                and nb_slot[b, k] >= 0
            )
            pending = pending or want[k]
            valid[k] = usable[b, k] and robot
            sender_slot[k] = slot_j[b, k] if alive[b, k] else -1  # a dead robot owns nothing
        off = 0.0
        for a in range(3):
            off += (goal[b, a] - q[b, a]) * (goal[b, a] - q[b, a])
        moving = in_transition or math.sqrt(off) > params[EXCHANGE_OFF_GOAL]
        may_propose = moving and alive_self[b] and not hazard[b]
        # A proposal waits for the partner's answer: one round trip, two of the link's ages.
        timeout = max(timeout_s, 2.0 * link_age[b] + 2.0 * period)
        if _step_row(b, t, me[b], state, since, valid, alive[b], sender_slot, nb_phase[b],
                     nb_partner[b], nb_epoch[b], give_j[b], take_j[b], want, may_propose,
                     score, timeout, out, out_since):  # fmt: skip
            busy += 1
        phase = out[TRADE_PHASE, b]
        pending = pending or phase in (PROPOSING, ACCEPTING)
        slow = link_age[b] > params[EXCHANGE_HOLD_AGE] * period
        waiting[b] = moving and slow and pending
    return busy


EXCHANGE_SIGNATURE = (
    "i8(f8, i8[:], i8[:], i8[:], b1[:], b1[:], f8[:], b1, f8[:, :], f8[:, :], f8[:, :, :], "
    "f8[:, :, :], b1[:, :], b1[:, :], b1[:, :], i8[:, :], i8[:, :], i8[:, :], i8[:, :], "
    "i8[:, :], i8[:, :], i8[:, :], i8[:, :], f8[:], i8[:, :], f8[:], i8[:, :], f8[:], b1[:])"
)
"""The numba signature :func:`exchange` is compiled for (zform/kernels/build.py)."""

STEP_SIGNATURE = (
    "i8(f8, i8[:], i8[:, :], f8[:], b1[:, :], b1[:, :], i8[:, :], i8[:, :], i8[:, :], "
    "i8[:, :], i8[:, :], i8[:, :], b1[:, :], b1[:], f8[:, :], f8[:], i8[:, :], f8[:])"
)
"""The numba signature :func:`step` is compiled for (zform/kernels/build.py)."""
