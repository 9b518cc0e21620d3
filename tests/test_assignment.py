"""Tests of slot reassignment (Algorithm 2, eq. (9)) and the two-sided trade handshake."""

from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zform.assignment import (
    ACCEPTING,
    COMMITTED,
    IDLE,
    PROPOSING,
    LocalRule,
    OptimalRule,
    TradeState,
    TradeView,
    algorithm2_kinematic,
    initial_trade_state,
    kinematic_min_distance,
    local_descent,
    optimal_assignment,
    owned_slots_are_unique,
    ownership_violations,
    resolved_slot_map,
    rule_by_name,
    shape_sum_of_squares,
    simulate_trades,
    slot_tokens,
    trade_step,
    want_trade,
)
from zform.errors import InvalidParameter

ABS_TOL = 1e-9  # m^2, float identities
SAMPLE_TOL = 1e-6  # m, closed-form min distance vs dense sampling (from above)
D_R = 0.7  # m, effective robot diameter (docs/model.md §9)
PHYSICAL_DIAMETER = 0.54  # m, Hummingbird rotor tip to tip (docs/model.md §9)
DELTA = np.sqrt(2.0) * D_R  # m, eq. (10)
STUDY1_TOL = 0.01  # m, allowed shortfall below 1/sqrt(2) for the time-stepped replica
CAPT_TOL = 1e-9  # m
SETTLE_TICKS = 400  # 10 s at 40 Hz
SIM_SETTINGS = settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)

SQUARE = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]])
LINE = np.array([[-1.5, 0.0, 0.0], [-0.5, 0.0, 0.0], [0.5, 0.0, 0.0], [1.5, 0.0, 0.0]])


def separated_points(rng: np.random.Generator, n: int, sep: float, scale: float) -> np.ndarray:
    """n random 3-D points with pairwise distance >= sep (rejection sampling)."""
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = rng.uniform(-scale, scale, size=3)
        if all(np.linalg.norm(p - o) >= sep for o in pts):
            pts.append(p)
    return np.array(pts)


def pair_products(q: np.ndarray, goals: np.ndarray) -> np.ndarray:
    v = q[None, :, :3] - q[:, None, :3]
    w = goals[None, :, :3] - goals[:, None, :3]
    return np.einsum("ijk,ijk->ij", v, w)


# --------------------------------------------------------------------------------------
# eq. (9) and the descent identity
# --------------------------------------------------------------------------------------


@given(st.integers(0, 2**32 - 1), st.integers(2, 8))
@settings(deadline=None)
def test_trade_changes_sum_by_exactly_two_v_dot_w(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))  # 4th component (yaw) must be ignored (A4)
    goals = rng.normal(size=(n, 4))
    i, j = rng.choice(n, size=2, replace=False)
    swapped = goals.copy()
    swapped[[i, j]] = goals[[j, i]]
    vw = float((q[j, :3] - q[i, :3]) @ (goals[j, :3] - goals[i, :3]))
    change = shape_sum_of_squares(q, swapped) - shape_sum_of_squares(q, goals)
    assert change == pytest.approx(2.0 * vw, abs=ABS_TOL)
    assert bool(want_trade(q[i], goals[i], q[j], goals[j])) == (vw < 0.0)
    # Vectorised over all pairs at once.
    w_all = want_trade(q[:, None], goals[:, None], q[None, :], goals[None, :])
    assert np.array_equal(w_all, pair_products(q, goals) < 0.0)


def test_trade_identity_exact_rational() -> None:
    """The identity in exact arithmetic (no rounding can hide a sign error)."""
    rng = np.random.default_rng(7)
    for _ in range(50):
        qi, qj, gi, gj = (
            [Fraction(int(c), 7) for c in rng.integers(-20, 20, size=3)] for _ in range(4)
        )

        def sq(a: list[Fraction], b: list[Fraction]) -> Fraction:
            return sum(((x - y) ** 2 for x, y in zip(a, b, strict=True)), Fraction(0))

        before = sq(qi, gi) + sq(qj, gj)
        after = sq(qi, gj) + sq(qj, gi)
        vw = sum(
            ((a - b) * (c - d) for a, b, c, d in zip(qj, qi, gj, gi, strict=True)), Fraction(0)
        )
        assert after - before == 2 * vw


# --------------------------------------------------------------------------------------
# Pure references
# --------------------------------------------------------------------------------------


@given(st.integers(0, 2**32 - 1), st.integers(3, 8), st.booleans(), st.booleans())
@settings(deadline=None)
def test_local_descent_ends_stable_and_lower(
    seed: int, n: int, random_pivot: bool, masked: bool
) -> None:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 3))
    slots = rng.normal(size=(n + 2, 3))
    start = rng.permutation(n + 2)[:n]
    mask = None
    if masked:
        m = rng.random((n, n)) < 0.5
        mask = m | m.T
    sigma, trades = local_descent(q, slots, start, mask, rng if random_pivot else None)
    assert len(set(sigma.tolist())) == n
    assert set(sigma.tolist()) == set(start.tolist())  # trades only exchange slots
    prod = pair_products(q, slots[sigma])
    allowed = ~np.eye(n, dtype=bool) if mask is None else (mask & mask.T & ~np.eye(n, dtype=bool))
    assert not (allowed & (prod < 0.0)).any()
    before = shape_sum_of_squares(q, slots[start])
    after = shape_sum_of_squares(q, slots[sigma])
    assert (after < before) if trades else (after == before)
    # Strict descent never revisits an assignment.
    assert trades <= np.prod(np.arange(1, n + 1)) - 1


@given(st.integers(0, 2**32 - 1), st.integers(3, 8), st.booleans())
@settings(deadline=None)
def test_local_descent_swap_bound_holds_in_one_dimension(
    seed: int, n: int, random_pivot: bool
) -> None:
    """Collinear points and goals: each swap removes >= 1 inversion, so <= N(N-1)/2."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=3)
    q = rng.normal(size=(n, 1)) * direction
    slots = rng.normal(size=(n, 1)) * direction
    _, trades = local_descent(q, slots, rng.permutation(n), rng=rng if random_pivot else None)
    assert trades <= n * (n - 1) // 2


def test_paper_swap_bound_fails_in_three_dimensions() -> None:
    """Counterexample (exact arithmetic) to the paper's N(N-1)/2 bound: 3 robots, 4 swaps.

    We enumerate the graph of strictly improving swaps over the 3! assignments and find its
    longest path; the paper's count argument does not hold in 3-D.
    """
    q = [[10, 14, 4], [-5, -25, -3], [-4, 8, 14]]
    g = [[-7, -8, 5], [-4, 2, 7], [9, -4, 0]]

    def cost(perm: tuple[int, ...]) -> int:
        return sum(
            sum((a - b) ** 2 for a, b in zip(q[k], g[perm[k]], strict=True)) for k in range(3)
        )

    perms = list(itertools.permutations(range(3)))
    longest: dict[tuple[int, ...], int] = {}
    for perm in sorted(perms, key=cost):  # increasing cost: successors are done first
        best = 0
        for i, j in itertools.combinations(range(3), 2):
            nxt = list(perm)
            nxt[i], nxt[j] = nxt[j], nxt[i]
            if cost(tuple(nxt)) < cost(perm):
                best = max(best, 1 + longest[tuple(nxt)])
        longest[perm] = best
    assert longest[(0, 1, 2)] == 4 > 3
    # The float replica follows such a path with a random pivot (seed 0).
    qf, gf = np.array(q) / 10.0, np.array(g) / 10.0
    _, trades = local_descent(qf, gf, np.arange(3), rng=np.random.default_rng(0))
    assert trades == 4


@given(st.integers(0, 2**32 - 1), st.integers(2, 6))
@settings(deadline=None)
def test_optimal_assignment_is_brute_force_minimum(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3))
    goals = rng.normal(size=(n + 1, 3))
    sigma = optimal_assignment(x, goals)
    best = min(
        shape_sum_of_squares(x, goals[list(p)]) for p in itertools.permutations(range(n + 1), n)
    )
    assert shape_sum_of_squares(x, goals[sigma]) == pytest.approx(best, abs=ABS_TOL)
    # The optimum is a local-descent fixed point too.
    assert not (pair_products(x, goals[sigma]) < -ABS_TOL).any()


@given(st.integers(0, 2**32 - 1), st.integers(2, 6))
@settings(deadline=None)
def test_kinematic_min_distance_matches_dense_sampling(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(n, 3))
    g = rng.normal(size=(n, 3))
    b = np.linspace(0.0, 1.0, 20001)[:, None, None]
    path = (1.0 - b) * s + b * g  # (T, N, 3)
    i, j = np.triu_indices(n, 1)
    sampled = np.linalg.norm(path[:, j] - path[:, i], axis=-1).min()
    exact = float(kinematic_min_distance(s, g))
    assert exact <= sampled + 1e-12
    assert sampled - exact < SAMPLE_TOL
    # Batched call agrees with single calls.
    batch = kinematic_min_distance(np.stack([s, g]), np.stack([g, s]))
    assert batch.shape == (2,)
    assert batch[0] == pytest.approx(exact) and batch[1] == pytest.approx(exact)


@given(st.integers(0, 2**32 - 1), st.integers(2, 8))
@settings(max_examples=60, deadline=None)
def test_capt_optimal_assignment_keeps_delta_over_sqrt2(seed: int, n: int) -> None:
    """Starts and goals separated by >= Delta: optimal straight lines keep >= Delta/sqrt 2."""
    rng = np.random.default_rng(seed)
    s = separated_points(rng, n, DELTA, 2.0)
    g = separated_points(rng, n, DELTA, 2.0) + rng.normal(scale=0.5, size=3)
    sigma = optimal_assignment(s, g)
    assert float(kinematic_min_distance(s, g[sigma])) >= DELTA / np.sqrt(2.0) - CAPT_TOL


def test_study1_algorithm2_replica_min_distance(capsys: pytest.CaptureFixture[str]) -> None:
    """Square (1 m) -> line (1 m), h = Delta: every initial corner assignment, several pivots."""
    found = np.inf
    for perm in itertools.permutations(range(4)):
        for pivot in (None, 1, 2):
            rng = None if pivot is None else np.random.default_rng(pivot)
            res = algorithm2_kinematic(
                SQUARE[list(perm)], LINE, np.arange(4), steps=200, sensing_range=DELTA, rng=rng
            )
            found = min(found, res.min_distance)
            np.testing.assert_allclose(res.positions[-1], LINE[res.assignment], atol=1e-12)
    with capsys.disabled():
        print(f"\nStudy-1 Algorithm-2 replica: min distance {found:.4f} m (1/sqrt2 = 0.7071)")
    assert found >= 1.0 / np.sqrt(2.0) - STUDY1_TOL
    assert found >= D_R  # no intrusion into d_r (docs/model.md §9: 0.702 m)


def test_rules_share_one_interface() -> None:
    rng = np.random.default_rng(3)
    q = rng.normal(size=(5, 3))
    slots = rng.normal(size=(5, 3))
    cur = np.arange(5)
    local = rule_by_name("local")
    optimal = rule_by_name("optimal")
    assert isinstance(local, LocalRule) and isinstance(optimal, OptimalRule)
    a_loc = local.assign(q, slots, cur)
    a_opt = optimal.assign(q, slots, cur)
    assert shape_sum_of_squares(q, slots[a_opt]) <= shape_sum_of_squares(q, slots[a_loc]) + ABS_TOL
    assert not (pair_products(q, slots[a_loc]) < 0.0).any()
    # A tiny sensing range forbids every trade.
    assert np.array_equal(rule_by_name("local", sensing_range=1e-9).assign(q, slots, cur), cur)
    with pytest.raises(InvalidParameter):
        rule_by_name("greedy")


# --------------------------------------------------------------------------------------
# Handshake: unit behaviour
# --------------------------------------------------------------------------------------


def view_of(states: TradeState, want: np.ndarray, valid: np.ndarray | None = None) -> TradeView:
    """Everyone sees everyone's current state (N receivers x N senders)."""
    n = states.slot.shape[0]

    def rep(a: np.ndarray) -> np.ndarray:
        return np.broadcast_to(a, (n, n)).copy()

    ok = np.ones((n, n), dtype=bool) if valid is None else valid
    return TradeView(
        valid=ok,
        alive=np.ones((n, n), dtype=bool),
        slot=rep(states.slot),
        phase=rep(states.phase),
        partner=rep(states.partner),
        epoch=rep(states.epoch),
        give=rep(states.give),
        take=rep(states.take),
        want=want,
    )


def step_all(s: TradeState, t: float, want: np.ndarray, timeout: float = 0.25) -> TradeState:
    n = s.slot.shape[0]
    return trade_step(
        s,
        np.arange(n),
        t,
        view_of(s, want),
        may_propose=np.ones(n, dtype=bool),
        score=np.where(want, -1.0, 0.0),
        propose_timeout=timeout,
    )


def test_handshake_sequence_two_robots() -> None:
    want = np.array([[False, True], [True, False]])
    s0 = initial_trade_state([5, 9])
    s1 = step_all(s0, 0.0, want)  # 0 proposes (lower id), 1 sees 0 IDLE and does nothing
    assert s1.phase.tolist() == [PROPOSING, IDLE]
    assert (s1.give[0], s1.take[0], s1.partner[0], s1.epoch[0]) == (5, 9, 1, 1)
    s2 = step_all(s1, 0.025, np.zeros((2, 2), dtype=bool))
    assert s2.phase.tolist() == [PROPOSING, ACCEPTING] and s2.slot.tolist() == [5, -1]
    s3 = step_all(s2, 0.05, np.zeros((2, 2), dtype=bool))
    assert s3.phase.tolist() == [COMMITTED, ACCEPTING] and s3.slot.tolist() == [9, -1]
    s4 = step_all(s3, 0.075, np.zeros((2, 2), dtype=bool))
    assert s4.phase.tolist() == [COMMITTED, IDLE] and s4.slot.tolist() == [9, 5]
    s5 = step_all(s4, 0.1, np.zeros((2, 2), dtype=bool))
    assert s5.phase.tolist() == [IDLE, IDLE] and s5.slot.tolist() == [9, 5]
    assert s5.trades.tolist() == [1, 1]


def test_late_accept_of_aborted_epoch_is_ignored() -> None:
    want = np.array([[False, True], [True, False]])
    s = step_all(initial_trade_state([0, 1]), 0.0, want)  # 0 proposes epoch 1
    assert s.phase[0] == PROPOSING
    # 1 never hears it; 0 times out and aborts, keeping its slot.
    s = trade_step(
        s,
        np.arange(2),
        1.0,
        view_of(s, want, valid=np.zeros((2, 2), dtype=bool)),
        may_propose=np.zeros(2, dtype=bool),
        score=np.zeros((2, 2)),
    )
    assert s.phase.tolist() == [IDLE, IDLE] and s.slot.tolist() == [0, 1]
    # A stale view in which 1 ACCEPTS epoch 1, while 0 has moved on to a new proposal.
    stale = TradeState(
        slot=np.array([0, -1]),
        phase=np.array([PROPOSING, ACCEPTING]),
        partner=np.array([1, 0]),
        epoch=np.array([1, 1]),
        give=np.array([0, 0]),
        take=np.array([1, 1]),
        since=np.zeros(2),
        trades=np.zeros(2, dtype=np.int64),
        proposals=np.array([1, 0]),
    )
    mine = TradeState(
        slot=np.array([0]),
        phase=np.array([PROPOSING]),
        partner=np.array([1]),
        epoch=np.array([2]),
        give=np.array([0]),
        take=np.array([1]),
        since=np.array([1.0]),
        trades=np.array([0]),
        proposals=np.array([2]),
    )
    v = view_of(stale, np.zeros((2, 2), dtype=bool))
    row = TradeView(**{k: getattr(v, k)[:1] for k in TradeView.__dataclass_fields__})
    out = trade_step(
        mine, np.array([0]), 1.05, row, may_propose=np.array([True]), score=np.zeros((1, 2))
    )
    assert out.phase[0] == PROPOSING and out.slot[0] == 0  # no commit on epoch mismatch


@given(st.integers(0, 2**32 - 1))
@settings(max_examples=50, deadline=None)
def test_trade_step_batch_equals_rows(seed: int) -> None:
    """A batch of B robots gives the same result as B separate calls with B = 1."""
    rng = np.random.default_rng(seed)
    b, k = 6, 6
    state = TradeState(
        slot=rng.integers(-1, 6, size=b),
        phase=rng.integers(0, 4, size=b),
        partner=rng.integers(-1, k, size=b),
        epoch=rng.integers(0, 3, size=b),
        give=rng.integers(-1, 6, size=b),
        take=rng.integers(-1, 6, size=b),
        since=rng.uniform(0, 1, size=b),
        trades=rng.integers(0, 3, size=b),
        proposals=rng.integers(0, 3, size=b),
    )
    view = TradeView(
        valid=rng.random((b, k)) < 0.7,
        alive=rng.random((b, k)) < 0.9,
        slot=rng.integers(-1, 6, size=(b, k)),
        phase=rng.integers(0, 4, size=(b, k)),
        partner=rng.integers(-1, k, size=(b, k)),
        epoch=rng.integers(0, 3, size=(b, k)),
        give=rng.integers(-1, 6, size=(b, k)),
        take=rng.integers(-1, 6, size=(b, k)),
        want=rng.random((b, k)) < 0.5,
    )
    ids = rng.permutation(k)[:b]
    may = rng.random(b) < 0.8
    score = rng.normal(size=(b, k))
    whole = trade_step(state, ids, 0.9, view, may_propose=may, score=score)
    for r in range(b):
        one = trade_step(
            TradeState(
                **{f: getattr(state, f)[r : r + 1] for f in TradeState.__dataclass_fields__}
            ),
            ids[r : r + 1],
            0.9,
            TradeView(**{f: getattr(view, f)[r : r + 1] for f in TradeView.__dataclass_fields__}),
            may_propose=may[r : r + 1],
            score=score[r : r + 1],
        )
        for f in TradeState.__dataclass_fields__:
            assert getattr(one, f)[0] == getattr(whole, f)[r], f


# --------------------------------------------------------------------------------------
# Handshake: message-level simulation
# --------------------------------------------------------------------------------------


def random_formation(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    starts = separated_points(rng, n, DELTA, 2.0)
    slots = separated_points(rng, n, DELTA, 2.0)
    return starts, slots


def check_every_tick(res, n: int, conserve: bool) -> None:  # type: ignore[no-untyped-def]
    for tick, (s, live) in enumerate(zip(res.states, res.live, strict=True)):
        problems = ownership_violations(s, live, np.arange(n) if conserve else None)
        assert not problems, f"tick {tick}: {problems}"
        assert owned_slots_are_unique(s.slot[live])


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(3, 8),
    loss=st.floats(0.0, 0.5),
    delay=st.integers(0, 5),
    h=st.sampled_from([np.inf, DELTA, 2.0]),
    moving=st.booleans(),
)
@SIM_SETTINGS
def test_handshake_keeps_a_permutation_every_tick(
    seed: int, n: int, loss: float, delay: int, h: float, moving: bool
) -> None:
    rng = np.random.default_rng(seed)
    starts, slots = random_formation(rng, n)
    res = simulate_trades(
        starts,
        slots,
        rng.permutation(n),
        ticks=240,
        rng=rng,
        transition_ticks=160 if moving else None,
        sensing_range=h,
        loss=loss,
        max_delay_ticks=delay,
    )
    check_every_tick(res, n, conserve=True)


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(3, 8),
    loss=st.floats(0.0, 0.5),
    delay=st.integers(0, 5),
)
@SIM_SETTINGS
def test_handshake_with_robot_deaths(seed: int, n: int, loss: float, delay: int) -> None:
    rng = np.random.default_rng(seed)
    starts, slots = random_formation(rng, n)
    deaths = np.where(rng.random(n) < 0.4, rng.integers(1, 60, size=n), -1)
    res = simulate_trades(
        starts,
        slots,
        rng.permutation(n),
        ticks=SETTLE_TICKS,
        rng=rng,
        loss=loss,
        max_delay_ticks=delay,
        death_ticks=deaths.tolist(),
    )
    check_every_tick(res, n, conserve=False)
    final, live = res.states[-1], res.live[-1]
    # Survivors end owning distinct slots (delayed ACCEPTs resolved via the lease).
    assert (final.slot[live] >= 0).all(), (final.slot, final.phase, live)


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 8), delay=st.integers(0, 5))
@SIM_SETTINGS
def test_handshake_settles_to_local_descent_fixed_point(seed: int, n: int, delay: int) -> None:
    """Fixed points, no loss: all IDLE owning slots, no pair with v.w < 0 left."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 3))
    slots = rng.normal(size=(n, 3))
    res = simulate_trades(
        q, slots, rng.permutation(n), ticks=SETTLE_TICKS, rng=rng, max_delay_ticks=delay
    )
    check_every_tick(res, n, conserve=True)
    final = res.states[-1]
    assert (final.phase == IDLE).all() and (final.slot >= 0).all()
    assert not (pair_products(q, slots[final.slot]) < 0.0).any()
    # Same class as the pure reference: both are local-descent fixed points.
    ref, _ = local_descent(q, slots, res.states[0].slot)
    assert not (pair_products(q, slots[ref]) < 0.0).any()


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 8))
@SIM_SETTINGS
def test_every_trade_strictly_lowers_the_sum(seed: int, n: int) -> None:
    """Zero delay, exact positions: the sum over tokens drops exactly at each commit."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 3))
    slots = rng.normal(size=(n, 3))
    res = simulate_trades(q, slots, rng.permutation(n), ticks=200, rng=rng)
    sums = np.array(
        [
            shape_sum_of_squares(q, slots[slot_tokens(s, live)])
            for s, live in zip(res.states, res.live, strict=True)
        ]
    )
    commits_at = {e.tick for e in res.events}
    for tick in range(len(sums) - 1):
        drop = sums[tick + 1] - sums[tick]
        if tick in commits_at:
            expected = sum(2.0 * e.vw for e in res.events if e.tick == tick)
            assert drop < 0.0
            assert drop == pytest.approx(expected, abs=ABS_TOL)
        else:
            assert drop == pytest.approx(0.0, abs=ABS_TOL)
    assert all(e.vw < 0.0 for e in res.events)
    assert res.states[-1].trades.sum() == 2 * len(res.events)


def _mutant(kind: str):  # type: ignore[no-untyped-def]
    """Plausible wrong protocols; the invariant checker must catch each of them."""
    import zform.assignment as mod

    real = mod.trade_step

    def wrong(state: TradeState, my_id, t, view, **kwargs) -> TradeState:  # type: ignore[no-untyped-def]
        new = real(state, my_id, t, view, **kwargs)
        slot = new.slot
        if kind == "proposer switches at once":
            started = (new.phase == PROPOSING) & (state.phase != PROPOSING)
            slot = np.where(started, new.take, new.slot)
        elif kind == "acceptor keeps its slot":
            started = (new.phase == ACCEPTING) & (state.phase != ACCEPTING)
            slot = np.where(started, state.slot, new.slot)
        elif kind == "acceptor reclaims on timeout":
            late = (new.phase == ACCEPTING) & (t - new.since > 0.05)
            slot = np.where(late, new.take, new.slot)
            return TradeState(
                **{
                    **{f: getattr(new, f) for f in TradeState.__dataclass_fields__},
                    "slot": slot,
                    "phase": np.where(late, IDLE, new.phase),
                    "partner": np.where(late, -1, new.partner),
                }
            )
        return TradeState(
            **{**{f: getattr(new, f) for f in TradeState.__dataclass_fields__}, "slot": slot}
        )

    return wrong


@pytest.mark.parametrize(
    "kind", ["proposer switches at once", "acceptor keeps its slot", "acceptor reclaims on timeout"]
)
def test_wrong_protocols_are_caught(kind: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Mutation check: each broken variant violates the checked invariants."""
    import zform.assignment as mod

    monkeypatch.setattr(mod, "trade_step", _mutant(kind))
    caught = 0
    for seed in range(10):
        rng = np.random.default_rng(seed)
        q = rng.normal(size=(6, 3))
        slots = rng.normal(size=(6, 3))
        res = simulate_trades(
            q, slots, np.arange(6), ticks=120, rng=rng, max_delay_ticks=4, loss=0.3
        )
        if any(
            ownership_violations(s, live, np.arange(6))
            for s, live in zip(res.states, res.live, strict=True)
        ):
            caught += 1
    assert caught >= 8


def test_study1_handshake_replica(capsys: pytest.CaptureFixture[str]) -> None:
    """Square -> line through the message-level handshake (measurement, docs/model.md §9).

    The handshake takes >= 3 ticks, during which the acceptor holds its point; at h = Delta
    this latency eats into the kinematic margin (measured ~0.68 m < d_r).  We only assert
    no physical contact and report the numbers.
    """
    report = []
    for h in (DELTA, 1.5 * DELTA, 3.0):
        found = np.inf
        stuck = 0
        for perm in itertools.permutations(range(4)):
            rng = np.random.default_rng(sum(perm))
            res = simulate_trades(
                SQUARE[list(perm)],
                LINE,
                np.arange(4),
                ticks=260,
                rng=rng,
                transition_ticks=200,
                sensing_range=h,
            )
            check_every_tick(res, 4, conserve=True)
            found = min(found, res.min_distance)
            stuck += int((res.states[-1].slot < 0).sum())
        report.append(f"h={h:.3f} m: min {found:.4f} m, stuck {stuck}")
        assert stuck == 0
        assert found >= PHYSICAL_DIAMETER
    with capsys.disabled():
        print("\nStudy-1 handshake replica: " + "; ".join(report))


VIEW_FIELDS = ("valid", "alive", "slot", "phase", "partner", "epoch", "give", "take", "want")
STATE_FIELDS = ("slot", "phase", "partner", "epoch", "give", "take", "since", "trades", "proposals")


def test_idle_fast_path_changes_what_the_full_rules_change() -> None:
    # trade_step returns its input when nobody is in a handshake and nobody starts one. Rows
    # are independent, so an extra robot inside a handshake forces the full rules on the same
    # rows: they must give the same result.
    rng = np.random.default_rng(5)
    b, k = 3, 6
    fast_taken = 0
    for _ in range(400):
        me = np.array([0, 2, 4])
        slot = rng.integers(-1, k, size=b)
        state = TradeState(
            slot=slot,
            phase=np.full(b, IDLE),
            partner=np.full(b, -1),
            epoch=rng.integers(0, 5, size=b),
            give=np.full(b, -1),
            take=np.full(b, -1),
            since=rng.uniform(0, 5, size=b),
            trades=rng.integers(0, 3, size=b),
            proposals=rng.integers(0, 3, size=b),
        )
        phases = rng.choice([IDLE, IDLE, IDLE, PROPOSING, ACCEPTING, COMMITTED], size=(b, k))
        view = TradeView(
            valid=rng.random((b, k)) < 0.8,
            alive=rng.random((b, k)) < 0.9,
            slot=rng.integers(-1, k, size=(b, k)),
            phase=phases,
            partner=rng.integers(-1, k, size=(b, k)),
            epoch=rng.integers(0, 5, size=(b, k)),
            give=rng.integers(-1, k, size=(b, k)),
            take=rng.integers(-1, k, size=(b, k)),
            want=rng.random((b, k)) < 0.3,
        )
        may = rng.random(b) < 0.5
        score = rng.normal(size=(b, k))
        out = trade_step(state, me, 6.0, view, may_propose=may, score=score)
        if out is not state:
            continue
        fast_taken += 1

        def plus_one(a: np.ndarray, extra: object) -> np.ndarray:
            return np.concatenate([np.asarray(a), np.asarray([extra])])

        forced_state = TradeState(
            slot=plus_one(state.slot, 1),
            phase=plus_one(state.phase, PROPOSING),
            partner=plus_one(state.partner, 5),
            epoch=plus_one(state.epoch, 1),
            give=plus_one(state.give, 1),
            take=plus_one(state.take, 2),
            since=plus_one(state.since, 6.0),
            trades=plus_one(state.trades, 0),
            proposals=plus_one(state.proposals, 1),
        )
        forced_view = TradeView(
            **{
                f: np.concatenate([np.asarray(getattr(view, f)), np.asarray(getattr(view, f))[:1]])
                for f in VIEW_FIELDS
            }
        )
        full = trade_step(
            forced_state,
            plus_one(me, 1),
            6.0,
            forced_view,
            may_propose=plus_one(may, False),
            score=np.concatenate([score, score[:1]]),
        )
        for f in STATE_FIELDS:
            np.testing.assert_array_equal(np.asarray(getattr(full, f))[:b], getattr(state, f))
    assert 20 < fast_taken < 400  # both paths taken


# ------------------------------------------------------------ slot maps from the shapes


def _builtin_schedules() -> list[tuple[str, object]]:
    from zform.scenario import builtin_names
    from zform.scenario_file import load_scenario
    from zform.team.schedule import ShapeSchedule

    return [(n, ShapeSchedule.from_scenario(load_scenario(n))) for n in builtin_names()]


@pytest.mark.parametrize(("name", "schedule"), _builtin_schedules())
def test_resolved_maps_leave_no_trade_and_keep_pairs_apart(name: str, schedule: object) -> None:
    """After the map no pair of a built-in change wants a trade by eq. (9), and synchronised
    straight paths keep every pair Δ/√2 apart (the closed form, checked by sampling)."""
    from zform.team.schedule import ShapeSchedule

    assert isinstance(schedule, ShapeSchedule)
    for k in range(1, schedule.offsets.shape[0]):
        old, new = schedule.offsets[k - 1, :, :3], schedule.offsets[k, :, :3]
        m = schedule.slot_maps[k]
        assert sorted(m.tolist()) == list(range(len(m)))
        v = old[None] - old[:, None]
        w = new[m][None] - new[m][:, None]
        assert np.einsum("ijk,ijk->ij", v, w).min() >= -1e-9, (name, k)
        spacing = min(
            float(np.min(np.linalg.norm(x[None] - x[:, None], axis=-1) + 1e9 * np.eye(len(x))))
            for x in (old, new)
        )
        b = np.linspace(0.0, 1.0, 401)[:, None, None]
        path = (1.0 - b) * old[None] + b * new[m][None]  # (B, N, 3)
        gaps = np.linalg.norm(path[:, None] - path[:, :, None], axis=-1)
        gaps += 1e9 * np.eye(len(m))
        assert gaps.min() >= spacing / np.sqrt(2.0) - 1e-9, (name, k)
        assert abs(kinematic_min_distance(old, new[m]) - gaps.min()) < 1e-3


@settings(max_examples=60, deadline=None)
@given(st.integers(min_value=0, max_value=10_000), st.integers(min_value=2, max_value=7))
def test_resolved_map_is_a_stable_permutation_no_worse_than_staying(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    old, new = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    m = resolved_slot_map(old, new)
    assert sorted(m.tolist()) == list(range(n))
    # No improving swap is left (brute force over every pair, independent of local_descent).
    for i, j in itertools.combinations(range(n), 2):
        swapped = m.copy()
        swapped[[i, j]] = swapped[[j, i]]
        before = np.sum((old - new[m]) ** 2)
        assert np.sum((old - new[swapped]) ** 2) >= before - 1e-9
    assert np.sum((old - new[m]) ** 2) <= np.sum((old - new) ** 2) + 1e-12


def test_resolved_map_ignores_ties_below_the_rounding_of_another_machine() -> None:
    """Square to line has pairs with v.w = 0 exactly: noise of 1e-12 m must not flip them."""
    from zform.shapes import builtin_shape

    square = np.asarray(builtin_shape("square", 4, edge=1.0).offsets)[:, :3]
    line = np.asarray(builtin_shape("line", 4, spacing=1.0).offsets)[:, :3]
    reference = resolved_slot_map(square, line)
    rng = np.random.default_rng(5)
    for _ in range(50):
        noisy = square + 1e-12 * rng.normal(size=square.shape)
        assert resolved_slot_map(noisy, line).tolist() == reference.tolist()
