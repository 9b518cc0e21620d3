"""Watching the trade handshake of every trial at every plan step (global view).

The two-sided handshake of :func:`zform.assignment.trade_step` promises that the slots held
or in transit form a permutation at every instant, whatever messages are lost or late: a
proposer keeps its slot until it sees the acceptor release, the acceptor takes the
proposer's slot only after it sees the commit. Losses and delays only make a handshake
slower or make it abort. :class:`HandshakeMonitor` checks that promise from the simulator's
global state (no robot sees it) and counts what faults cost: aborts, reclaims and how long a
robot stays inside a handshake.

Vectorised over T trials of N robots: robot r of trial k is row ``k * N + r`` of the
:class:`~zform.assignment.TradeState`, and partners are robot ids 1..N (sender index 0 is
the virtual leader, which never trades). :func:`slot_tokens` is the batched twin of
:func:`zform.assignment.slot_tokens` (one team, ids 0..N-1), which the tests compare it with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from zform.assignment import ACCEPTING, COMMITTED, IDLE, PROPOSING, TradeState

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

STUCK_HANDSHAKE_S = 1.0
"""A robot inside one handshake (not IDLE) for longer than this counts as stuck: four times
the default proposal timeout (0.25 s), where a fault-free handshake takes three plan steps."""


def slot_tokens(state: TradeState, trials: int, robots: int) -> IntArray:
    """(T, N) slot each robot holds or has in transit (every robot alive).

    IDLE, PROPOSING and COMMITTED robots hold their owned slot. An ACCEPTING robot released
    its slot ``take`` and heads for its proposer's ``give``: the token is ``give`` once the
    proposer is COMMITTED to this robot and epoch (the proposer released ``give``), else
    ``take`` (the proposer still holds ``give``, or aborted and the acceptor will reclaim).
    """
    shape = (trials, robots)
    slot = state.slot.reshape(shape)
    phase = state.phase.reshape(shape)
    partner = state.partner.reshape(shape)
    epoch = state.epoch.reshape(shape)
    me = np.arange(1, robots + 1)[None, :]
    m = np.clip(partner - 1, 0, robots - 1)
    m_phase = np.take_along_axis(phase, m, axis=1)
    m_epoch = np.take_along_axis(epoch, m, axis=1)
    m_partner = np.take_along_axis(partner, m, axis=1)
    m_committed = (m_phase == COMMITTED) & (m_epoch == epoch) & (m_partner == me)
    transit = np.where(m_committed, state.give.reshape(shape), state.take.reshape(shape))
    return np.asarray(np.where(phase == ACCEPTING, transit, slot), dtype=np.int64)


def is_permutation(tokens: IntArray, slots: int) -> BoolArray:
    """(T,) whether each row of (T, N) tokens is a permutation of 0..slots-1."""
    return np.asarray(np.all(np.sort(tokens, axis=1) == np.arange(slots)[None, :], axis=1))


def owner_conflict(slot: IntArray) -> BoolArray:
    """(T,) whether two robots of a trial own the same slot (entries >= 0 of (T, N))."""
    s = np.sort(slot, axis=1)
    dup = (s[:, 1:] == s[:, :-1]) & (s[:, 1:] >= 0)
    return np.asarray(np.any(dup, axis=1))


@dataclass
class HandshakeCounts:
    """Per-trial totals, all (T,) arrays."""

    permutation_violations: IntArray  # plan steps whose tokens were not a permutation
    owner_conflicts: IntArray  # plan steps where two robots owned one slot
    aborted: IntArray  # proposals given up (PROPOSING -> IDLE without a commit)
    reclaimed: IntArray  # acceptors that took their own slot back (ACCEPTING -> IDLE, no trade)
    stuck: IntArray  # handshakes that lasted longer than STUCK_HANDSHAKE_S
    unfinished: IntArray  # robots still inside a handshake at the end
    longest_s: FloatArray  # longest time a robot spent inside one handshake, s


class HandshakeMonitor:
    """Checks and counts the trade handshake of T trials of N robots at each plan step.

    Call :meth:`update` with the trade state before and after every plan step, then read
    :meth:`counts`.
    """

    def __init__(self, trials: int, robots: int, start_s: float = 0.0) -> None:
        self.trials = trials
        self.robots = robots
        shape = (trials, robots)
        self._violations = np.zeros(trials, dtype=np.int64)
        self._owner = np.zeros(trials, dtype=np.int64)
        self._aborted = np.zeros(trials, dtype=np.int64)
        self._reclaimed = np.zeros(trials, dtype=np.int64)
        self._stuck = np.zeros(trials, dtype=np.int64)
        self._longest = np.zeros(trials)
        self._busy_since = np.full(shape, np.nan)  # time the current handshake began, s
        self._flagged = np.zeros(shape, dtype=bool)  # current handshake already counted stuck
        self._phase = np.full(shape, IDLE, dtype=np.int64)
        self._t = start_s

    def update(self, t: float, before: TradeState, after: TradeState) -> None:
        """One plan step at time t (s): ``before`` and ``after`` the agents' trade step."""
        shape = (self.trials, self.robots)
        tokens = slot_tokens(after, self.trials, self.robots)
        self._violations += ~is_permutation(tokens, self.robots)
        self._owner += owner_conflict(after.slot.reshape(shape))

        was = before.phase.reshape(shape)
        now = after.phase.reshape(shape)
        traded = after.trades.reshape(shape) > before.trades.reshape(shape)
        to_idle = (now == IDLE) & ~traded
        self._aborted += np.sum((was == PROPOSING) & to_idle, axis=1)
        self._reclaimed += np.sum((was == ACCEPTING) & to_idle, axis=1)

        busy = now != IDLE
        start = busy & np.isnan(self._busy_since)
        self._busy_since = np.where(start, t, self._busy_since)
        duration = np.where(busy, t - self._busy_since, 0.0)
        self._longest = np.maximum(self._longest, duration.max(axis=1))
        crossing = busy & ~self._flagged & (duration > STUCK_HANDSHAKE_S)
        self._stuck += np.sum(crossing, axis=1)
        self._flagged = np.where(busy, self._flagged | crossing, False)
        self._busy_since = np.where(busy, self._busy_since, np.nan)
        self._phase = now.copy()
        self._t = t

    def counts(self) -> HandshakeCounts:
        """Totals so far, per trial."""
        return HandshakeCounts(
            permutation_violations=self._violations.copy(),
            owner_conflicts=self._owner.copy(),
            aborted=self._aborted.copy(),
            reclaimed=self._reclaimed.copy(),
            stuck=self._stuck.copy(),
            unfinished=np.sum(self._phase != IDLE, axis=1).astype(np.int64),
            longest_s=self._longest.copy(),
        )
