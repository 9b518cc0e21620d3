"""The compiled kernels (zform.kernels) against numpy references of the same formulas."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from numpy.polynomial import polynomial

from zform import kernels
from zform.assignment import (
    ACCEPTING,
    COMMITTED,
    IDLE,
    PROPOSING,
    TradeState,
    TradeView,
    pack_trade_state,
    trade_step,
    unpack_trade_state,
)
from zform.confidence import (
    DISTANCE_WEIGHT_FLOOR,
    FOLLOWER_WEIGHT_BOUND,
    confidence_weights,
    leader_floor_for_age,
    with_leader_floor,
)
from zform.kernels import layout
from zform.planner import follower_solver
from zform.polynomials import shift, shift_tables
from zform.scenario import SeparationConfig
from zform.scenario_file import load_scenario
from zform.shapes import Progress
from zform.team.agent_core import MAX_HOLD_HOPS
from zform.team.broadcast import ROLE_FOLLOWER, ROLE_LEADER, ROLE_VIRTUAL, PlanBroadcast
from zform.team.schedule import TAIL_SPEED_MPS, ShapeSchedule
from zform.team.separation import (
    CHECK_TOLERANCE,
    AssumptionMonitor,
    LayerCounters,
    _barrier_bounds,
    _wall_bounds,
    check_params,
    positions_now,
    predict,
)

HORIZON = 1.0
STEPS = np.arange(20) * 0.05
TERMS = 11


def _run(
    backend_check: object,
    alpha: np.ndarray,
    coefficients: np.ndarray,
    age: np.ndarray,
    mask: np.ndarray,
    config: SeparationConfig,
) -> dict[str, np.ndarray]:
    b, k = mask.shape
    s = STEPS.size
    out = {
        "own": np.full((3, b, 1, s, 3), np.nan),
        "pj": np.full((b, k, s, 3), np.nan),
        "vj": np.full((b, k, s, 3), np.nan),
        "aj": np.full((b, k, s, 3), np.nan),
        "margin": np.full((b, k), np.nan),
        "bad": np.zeros(b, dtype=bool),
    }
    backend_check(  # type: ignore[operator]
        alpha[:, None], coefficients, age, mask, STEPS, HORIZON, check_params(config),
        out["own"][0], out["own"][1], out["own"][2], out["pj"], out["vj"], out["aj"],
        out["margin"], out["bad"],
    )  # fmt: skip
    return out


def _reference(
    alpha: np.ndarray,
    coefficients: np.ndarray,
    age: np.ndarray,
    mask: np.ndarray,
    config: SeparationConfig,
) -> dict[str, np.ndarray]:
    """The same quantities from numpy's polynomial evaluation and the layer's numpy barrier
    and wall formulas."""
    b = mask.shape[0]
    own = np.empty((3, b, STEPS.size, 3))
    for d in range(3):
        for r in range(b):
            for i in range(3):
                c = polynomial.polyder(alpha[r, i], d) if d else alpha[r, i]
                own[d, r, :, i] = polynomial.polyval(STEPS, c)
    pj, vj, aj = predict(coefficients[..., :3, :], age, STEPS, HORIZON)
    speed = np.linalg.norm(vj[:, :, 0], axis=-1)
    heard = np.any(mask, axis=1)
    margin = np.where(heard[:, None], config.margin(age, speed), 0.0)
    n, bound = _barrier_bounds(
        config, own[0], own[1], np.moveaxis(pj, 1, 2), np.moveaxis(vj, 1, 2),
        np.moveaxis(aj, 1, 2), margin[:, None, :],
    )  # fmt: skip
    lhs = np.einsum("rski,rsi->rsk", n, own[2])
    broken = np.any((lhs < bound - CHECK_TOLERANCE) & mask[:, None, :], axis=(1, 2))
    lo, hi = _wall_bounds(config, own[0], own[1])
    wall = np.any((own[2] < lo - CHECK_TOLERANCE) | (own[2] > hi + CHECK_TOLERANCE), axis=(1, 2))
    z = ~heard[:, None, None, None]
    return {
        "own": own,
        "pj": np.where(z, 0.0, pj),
        "vj": np.where(z, 0.0, vj),
        "aj": np.where(z, 0.0, aj),
        "margin": margin,
        "bad": broken | wall,
    }


def _random_case(seed: int, b: int = 12, k: int = 5) -> tuple[np.ndarray, ...]:
    """Plans around a formation a few metres across: some robots close enough to break a
    barrier, some ages past the neighbours' horizons, some senders masked out, a row with
    no neighbour at all and one near the floor."""
    rng = np.random.default_rng(seed)
    scale = 0.5 ** np.arange(TERMS)
    alpha = rng.normal(size=(b, 4, TERMS)) * scale
    alpha[:, :3, 0] = rng.uniform(-3.0, 3.0, size=(b, 3))
    alpha[:, 2, 0] = rng.uniform(0.5, 3.0, size=b)
    alpha[-1, 2, 0] = 0.25  # near the floor (box_min z = 0.2, wall margin 0.1)
    coefficients = rng.normal(size=(b, k, 4, TERMS)) * scale
    coefficients[..., :3, 0] = alpha[:, None, :3, 0] + rng.normal(size=(b, k, 3)) * 1.5
    age = rng.uniform(0.0, 1.6, size=(b, k))  # past the 1 s horizon for about a third
    mask = rng.uniform(size=(b, k)) > 0.3
    mask[0] = False
    return alpha, coefficients, age, mask


@pytest.mark.parametrize("seed", range(4))
def test_the_check_matches_the_numpy_formulas(seed: int) -> None:
    config = SeparationConfig()
    case = _random_case(seed)
    got = _run(kernels.kernels().separation_check, *case, config)
    want = _reference(*case, config)
    for name in ("own", "pj", "vj", "aj", "margin"):
        np.testing.assert_allclose(got[name].reshape(want[name].shape), want[name], atol=1e-12,
                                   rtol=1e-12, err_msg=name)  # fmt: skip
    np.testing.assert_array_equal(got["bad"], want["bad"])
    # The cases exercise both answers and every branch: a kept and a broken plan, a row
    # without neighbours, and a prediction past the horizon.
    assert got["bad"].any() and not got["bad"].all()
    assert not case[3][0].any() and (case[2] > HORIZON).any()


def test_a_broken_barrier_is_found_and_a_masked_sender_is_ignored() -> None:
    """Two robots 1 m apart closing at 2 m/s break the barrier of a 0.6 m separation; the
    same neighbour masked out, or far away, does not."""
    config = SeparationConfig()
    alpha = np.zeros((1, 4, TERMS))
    alpha[0, :3, 0] = (0.0, 0.0, 2.0)
    alpha[0, 0, 1] = 1.0  # toward the neighbour at 1 m/s
    neighbour = np.zeros((1, 1, 4, TERMS))
    neighbour[0, 0, :3, 0] = (1.0, 0.0, 2.0)
    neighbour[0, 0, 0, 1] = -1.0
    age = np.zeros((1, 1))
    check = kernels.kernels().separation_check
    assert _run(check, alpha, neighbour, age, np.ones((1, 1), bool), config)["bad"][0]
    assert not _run(check, alpha, neighbour, age, np.zeros((1, 1), bool), config)["bad"][0]
    far = neighbour.copy()
    far[0, 0, 0, 0] = 40.0
    far[0, 0, 0, 1] = 0.0
    assert not _run(check, alpha, far, age, np.ones((1, 1), bool), config)["bad"][0]


def test_the_compiled_module_and_numba_agree_bit_for_bit() -> None:
    """The same source compiled ahead of time and by numba in this process."""
    numba = pytest.importorskip("numba")
    from zform.kernels import separation

    if kernels.backend() != "aot":
        pytest.skip("the ahead-of-time build is not installed (a source tree never built)")
    jit = numba.njit(separation.CHECK_SIGNATURE)(separation.check)
    config = SeparationConfig()
    case = _random_case(7, b=30)
    aot = _run(kernels.kernels().separation_check, *case, config)
    jitted = _run(jit, *case, config)
    for name, value in aot.items():
        np.testing.assert_array_equal(value, jitted[name], err_msg=name)


def test_an_installed_zform_runs_the_ahead_of_time_build_without_numba() -> None:
    """What keeps an agent small: the agent process imports, and the layer runs, with neither
    numba nor LLVM loaded."""
    code = textwrap.dedent(
        """
        import sys
        import numpy as np
        import zform.runtime.agent_process
        from zform import kernels
        from zform.planner import follower_solver
        from zform.scenario import SeparationConfig
        from zform.team.separation import Neighbours, SeparationLayer
        layer = SeparationLayer(SeparationConfig(), follower_solver())
        alpha = np.zeros((1, 4, 11))
        alpha[0, 2, 0] = 2.0
        neighbours = Neighbours(alpha[:, None].copy(), np.zeros((1, 1)), np.ones((1, 1), bool))
        outcome = layer.apply(alpha, np.zeros((1, 4, 3)), neighbours)
        assert outcome.filtered[0]  # a neighbour in the same place: the barrier is broken
        assert kernels.backend() == "aot", kernels.backend()
        assert "numba" not in sys.modules and "llvmlite" not in sys.modules
        print("ok")
        """
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok"


def test_the_packed_configuration_has_each_field_in_its_place() -> None:
    config = SeparationConfig(gain=3.0, separation_m=0.7, box_min=(-9.0, -8.0, 0.3))
    params = check_params(config)
    assert params.shape == (layout.SEPARATION_PARAMS,)
    assert params[layout.GAIN] == 3.0 and params[layout.SEPARATION] == 0.7
    assert tuple(params[layout.BOX_MIN : layout.BOX_MIN + 3]) == (-9.0, -8.0, 0.3)
    assert tuple(params[layout.BOX_MAX : layout.BOX_MAX + 3]) == config.box_max
    assert params[layout.TOLERANCE] == CHECK_TOLERANCE


def test_a_build_older_than_its_source_is_not_run(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """An editable install whose kernel source was edited after the build: the source runs
    (compiled by numba), and the process says why."""
    pytest.importorskip("numba")
    if kernels.backend() != "aot":
        pytest.skip("the ahead-of-time build is not installed (a source tree never built)")
    edited = kernels.source_digest() ^ 1
    monkeypatch.setattr(kernels, "source_digest", lambda: edited)
    backend, module = kernels._load.__wrapped__()  # type: ignore[attr-defined]
    assert backend == "jit"
    assert "older than their source" in capsys.readouterr().err
    config = SeparationConfig()
    case = _random_case(3)
    np.testing.assert_array_equal(
        _run(module.separation_check, *case, config)["bad"],
        _run(kernels.kernels().separation_check, *case, config)["bad"],
    )


def test_the_kernels_source_flies_a_team_as_the_build_does(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A team flown on the source compiled by numba (a build older than its source) and on the
    ahead-of-time build: every kernel is called as the replan calls it (read-only views among
    its arguments), with the same results."""
    pytest.importorskip("numba")
    if kernels.backend() != "aot":
        pytest.skip("the ahead-of-time build is not installed (a source tree never built)")
    from zform.sim.simulator import run_batch

    scenario = dataclasses.replace(load_scenario("square-to-line"), duration_s=2.5)
    built, _ = run_batch(scenario, [0])
    source = kernels._jit()
    monkeypatch.setattr(kernels, "_load", lambda: ("jit", source))
    assert kernels.backend() == "jit"
    jitted, _ = run_batch(scenario, [0])
    assert dataclasses.asdict(jitted[0]) == dataclasses.asdict(built[0])


def test_positions_now_are_the_predictions_at_no_offset() -> None:
    _, coefficients, age, _ = _random_case(5)
    want, _, _ = predict(coefficients[..., :3, :], age, np.zeros(1), HORIZON)
    got = positions_now(coefficients, age, HORIZON)
    np.testing.assert_allclose(got, want[..., 0, :], atol=1e-12, rtol=1e-12)
    assert (age > HORIZON).any()


def _monitor_reference(
    monitor: AssumptionMonitor,
    t: float,
    latest: PlanBroadcast,
    mask: np.ndarray,
    own_reference: np.ndarray,
    position: np.ndarray,
    counters: LayerCounters,
) -> None:
    """AssumptionMonitor.check in numpy, its docstring's rules one by one."""
    cfg = monitor.config
    age = t - latest.t0
    counters.stale += np.sum(mask & (age > cfg.max_age_s), axis=1)
    future = age < -(cfg.clock_offset_s + monitor.period_s)
    counters.future_stamps += np.sum(mask & future, axis=1)
    held_c, held_t0, held_seq = monitor._coefficients, monitor._t0, monitor._seq
    new = mask & (latest.seq != held_seq) & (held_seq >= 0) & (latest.t0 > held_t0)
    for r, j in zip(*np.nonzero(new), strict=True):
        dt = latest.t0[r, j] - held_t0[r, j]
        then, velocity, _ = predict(held_c[r, j], np.asarray(dt), np.zeros(1), monitor.horizon_s)
        error = np.linalg.norm(latest.position[r, j] - then[0])
        bound = (
            2.0 * cfg.tracking_error_m
            + 0.5 * cfg.deviation_accel * dt**2
            + np.linalg.norm(velocity[0]) * cfg.clock_offset_s
        )
        counters.mispredicted[r] += int(error > bound)
        counters.max_prediction_error_m[r] = max(counters.max_prediction_error_m[r], error)
    off = np.linalg.norm(position - own_reference, axis=-1)
    counters.off_plan += off > cfg.tracking_error_m
    counters.max_off_plan_m = np.maximum(counters.max_off_plan_m, off)
    held = latest.seq >= 0
    monitor._coefficients = np.where(held[..., None, None], latest.coefficients[..., :3, :], held_c)
    monitor._t0 = np.where(held, latest.t0, held_t0)
    monitor._seq = np.where(held, latest.seq, held_seq)


def test_the_monitor_counts_as_its_rules_say() -> None:
    """Ten replans of 6 robots hearing 5 senders: plans that arrive, repeat, go stale, come
    stamped in the future, and senders that keep to their plans or depart from them."""
    config = SeparationConfig()
    b, k = 6, 5
    rng = np.random.default_rng(11)
    kernel = AssumptionMonitor(config, b, k, TERMS - 1, HORIZON, 0.025)
    numpy = AssumptionMonitor(config, b, k, TERMS - 1, HORIZON, 0.025)
    got, want = LayerCounters.zeros(b), LayerCounters.zeros(b)
    latest = PlanBroadcast.empty((b, k), TERMS - 1)
    scale = 0.5 ** np.arange(TERMS)
    for step in range(10):
        t = 0.025 * (step + 1)
        fresh = rng.uniform(size=(b, k)) < 0.6
        coefficients = rng.normal(size=(b, k, 4, TERMS)) * scale
        t0 = t - rng.choice([0.0, 0.01, 0.3, 1.4, -0.2], size=(b, k))  # late, stale, future
        previous = latest.coefficients[..., :3, :]
        held_then, _, _ = predict(previous, t0 - latest.t0, np.zeros(1), HORIZON)
        # Half the senders are where their previous plan put them, the others 1 m off.
        position = held_then[..., 0, :] + (rng.uniform(size=(b, k, 1)) < 0.5)
        latest = PlanBroadcast(
            **{
                **vars(latest),
                "seq": np.where(fresh, latest.seq + 1, latest.seq),
                "t0": np.where(fresh, t0, latest.t0),
                "coefficients": np.where(fresh[..., None, None], coefficients, latest.coefficients),
                "position": np.where(fresh[..., None], position, latest.position),
            }
        )
        mask = rng.uniform(size=(b, k)) < 0.8
        own = rng.normal(size=(b, 3))
        estimate = own + rng.normal(size=(b, 3)) * 0.1
        kernel.check(t, latest, mask, own, estimate, got)
        _monitor_reference(numpy, t, latest, mask, own, estimate, want)
    for name, value in vars(want).items():
        np.testing.assert_allclose(getattr(got, name), value, atol=1e-12, err_msg=name)
    np.testing.assert_array_equal(kernel._seq, numpy._seq)
    np.testing.assert_allclose(kernel._coefficients, numpy._coefficients, atol=0.0)
    for name in ("stale", "future_stamps", "mispredicted", "off_plan"):
        assert getattr(want, name).sum() > 0, name  # every rule fired somewhere


def _advance_reference(
    sched: ShapeSchedule, q: np.ndarray, goal: np.ndarray, t_from: np.ndarray, t_to: np.ndarray
) -> np.ndarray:
    """ShapeSchedule.advance's rule in numpy, from the schedule's own b(t)."""
    idx = sched.active(t_to)
    b_from, b_to = sched.b(idx, t_from), sched.b(idx, t_to)
    denom = 1.0 - b_from
    gap = np.linalg.norm((goal - q)[..., :3], axis=-1)
    tail = np.minimum(1.0, TAIL_SPEED_MPS * np.maximum(t_to - t_from, 0.0) / np.maximum(gap, 1e-12))
    beta = np.where(denom > 1e-12, (b_to - b_from) / np.where(denom > 1e-12, denom, 1.0), tail)
    return q + beta[..., None] * (goal - q)


@pytest.mark.parametrize("kind", list(Progress))
def test_advance_is_eq_8_with_the_tail(kind: Progress) -> None:
    """Points moved from times before, inside and after each change of square-to-line (the
    initial shape, a change that starts between the two times, a point held past the end),
    for both b(t) profiles, with the broadcasting the replan uses ((B, K) points, (B, 1)
    times)."""
    base = ShapeSchedule.from_scenario(load_scenario("square-to-line"))
    sched = dataclasses.replace(base, kind=kind)
    rng = np.random.default_rng(2)
    b, k = 40, 5
    span = float(sched.ends[-1]) + 3.0
    q = rng.normal(size=(b, k, 4))
    goal = q + rng.normal(size=(b, k, 4)) * rng.choice([0.0, 1e-13, 1.0], size=(b, k, 1))
    t_to = rng.uniform(0.0, span, size=(b, 1))
    t_from = t_to - rng.uniform(0.0, 4.0, size=(b, k))
    got = sched.advance(q, goal, t_from, t_to)
    want = _advance_reference(sched, q, goal, t_from, np.broadcast_to(t_to, (b, k)))
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-12)
    idx = sched.active(t_to[:, 0])
    b_from = sched.b(sched.active(np.broadcast_to(t_to, (b, k))), t_from)
    assert (idx == 0).any() and (idx > 0).any()  # the initial shape and a change
    assert (b_from >= 1.0).any() and (b_from < 1.0).any()  # the tail and eq. (8)


def _shape_points_reference(
    sched: ShapeSchedule, t: float, shape_index: np.ndarray, point: np.ndarray,
    point_time: np.ndarray, slot: np.ndarray, hazard: np.ndarray, waiting: np.ndarray,
    latest: PlanBroadcast,
) -> dict[str, np.ndarray]:  # fmt: skip
    """The shape points of a replan from ShapeSchedule's numpy methods, one by one."""
    b, k = latest.slot.shape
    tb = np.full(b, t)
    idx = sched.active(tb)
    frozen = hazard | waiting
    goal = np.where(frozen[:, None], point, sched.goal(idx, slot, hold=point))
    q = sched.advance(point, goal, point_time, tb)
    slot_goal = sched.goal(idx, slot, hold=q)
    goal = np.where(frozen[:, None], q, slot_goal)
    sender_index = sched.active(latest.t0)
    now = np.broadcast_to(idx[:, None], (b, k))
    slot_j = sched.relabel(latest.slot, sender_index, now)
    virtual = (latest.role == ROLE_VIRTUAL)[..., None]
    slot_goal_j = np.where(virtual, 0.0, sched.goal(now, slot_j, hold=latest.shape_point))
    goal_j = np.where((latest.hold > 0)[..., None], latest.shape_point, slot_goal_j)
    q_j = np.where(virtual, 0.0, sched.advance(latest.shape_point, goal_j, latest.t0, tb[:, None]))
    near_dead = ((latest.hold > 0) & (latest.hold <= MAX_HOLD_HOPS))[..., None]
    mine = np.broadcast_to(shape_index[:, None], (b, k))
    return {
        "q": q,
        "goal": goal,
        "goal_next": np.where(hazard[:, None], q, sched.next_goal(tb, slot, goal)),
        "trade_goal": np.where(hazard[:, None], q, slot_goal),
        "sender_index": sender_index,
        "slot_j": slot_j,
        "give_j": sched.relabel(latest.trade_give, sender_index, mine),
        "take_j": sched.relabel(latest.trade_take, sender_index, mine),
        "goal_j": goal_j,
        "q_j": q_j,
        "trade_goal_j": np.where(near_dead, q_j, slot_goal_j),
        "goal_next_j": np.where(
            virtual, 0.0, sched.next_goal(np.broadcast_to(tb[:, None], (b, k)), slot_j, goal_j)
        ),
    }


@pytest.mark.parametrize("kind", list(Progress))
@pytest.mark.parametrize("seed", range(3))
def test_shape_points_are_the_schedules_own(kind: Progress, seed: int) -> None:
    """The compiled shape points of a replan equal ShapeSchedule's goal, advance, relabel and
    next_goal composed as AgentBatch.plan uses them: robots held or not, in transit (slot -1),
    senders holding near a dead robot or waiting, the virtual leader, messages sent before
    one or two changes started (their slots moved through random slot maps), at times
    before, during, between and after helix-12's changes."""
    base = ShapeSchedule.from_scenario(load_scenario("helix-12"))
    rng = np.random.default_rng(seed)
    s, n = base.slot_maps.shape
    maps = np.stack([np.arange(n)] + [rng.permutation(n) for _ in range(s - 1)])
    sched = dataclasses.replace(base, kind=kind, slot_maps=maps)
    b, k = 30, 13
    latest = PlanBroadcast.empty((b, k), 10)
    latest.slot[...] = rng.integers(-1, n, size=(b, k))
    latest.trade_give[...] = rng.integers(-1, n, size=(b, k))
    latest.trade_take[...] = rng.integers(-1, n, size=(b, k))
    latest.shape_point[...] = rng.normal(size=(b, k, 4))
    latest.hold[...] = rng.choice([0, 0, 1, 3, MAX_HOLD_HOPS + 1], size=(b, k))
    latest.role[:, 0] = ROLE_VIRTUAL
    moved = 0
    for t in (0.5, 2.0, 5.3, 9.0, 11.0, 14.2, 20.0):
        latest.t0[...] = t - rng.choice([0.0, 0.03, 2.5, 9.0], size=(b, k))
        args = (
            t, rng.integers(0, s, size=b), rng.normal(size=(b, 4)),
            t - rng.uniform(0.0, 0.1, size=b), rng.integers(-1, n, size=b),
            rng.random(b) < 0.3, rng.random(b) < 0.3,
        )  # fmt: skip
        got = sched.shape_points(*args, latest, MAX_HOLD_HOPS)
        want = _shape_points_reference(sched, *args, latest)
        for name, value in want.items():
            np.testing.assert_allclose(getattr(got, name), value, rtol=0, atol=0, err_msg=name)
        moved += int(np.sum(want["slot_j"] != latest.slot))
    assert moved > 0  # some slots heard went through a slot map


def _trade_step_reference(
    state: TradeState,
    my_id: np.ndarray,
    t: float,
    view: TradeView,
    *,
    may_propose: np.ndarray,
    score: np.ndarray,
    propose_timeout: float | np.ndarray = 0.25,
) -> TradeState:
    """The handshake's rules (zform.assignment.trade_step's docstring) as (B, K) masks."""
    me = np.asarray(my_id, dtype=np.int64)
    b_count = state.slot.shape[0]
    k_count = view.slot.shape[1]
    rows = np.arange(b_count)
    ks = np.arange(k_count)[None, :]
    not_self = ks != me[:, None]
    valid = np.asarray(view.valid, dtype=bool) & not_self
    alive = np.asarray(view.alive, dtype=bool) & not_self
    phase, slot, epoch = state.phase, state.slot, state.epoch

    # --- IDLE -----------------------------------------------------------------------
    idle = (phase == IDLE) & (slot >= 0)
    accept_c = (
        valid
        & (view.phase == PROPOSING)
        & (view.partner == me[:, None])
        & (view.take == slot[:, None])
        & (view.give == view.slot)
        & (view.give >= 0)
    )
    k_accept = np.argmax(accept_c, axis=1)  # first True = lowest id
    do_accept = idle & accept_c.any(axis=1)

    propose_c = (
        valid
        & alive
        & (ks > me[:, None])
        & np.asarray(view.want, dtype=bool)
        & (view.phase == IDLE)
        & (view.slot >= 0)
        & np.asarray(may_propose, dtype=bool)[:, None]
    )
    score_m = np.where(propose_c, np.asarray(score, dtype=np.float64), np.inf)
    k_propose = np.argmin(score_m, axis=1)
    do_propose = idle & ~do_accept & propose_c.any(axis=1)
    if not (do_accept.any() or do_propose.any()) and bool(np.all(phase == IDLE)):
        # Nobody inside a handshake and nobody starting one: every rule below is a no-op
        # (the common case outside transitions, at every replan of every robot).
        return state

    # Partner's fields, gathered per row (index clipped; masked by has_p).
    has_p = state.partner >= 0
    p = np.minimum(np.maximum(state.partner, 0), k_count - 1)
    p_valid = valid[rows, p] & has_p
    p_alive = alive[rows, p] & has_p
    p_phase = view.phase[rows, p]
    p_slot = view.slot[rows, p]
    p_epoch = view.epoch[rows, p]
    p_points_me = view.partner[rows, p] == me

    # --- PROPOSING ------------------------------------------------------------------
    proposing = phase == PROPOSING
    seen_accept = p_valid & (p_phase == ACCEPTING) & p_points_me & (p_epoch == epoch)
    do_commit = proposing & seen_accept
    timeout = np.asarray(propose_timeout, dtype=np.float64)
    do_abort = proposing & ~seen_accept & (((t - state.since) > timeout) | ~p_alive)

    # --- COMMITTED ------------------------------------------------------------------
    committed = phase == COMMITTED
    still_accepting = (p_phase == ACCEPTING) & (p_epoch == epoch) & p_points_me
    do_release = committed & ((p_valid & ((p_slot == state.give) | ~still_accepting)) | ~p_alive)

    # --- ACCEPTING ------------------------------------------------------------------
    accepting = phase == ACCEPTING
    p_committed = ((p_phase == COMMITTED) & (p_epoch == epoch) & p_points_me) | (
        p_slot == state.take
    )
    p_proposing = (p_phase == PROPOSING) & (p_epoch == epoch) & p_points_me
    do_take = accepting & p_committed & (p_valid | ~p_alive)
    do_reclaim = accepting & ~do_take & ((p_valid & ~p_proposing) | ~p_alive)

    # --- assemble -------------------------------------------------------------------
    acc_epoch = view.epoch[rows, k_accept]
    acc_give = view.give[rows, k_accept]
    prop_take = view.slot[rows, k_propose]
    new_proposals = state.proposals + do_propose

    to_idle = do_abort | do_release | do_take | do_reclaim
    changed = do_accept | do_propose | do_commit | to_idle

    new_slot = slot.copy()
    new_slot = np.where(do_accept, -1, new_slot)
    new_slot = np.where(do_commit, state.take, new_slot)
    new_slot = np.where(do_take, state.give, new_slot)
    new_slot = np.where(do_reclaim, state.take, new_slot)

    new_phase = np.where(do_accept, ACCEPTING, phase)
    new_phase = np.where(do_propose, PROPOSING, new_phase)
    new_phase = np.where(do_commit, COMMITTED, new_phase)
    new_phase = np.where(to_idle, IDLE, new_phase)

    new_partner = np.where(do_accept, k_accept, state.partner)
    new_partner = np.where(do_propose, k_propose, new_partner)
    new_partner = np.where(to_idle, -1, new_partner)

    new_epoch = np.where(do_accept, acc_epoch, epoch)
    new_epoch = np.where(do_propose, new_proposals, new_epoch)

    new_give = np.where(do_accept, acc_give, state.give)
    new_give = np.where(do_propose, slot, new_give)
    new_take = np.where(do_accept, slot, state.take)
    new_take = np.where(do_propose, prop_take, new_take)

    return TradeState(
        slot=new_slot.astype(np.int64),
        phase=new_phase.astype(np.int64),
        partner=new_partner.astype(np.int64),
        epoch=new_epoch.astype(np.int64),
        give=new_give.astype(np.int64),
        take=new_take.astype(np.int64),
        since=np.where(changed, float(t), state.since),
        trades=(state.trades + do_commit + do_take).astype(np.int64),
        proposals=new_proposals.astype(np.int64),
    )


def _random_trade_case(seed: int, b: int = 200, k: int = 7) -> tuple[TradeState, TradeView, dict]:
    """States in every phase, views of partners in every phase pointing at the robot or not,
    epochs and slots that match or not, NaN and tied scores."""
    rng = np.random.default_rng(seed)
    ids = rng.integers(0, k, size=b)
    pick = lambda lo, hi, shape: rng.integers(lo, hi, size=shape)  # noqa: E731
    state = TradeState(
        slot=pick(-1, 4, b), phase=pick(0, 4, b), partner=pick(-1, k, b), epoch=pick(0, 3, b),
        give=pick(-1, 4, b), take=pick(-1, 4, b), since=rng.uniform(0.0, 1.0, b),
        trades=pick(0, 5, b), proposals=pick(0, 3, b),
    )  # fmt: skip
    view = TradeView(
        valid=rng.random((b, k)) < 0.8, alive=rng.random((b, k)) < 0.8,
        slot=pick(-1, 4, (b, k)), phase=pick(0, 4, (b, k)),
        partner=np.where(rng.random((b, k)) < 0.6, ids[:, None], pick(-1, k, (b, k))),
        epoch=pick(0, 3, (b, k)), give=pick(-1, 4, (b, k)), take=pick(-1, 4, (b, k)),
        want=rng.random((b, k)) < 0.6,
    )  # fmt: skip
    score = rng.choice([-2.0, -1.0, -1.0, 0.5, np.inf, np.nan], size=(b, k))
    kwargs = {
        "may_propose": rng.random(b) < 0.7,
        "score": score,
        "propose_timeout": rng.uniform(0.0, 1.0, b),
    }
    return state, view, {"my_id": ids, "t": 1.0, **kwargs}


@pytest.mark.parametrize("seed", range(5))
def test_the_handshake_kernel_follows_the_rules(seed: int) -> None:
    """The compiled handshake (zform.assignment.trade_step) against the numpy form of its
    rules, on random states and views of every kind: every field of every robot."""
    state, view, kwargs = _random_trade_case(seed)
    my_id, t = kwargs.pop("my_id"), kwargs.pop("t")
    got = trade_step(state, my_id, t, view, **kwargs)
    want = _trade_step_reference(state, my_id, t, view, **kwargs)
    for name in TradeState.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    moved = got.phase != state.phase
    assert moved.sum() > 20  # the case exercises the rules, not only the no-op
    for phase in (IDLE, PROPOSING, ACCEPTING, COMMITTED):
        assert (moved & (state.phase == phase)).any() or phase == IDLE


@pytest.mark.parametrize("seed", range(4))
def test_a_replans_trade_step_is_eq_9_and_the_handshake(seed: int) -> None:
    """The compiled trade step of a replan (zform.kernels.trade.exchange) against eq. (9),
    the rule of who may propose, the view of the senders and the handshake's rules, each as
    numpy: the new state of every robot and whether it waits."""
    state, view, kwargs = _random_trade_case(seed, b=120, k=6)
    rng = np.random.default_rng(100 + seed)
    b, k = view.slot.shape
    me = kwargs["my_id"]
    q, goal = rng.normal(size=(b, 4)), rng.normal(size=(b, 4))
    on_goal = rng.random(b) < 0.3
    goal[on_goal] = q[on_goal]  # no transition: these propose nothing
    q_j, goal_j = rng.normal(size=(b, k, 4)), rng.normal(size=(b, k, 4))
    role = rng.choice([ROLE_FOLLOWER, ROLE_LEADER, ROLE_VIRTUAL], size=b, p=[0.6, 0.3, 0.1])
    nb_role = rng.choice([ROLE_FOLLOWER, ROLE_LEADER, ROLE_VIRTUAL], size=(b, k))
    nb_slot = rng.integers(-1, 4, size=(b, k))
    alive_self, hazard = rng.random(b) < 0.9, rng.random(b) < 0.2
    link_age = rng.choice([0.0, 0.02, 0.2], size=b)
    in_range = rng.random((b, k)) < 0.8
    params = np.zeros(layout.EXCHANGE_PARAMS)
    params[layout.EXCHANGE_TIMEOUT] = 0.25
    params[layout.EXCHANGE_PERIOD] = 0.025
    params[layout.EXCHANGE_OFF_GOAL] = 0.05
    params[layout.EXCHANGE_HOLD_AGE] = 2.0
    for in_transition in (False, True):
        packed = pack_trade_state(state)
        out, since = np.empty_like(packed), np.empty(b)
        waiting = np.empty(b, dtype=bool)
        kernels.kernels().trade_exchange(
            1.0, me, role, state.slot, alive_self, hazard, link_age, in_transition, q, goal,
            q_j, goal_j, view.valid, in_range, view.alive, nb_role, nb_slot, view.slot,
            view.phase, view.partner, view.epoch, view.give, view.take, params, packed,
            state.since, out, since, waiting,
        )  # fmt: skip
        got = unpack_trade_state(out, since)

        score = np.einsum(
            "bka,bka->bk", q_j[..., :3] - q[:, None, :3], goal_j[..., :3] - goal[:, None, :3]
        )
        want = (
            (score < 0.0) & in_range & (nb_role != ROLE_VIRTUAL)
            & (role != ROLE_VIRTUAL)[:, None] & (state.slot >= 0)[:, None] & (nb_slot >= 0)
        )  # fmt: skip
        moving = in_transition | (np.linalg.norm(goal[:, :3] - q[:, :3], axis=1) > 0.05)
        tv = dataclasses.replace(
            view, valid=view.valid & (nb_role != ROLE_VIRTUAL),
            slot=np.where(view.alive, view.slot, -1), want=want,
        )  # fmt: skip
        expected = _trade_step_reference(
            state, me, 1.0, tv, may_propose=moving & alive_self & ~hazard, score=score,
            propose_timeout=np.maximum(0.25, 2.0 * link_age + 0.05),
        )  # fmt: skip
        for name in TradeState.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), name)
        pending = want.any(axis=1) | np.isin(expected.phase, (PROPOSING, ACCEPTING))
        np.testing.assert_array_equal(waiting, moving & (link_age > 0.05) & pending)
        assert waiting.any() and (got.phase != state.phase).sum() > 10


def _gate_reference(
    t: float, me: np.ndarray, position: np.ndarray, waiting: np.ndarray, valid: np.ndarray,
    alive: np.ndarray, latest: PlanBroadcast, flying_dead: np.ndarray,
    dead_position: np.ndarray, params: np.ndarray, lateness: np.ndarray, link_age: np.ndarray,
    role: np.ndarray, policy: str,
) -> dict[str, np.ndarray]:  # fmt: skip
    """The gating and weights of a replan from zform.confidence and numpy masks."""
    ids = np.arange(valid.shape[1])
    radius, h = params[layout.GATE_HAZARD_RADIUS], params[layout.GATE_RANGE]
    period = params[layout.GATE_PERIOD]
    gap = np.linalg.norm(latest.position - position[:, None, :], axis=-1)
    near = (gap < radius) & (ids[None, :] != me[:, None])
    fresh = valid & alive & (latest.role != ROLE_VIRTUAL)
    holding = near & fresh & (latest.hold > 0)
    relayed = np.where(holding, latest.hold + 1, MAX_HOLD_HOPS + 1).min(axis=1)
    level = np.where(relayed <= MAX_HOLD_HOPS, relayed, 0)
    at = np.where(np.isfinite(dead_position), dead_position, latest.position)
    dead_near = flying_dead & (np.linalg.norm(at - position[:, None, :], axis=-1) < radius)
    level = np.where(np.any(dead_near, axis=1), 1, level)
    hold_level = np.where(level > 0, level, np.where(waiting, MAX_HOLD_HOPS + 1, 0))
    usable = valid & alive & ((t - latest.t0) <= params[layout.GATE_STALE])
    usable &= ids[None, :] != me[:, None]
    leader_id = np.zeros_like(me)
    if params[layout.GATE_ROBOT_LEADER]:
        live = alive & (latest.seq >= 0) & (ids[None, :] >= 1)
        live |= ids[None, :] == me[:, None]
        leader_id = np.argmax(live, axis=1)
        role = np.where(leader_id == me, ROLE_LEADER, ROLE_FOLLOWER)
    virtual = latest.role == ROLE_VIRTUAL
    in_range = usable & ~virtual & (gap <= h)
    mask = in_range | (usable & virtual)
    c = confidence_weights(mask, np.where(virtual, 0.0, gap), policy=policy, h=h)
    lead = mask & (virtual | (latest.role == ROLE_LEADER))
    late = (t - latest.t0) / period - 1.0 - params[layout.GATE_LATE_TOLERANCE]
    now_late = np.ceil(np.max(np.where(in_range & ~lead, late, 0.0), axis=1, initial=0.0))
    release = params[layout.GATE_RELEASE]
    lateness = np.maximum(now_late, lateness - release)
    age_now = np.max(np.where(in_range, t - latest.t0, 0.0), axis=1, initial=0.0)
    floor = leader_floor_for_age(np.ceil(lateness), params[layout.GATE_LEADER_FLOOR])
    return {
        "hold_level": hold_level, "distance": gap, "usable": usable, "in_range": in_range,
        "mask": mask, "weights": with_leader_floor(c, lead, floor), "role": role,
        "leader_id": leader_id, "lateness": lateness,
        "link_age": np.maximum(age_now, link_age - release * period),
        "neighbour_count": in_range.sum(axis=1),
        "orphan": ~np.any(mask, axis=1) & (role != ROLE_LEADER),
    }  # fmt: skip


@pytest.mark.parametrize("k", [6, 13, 300])
@pytest.mark.parametrize("policy", ["uniform", "distance"])
@pytest.mark.parametrize("leader", ["virtual", "robot"])
def test_the_gate_is_the_confidence_rules(k: int, policy: str, leader: str) -> None:
    """The compiled gating and weights of a replan (zform.kernels.confidence.gate) against
    zform.confidence's weights and leader floor and the replan's numpy masks, bit for bit:
    senders near and far, stale, dead, holding, dead in the air (with and without a
    position from the world), late by up to 30 periods, rows of 6 to 300 senders (numpy sums
    rows of more than 8 and 128 in other orders)."""
    rng = np.random.default_rng(k)
    b, t = 120, 10.0
    me = rng.integers(1, k, size=b)
    position = rng.uniform(-2.0, 2.0, size=(b, 3))
    latest = PlanBroadcast.empty((b, k), 10)
    latest.position[...] = rng.uniform(-3.0, 3.0, size=(b, k, 3))
    latest.t0[...] = t - rng.choice([0.0, 0.025, 0.05, 0.1, 0.3, 0.8], size=(b, k))
    latest.role[...] = rng.choice([ROLE_FOLLOWER, ROLE_LEADER], size=(b, k), p=[0.9, 0.1])
    latest.role[:, 0] = ROLE_VIRTUAL if leader == "virtual" else ROLE_FOLLOWER
    latest.hold[...] = rng.choice([0, 0, 0, 1, 2, MAX_HOLD_HOPS, MAX_HOLD_HOPS + 1], size=(b, k))
    latest.seq[...] = rng.choice([-1, 3], size=(b, k), p=[0.2, 0.8])
    valid, alive = rng.random((b, k)) < 0.85, rng.random((b, k)) < 0.9
    flying_dead = rng.random((b, k)) < 0.1
    dead_position = np.where(
        rng.random((b, k, 1)) < 0.5, rng.uniform(-3.0, 3.0, size=(b, k, 3)), np.nan
    )
    waiting = rng.random(b) < 0.3
    lateness = rng.choice([0.0, 1.0, 4.0, 30.0], size=b)
    link_age = rng.uniform(0.0, 0.3, size=b)
    role = np.full(b, ROLE_FOLLOWER)
    params = np.zeros(layout.GATE_PARAMS)
    params[layout.GATE_HAZARD_RADIUS] = 1.4
    params[layout.GATE_STALE] = 0.5
    params[layout.GATE_RANGE] = 2.5
    params[layout.GATE_PERIOD] = 0.025
    params[layout.GATE_LATE_TOLERANCE] = 0.2
    params[layout.GATE_RELEASE] = 0.05
    params[layout.GATE_LEADER_FLOOR] = 0.5
    params[layout.GATE_DISTANCE_POLICY] = policy == "distance"
    params[layout.GATE_ROBOT_LEADER] = leader == "robot"
    params[layout.GATE_MAX_HOLD_HOPS] = MAX_HOLD_HOPS
    params[layout.GATE_HOLD_WAITING] = MAX_HOLD_HOPS + 1
    params[layout.GATE_DISTANCE_FLOOR] = DISTANCE_WEIGHT_FLOOR
    got = {
        "hold_level": np.empty(b, dtype=np.int64), "distance": np.empty((b, k)),
        "usable": np.empty((b, k), dtype=bool), "in_range": np.empty((b, k), dtype=bool),
        "mask": np.empty((b, k), dtype=bool), "weights": np.empty((b, k)),
        "role": role.copy(), "leader_id": np.zeros(b, dtype=np.int64),
        "lateness": lateness.copy(), "link_age": link_age.copy(),
        "neighbour_count": np.empty(b, dtype=np.int64), "orphan": np.empty(b, dtype=bool),
    }  # fmt: skip
    status = kernels.kernels().confidence_gate(
        t, me, position, waiting, valid, alive, latest.position, latest.t0, latest.role,
        latest.hold, latest.seq, flying_dead, dead_position,
        np.asarray(FOLLOWER_WEIGHT_BOUND), params, got["hold_level"], got["role"],
        got["leader_id"], got["lateness"], got["link_age"], got["distance"], got["usable"],
        got["in_range"], got["mask"], got["weights"], got["neighbour_count"], got["orphan"],
    )  # fmt: skip
    assert status == 0
    want = _gate_reference(
        t, me, position, waiting, valid, alive, latest, flying_dead, dead_position, params,
        lateness, link_age, role, policy,
    )  # fmt: skip
    for name, value in want.items():
        if name == "leader_id" and leader == "virtual":
            continue  # not the kernel's to write
        np.testing.assert_array_equal(got[name], value, err_msg=name)
    assert got["mask"].sum(axis=1).max() >= 3  # weights that a sum's order could change
    assert (got["hold_level"] == 1).any() and (got["hold_level"] > 1).any()
    floor_raised = (want["weights"] != confidence_weights(
        want["mask"], np.where(latest.role == ROLE_VIRTUAL, 0.0, want["distance"]),
        policy=policy, h=2.5,
    )).any()  # fmt: skip
    assert floor_raised


@pytest.mark.parametrize("shape_terms", [True, False])
def test_the_target_is_the_weighed_shifted_plans_and_the_shape_terms(shape_terms: bool) -> None:
    """The compiled target of a replan (zform.kernels.target) against zform.polynomials.shift
    and numpy's sums: plans of 0 to 1 s old, senders not weighed (their plans never read),
    late rows taken as given, the shape terms added or left to the caller."""
    rng = np.random.default_rng(11)
    b, k, p = 30, 7, 11
    c = rng.random((b, k))
    weighed = rng.random((b, k)) < 0.7
    c = np.where(weighed, c, 0.0)
    c /= np.maximum(c.sum(axis=1, keepdims=True), 1e-300)
    coefficients = rng.normal(size=(b, k, 4, p)) / np.arange(1, p + 1) ** 2
    coefficients[~weighed] = np.nan  # a sender not weighed is never read
    age = rng.uniform(0.0, 1.0, size=(b, k))
    late = weighed & (rng.random((b, k)) < 0.2)
    continued = rng.normal(size=(b, k, 4, p))
    q, goal, goal_next = (rng.normal(size=(b, 4)) for _ in range(3))
    q_j, goal_j, goal_next_j = (rng.normal(size=(b, k, 4)) for _ in range(3))
    beta1, beta2 = rng.normal(size=p), rng.normal(size=p)
    tau, dq, dg, dn = np.empty((b, 4, p)), np.empty((b, 4)), np.empty((b, 4)), np.empty((b, 4))
    binom, exponent = shift_tables(p)
    kernels.kernels().target(
        c, coefficients, age, weighed, late, continued, binom, exponent, q, goal, goal_next,
        q_j, goal_j, goal_next_j, beta1, beta2, shape_terms, tau, dq, dg, dn,
    )  # fmt: skip
    rows = np.where(weighed[..., None, None], np.nan_to_num(coefficients), 0.0)
    rows = np.where(late[..., None, None], continued, shift(rows, age[..., None]))
    want = np.einsum("bk,bkap->bap", c, rows)
    want_dq = q - np.einsum("bk,bka->ba", c, q_j)
    want_dg = (goal - q) - np.einsum("bk,bka->ba", c, goal_j - q_j)
    want_dn = (goal_next - goal) - np.einsum("bk,bka->ba", c, goal_next_j - goal_j)
    if shape_terms:
        want[..., 0] += want_dq
        want += want_dg[..., None] * beta1 + want_dn[..., None] * beta2
    np.testing.assert_allclose(tau, want, rtol=0.0, atol=1e-12)
    for got, expected in ((dq, want_dq), (dg, want_dg), (dn, want_dn)):
        np.testing.assert_allclose(got, expected, rtol=0.0, atol=1e-12)


@pytest.mark.parametrize("kind", list(Progress))
def test_the_projected_profiles_are_the_solvers_projection(kind: Progress) -> None:
    """The interpolation profiles sampled and projected in one kernel
    (ShapeSchedule.horizon_profiles at one time) against FollowerSolver.project of the
    sampled ones, every 25 ms through square-to-line's two changes: equal to the rounding of
    the largest product of the second stage (its entries reach 1.6e9: the directions the
    cost barely sees, planner.py), where the two sum in different orders."""
    sched = dataclasses.replace(
        ShapeSchedule.from_scenario(load_scenario("square-to-line")), kind=kind
    )
    solver = follower_solver()
    stage2 = float(np.abs(solver.projection_stages[1]).max())
    moving = 0
    for t in np.arange(0.0, 12.0, 0.025):
        got = sched.horizon_profiles(float(t), solver)
        samples = sched._profile_samples(np.asarray(t), solver)
        for value, sampled in zip(got, samples, strict=True):
            scale = float(np.abs(solver._legendre_image(sampled)).max()) * stage2
            np.testing.assert_allclose(value, solver.project(sampled), rtol=0.0, atol=1e-15 * scale)
        moving += int(np.abs(got[0]).max() > 0.0)
    assert 200 < moving < 480  # settled stretches (zeros) and changes under way
