"""``zform bench``: measured numbers, each against a baseline taken in the same run.

The machines are noisy, so every figure is reported next to a reference measured seconds
apart in the same process: the closed-form replan against the paper's naive float64 Schur
formula, piqp against the closed form, the physics step against a single-vehicle step, the
Monte Carlo against one trial. Results are printed as a table, optionally written as JSON
(``--json PATH``) and as the benchmark's section of a markdown file (``--markdown PATH``,
``BENCHMARKS.md`` for the published figures: one section per benchmark, replaced on re-run).
"""

from __future__ import annotations

import importlib
import math
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np


def _timeit(fn: Callable[[], object], *, repeat: int, number: int) -> list[float]:
    """Per-call times (s) of ``repeat`` batches of ``number`` calls each."""
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        out.append((time.perf_counter() - t0) / number)
    return out


def bench_planner() -> dict[str, Any]:
    """Replan time per robot (4 axes): closed form vs naive Schur, piqp with active bounds."""
    from zform.errors import InfeasiblePlan
    from zform.planner import BoundedQP, PlanBounds, follower_solver, solve_constrained
    from zform.polynomials import continuity_matrix, hessian

    solver = follower_solver()
    rng = np.random.default_rng(1)
    p = solver.order + 1
    tau = rng.normal(size=(4, p)) * (0.5 ** np.arange(p))
    d = rng.normal(size=(4, solver.continuity))
    closed = _timeit(lambda: solver.solve(tau, d), repeat=200, number=200)
    # Baseline: the paper's closed form evaluated naively in float64 each call.
    H = hessian(solver.order, solver.horizon, solver.kappa)
    E = continuity_matrix(solver.order, solver.continuity)

    def naive() -> object:
        Hi = np.linalg.inv(H)
        Z = Hi @ E.T @ np.linalg.inv(E @ Hi @ E.T)
        return tau @ (np.eye(p) - Z @ E).T + d @ Z.T

    naive_t = _timeit(naive, repeat=50, number=50)
    batch = 4000
    tau_b = np.broadcast_to(tau, (batch, 4, p)).copy()
    d_b = np.broadcast_to(d, (batch, 4, solver.continuity)).copy()
    batched = _timeit(lambda: solver.solve(tau_b, d_b), repeat=20, number=5)
    # piqp with active bounds: a target far outside a small box.
    bounds = PlanBounds(
        position_min=np.array([-1.0, -1.0, 0.5]),
        position_max=np.array([1.0, 1.0, 2.5]),
        velocity_max=np.array([1.0, 1.0, 1.0]),
        acceleration_max=np.array([3.0, 3.0, 3.0]),
    )
    tau_c = np.zeros((4, p))
    tau_c[:3, 0] = [3.0, 0.0, 1.5]
    tau_c[0, 1] = 2.0
    d_c = np.zeros((4, solver.continuity))
    d_c[:3, 0] = [0.0, 0.0, 1.5]
    try:
        constrained = _timeit(
            lambda: solve_constrained(tau_c, d_c, bounds, solver), repeat=30, number=5
        )
        # The same replan with the robot's QP kept from one call to the next (BoundedQP).
        qp = BoundedQP()
        reused = _timeit(
            lambda: solve_constrained(tau_c, d_c, bounds, solver, qp), repeat=30, number=5
        )
        unconstrained_ok = True
    except InfeasiblePlan:
        constrained, reused, unconstrained_ok = [float("nan")], [float("nan")], False
    accuracy = _planner_accuracy(solver)
    med = statistics.median
    return {
        **accuracy,
        "closed_form_median_us": med(closed) * 1e6,
        "closed_form_p99_us": float(np.percentile(closed, 99)) * 1e6,
        "naive_schur_median_us": med(naive_t) * 1e6,
        "batched_per_robot_us": med(batched) / batch * 1e6,
        "piqp_active_bounds_median_us": med(constrained) * 1e6,
        "piqp_active_bounds_reused_median_us": med(reused) * 1e6,
        "piqp_feasible": unconstrained_ok,
        "budget_us": 25000.0,
        "headroom_x": 25000.0 / (med(closed) * 1e6),
    }


ACCURACY_CASES = 40
"""Random realistic targets on which ``zform bench planner`` measures the plans' error."""


def _realistic_target(rng: np.random.Generator, order: int) -> tuple[np.ndarray, np.ndarray]:
    """One axis: a smooth target (positions 1-10 m, speeds 1-3 m/s) and a nearby state d."""
    ts = np.linspace(0.0, 1.0, 60)
    x0, v = rng.uniform(1.0, 10.0), rng.uniform(1.0, 3.0) * rng.choice([-1, 1])
    amp, w = rng.uniform(0.1, 1.0), rng.uniform(0.5, 3.0)
    f = x0 + v * ts + amp * np.sin(w * ts + rng.uniform(0, 6))
    tau = np.polynomial.polynomial.polyfit(ts, f, order)
    d = np.array([x0 + rng.normal(0, 0.3), v + rng.normal(0, 0.5), rng.normal(0, 1.0)])
    return tau, d


def _exact_plan(
    tau: np.ndarray, d: np.ndarray, horizon: float, kappa: tuple[float, ...]
) -> list[Fraction]:
    """The follower QP of eq. (6) for one axis, solved in exact rational arithmetic.

    Written out here, independently of ``zform.planner``: with the weighted error operator
    L = sum_k kappa_k D^k (the weights inside one square, docs/model.md §2),
    H_ij = int_0^T L(t^i) L(t^j) dt in closed form, E the derivatives 0..l-1 at t = 0, and
    the KKT system [[H, E^T], [E, 0]] [a; l] = [H tau; d] by Gauss-Jordan elimination over
    Fractions.
    """
    n, l = len(tau), len(d)
    T = Fraction(horizon)
    kap = [Fraction(k) for k in kappa]

    def weighted(j: int) -> dict[int, Fraction]:
        """L(t^j) as {power: coefficient}."""
        out: dict[int, Fraction] = {}
        for k, kk in enumerate(kap):
            if j >= k:
                out[j - k] = out.get(j - k, Fraction(0)) + kk * math.perm(j, k)
        return out

    terms = [weighted(j) for j in range(n)]
    H = [
        [
            sum(
                (
                    ci * cj * T ** (pi + pj + 1) / (pi + pj + 1)
                    for pi, ci in terms[i].items()
                    for pj, cj in terms[j].items()
                ),
                Fraction(0),
            )
            for j in range(n)
        ]
        for i in range(n)
    ]
    size = n + l
    A = [[Fraction(0)] * (size + 1) for _ in range(size)]
    ft = [Fraction(float(v)) for v in tau]
    for i in range(n):
        for j in range(n):
            A[i][j] = H[i][j]
        A[i][size] = sum((H[i][j] * ft[j] for j in range(n)), Fraction(0))
    for r in range(l):  # row r of E: the r-th derivative at 0 is r! a_r
        A[n + r][r] = Fraction(math.factorial(r))
        A[r][n + r] = Fraction(math.factorial(r))
        A[n + r][size] = Fraction(float(d[r]))
    for c in range(size):
        pivot = next(r for r in range(c, size) if A[r][c] != 0)
        A[c], A[pivot] = A[pivot], A[c]
        inv = 1 / A[c][c]
        A[c] = [v * inv for v in A[c]]
        for r in range(size):
            if r != c and A[r][c] != 0:
                f = A[r][c]
                A[r] = [a - f * b for a, b in zip(A[r], A[c], strict=True)]
    return [A[i][size] for i in range(n)]


def _plan_error(alpha: np.ndarray, exact: list[Fraction], horizon: float) -> float:
    """Largest |plan - exact plan| over 101 points of the horizon, m (exact evaluation)."""
    a = [Fraction(float(v)) for v in alpha]
    worst = Fraction(0)
    for s in range(101):
        t = Fraction(horizon) * s / 100
        terms = ((ai - ei) * t**i for i, (ai, ei) in enumerate(zip(a, exact, strict=True)))
        worst = max(worst, abs(sum(terms, Fraction(0))))
    return float(worst)


def _planner_accuracy(solver: Any) -> dict[str, float]:
    """Error of the shipped closed form and of the naive float64 one against an exact
    solution, over :data:`ACCURACY_CASES` random realistic targets (docs/model.md §4)."""
    from zform.polynomials import continuity_matrix, hessian

    rng = np.random.default_rng(7)
    H = hessian(solver.order, solver.horizon, solver.kappa)
    E = continuity_matrix(solver.order, solver.continuity)
    Hi = np.linalg.inv(H)
    Z = Hi @ E.T @ np.linalg.inv(E @ Hi @ E.T)
    naive_op = np.eye(solver.order + 1) - Z @ E
    shipped, naive = [], []
    for _ in range(ACCURACY_CASES):
        tau, d = _realistic_target(rng, solver.order)
        d = d[: solver.continuity]
        exact = _exact_plan(tau, d, solver.horizon, solver.kappa)
        shipped.append(_plan_error(solver.solve(tau, d), exact, solver.horizon))
        naive.append(_plan_error(naive_op @ tau + Z @ d, exact, solver.horizon))
    return {
        "closed_form_error_max_m": max(shipped),
        "naive_error_median_m": statistics.median(naive),
        "naive_error_max_m": max(naive),
    }


def bench_physics() -> dict[str, Any]:
    """Physics step time vs N (attitude firmware, motors, rigid body), per step and vehicle:
    the numpy step (one call per tick) against the compiled kernel the world and the simulator
    use (the ticks of one 150 Hz mocap frame, 7, in one call), in the same run."""
    from zform.vehicle import compiled
    from zform.vehicle.params_file import load_vehicle
    from zform.vehicle.quadrotor import (
        AttitudeCommand,
        VehicleState,
        hover_command,
        hover_state,
        step_numpy,
    )

    params = load_vehicle()
    compiled.warm_up(params, 1e-3)
    ticks = 7
    rows = []
    for n in (1, 4, 16, 64, 256, 1024, 4096):
        pos = np.zeros((n, 3))
        pos[:, 2] = 1.0
        state = hover_state(pos, params)
        cmd = hover_command(state, params)
        number = max(20, 2000 // max(1, n // 16))

        def one_step(s: VehicleState = state, c: AttitudeCommand = cmd) -> object:
            return step_numpy(s, c, params, 1e-3)

        def one_frame(s: VehicleState = state, c: AttitudeCommand = cmd) -> object:
            return compiled.step_held(s, c, params, 1e-3, ticks)

        t = statistics.median(_timeit(one_step, repeat=5, number=number))
        row: dict[str, Any] = {
            "vehicles": n,
            "step_us": t * 1e6,
            "per_vehicle_us": t * 1e6 / n,
            "realtime_factor_at_1kHz": 1e-3 / t,
        }
        if compiled.AVAILABLE:
            frame = statistics.median(_timeit(one_frame, repeat=5, number=max(5, number // 4)))
            row["compiled_step_us"] = frame / ticks * 1e6
            row["compiled_speedup"] = t / (frame / ticks)
        rows.append(row)
    return {"rows": rows, "compiled_kernel": compiled.AVAILABLE}


def bench_study2() -> dict[str, Any]:
    """Study 2 (Sect. V-B) at the built-in speed v and at 2v, one trial each (seed 0)."""
    from zform.scenario_file import load_scenario
    from zform.sim.simulator import run_batch

    base = load_scenario("study2")
    rows = []
    for label, factor in (("v", 1.0), ("2v", 2.0)):
        (r,), _ = run_batch(base.with_overrides(speed_factor=factor), [0])
        x, y, z = r.rms_shape_error_axis_m
        rows.append(
            {
                "speed": label,
                "rms_shape_error_m": r.rms_shape_error_m,
                "rms_x_m": x,
                "rms_y_m": y,
                "rms_z_m": z,
                "min_separation_m": r.min_separation_m,
                "collisions": r.collisions,
                "converged": r.converged,
            }
        )
    return {"rows": rows}


def bench_sim(trials: int = 1000, workers: int = 2) -> dict[str, Any]:
    """Closed-loop real-time factor and Monte Carlo throughput for Study 1."""
    from zform.scenario_file import load_scenario
    from zform.sim.simulator import run_batch, run_trials
    from zform.team.outcome import summarise

    sc = load_scenario("square-to-line")
    t0 = time.perf_counter()
    run_batch(sc, [0])
    one = time.perf_counter() - t0
    results, _, wall = run_trials(sc, trials, 0, workers=workers, record=0)
    s = summarise(results, wall)
    return {
        "scenario": sc.name,
        "simulated_s_per_trial": sc.duration_s,
        "single_trial_wall_s": one,
        "single_trial_realtime_factor": sc.duration_s / one,
        "trials": trials,
        "workers": workers,
        "monte_carlo_wall_s": wall,
        "trials_per_s": trials / wall,
        "speedup_vs_sequential_single": one * trials / wall,
        "collisions": s.collisions,
        "near_misses": s.near_misses,
        "converged": s.converged,
    }


@dataclass(frozen=True)
class BenchOptions:
    """Options of ``zform bench`` that some benchmarks use."""

    trials: int = 1000
    runs: int = 20


def _lazy(module: str, function: str) -> Callable[[BenchOptions], dict[str, Any]]:
    """A runner importing ``module.function`` only when that benchmark runs (keeps the CLI fast
    and optional dependencies optional); the function receives the :class:`BenchOptions`."""

    def run(opts: BenchOptions) -> dict[str, Any]:
        fn = getattr(importlib.import_module(module), function)
        result: dict[str, Any] = fn(opts)
        return result

    return run


RUNNERS: dict[str, Callable[[BenchOptions], dict[str, Any]]] = {
    "planner": lambda o: bench_planner(),
    "physics": lambda o: bench_physics(),
    "sim": lambda o: bench_sim(trials=o.trials),
    "study1-settings": lambda o: bench_study1_settings(trials=o.trials),
    "study2": lambda o: bench_study2(),
    "runtime": _lazy("zform.tooling.runtime_bench", "bench_runtime_cli"),
    "failover": _lazy("zform.tooling.runtime_bench", "bench_failover_cli"),
    "scoped": _lazy("zform.tooling.runtime_bench", "bench_scoped"),
    "floor": _lazy("zform.tooling.runtime_bench", "bench_floor"),
    "agent": _lazy("zform.tooling.runtime_bench", "bench_agent"),
    "rotorpy": lambda o: bench_rotorpy(),
    "vehicles": _lazy("zform.tooling.vehicles_bench", "bench_vehicles"),
    "faults": _lazy("zform.tooling.faults", "bench_faults"),
    "faults-scenarios": _lazy("zform.tooling.faults", "bench_faults_scenarios"),
    "fuzz": _lazy("zform.tooling.fuzz", "bench_fuzz_cli"),
    "recording": _lazy("zform.tooling.recording_bench", "bench_recording"),
    "command": _lazy("zform.tooling.command_bench", "bench_command_cli"),
    "compose": _lazy("zform.tooling.compose_bench", "bench_compose"),
}
"""Every ``zform bench NAME``: one entry per benchmark (add yours here and to
zform.cli.main.Benchmark, the command's choices)."""


_FAULT_COLUMNS = (
    "Every cell with the separation layer (`layer` on) and without it (off, the baseline), "
    "in the same run, on the same seeds. Faults apply to every plan message (which carries "
    "the trade handshake). `converged_pct`: every scheduled shape reached (shape and "
    "centroid errors < 0.1 m) before the next change starts and held at the end "
    "(zform.team.progress); `rms_vs_nofault` and `to_shape_vs_nofault_s` compare with the "
    "same layer setting's no-fault cell (time to shape: the worst shape's median excess; inf "
    "when a shape was never reached); `below_0.6m` counts trials whose minimum separation "
    "fell below 0.6 m; `layer_plans_changed` counts replans whose plan the layer changed."
)

DESCRIPTIONS = {
    "command": "Operator commands (docs/runtime.md §10) to a flying team: world + 4 agents as "
    "processes on loopback, realtime then lockstep clock, no injected faults, "
    "hovering in a 1 m square; a separate session sends shape, goto and hold commands "
    "as `zform cmd` does and hears every plan. reply_ms: send to the host's reply "
    "(wall clock); first/last_plan_ms: send to the first plan of the first/last robot "
    "carrying the change (its `mission` field) as that session receives it; target: "
    "last_plan_ms within 2 plan periods (50 ms). sim_spread_ms: simulated time from "
    "the first robot's first plan carrying it to the last robot's (load-independent "
    "in lockstep). robots_holding and same_t_s: every robot, asked afterwards on "
    "`mission/*`, holds the change with the reply's t_s; t_s_after_last_plan_ms: t_s "
    "minus the team's clock (plan t0) of the last robot's first plan carrying it (>= "
    "0: every robot had it before it started).",
    "study2": "Study 2 (`zform sim study2`, and `--speed 2`): the built-in mission at its speed v "
    "(mean 0.5 m/s, 5 s shape changes) and at 2v, seed 0; RMS of the centroid-relative shape "
    "error over the whole mission, per axis (the Fig. 6 replicas come from `zform sim study2 "
    "--plots DIR`).",
    "fuzz": "Hostile input (`zform fuzz square-to-line --messages 100000`): world + 4 agents as "
    "processes, lockstep clock, while a separate Zenoh session publishes 100 000 malformed "
    "messages at their keys (random bytes, truncated or nested msgpack, wrong types, NaN/inf, "
    "wrong shapes, oversized arrays, unknown versions, sender ids that do not match the key, bad "
    "keys, commands for unknown robots, replays of captured messages). Per receiver: the fuzz "
    "messages it received (a plan reaches the world and 3 agents, a status every agent) and the "
    "drops its own counters report; `match` is reason-by-reason equality, and for the replays "
    "stream-by-stream equality too (replays_by_stream: which sequence filter counted them, by "
    "key topic).",
    "scoped": "Plan traffic per agent, flat (every plan to every agent) against neighbour-scoped "
    "(plans keyed by zone, agents subscribed to the zones within max(h, hazard radius) + 0.25 m): "
    "ring scenario, lockstep clock, one run per N and design. CPU is the agent's user + system "
    "time during the flight (imports excluded) per simulated second.",
    "agent": "One agent's CPU by part of its work (zform.tooling.agent_budget): the "
    "square-to-line team of real agent processes' code flown in one process without Zenoh, on "
    "one thread, for 10 s at the paper's rates (poses where each plan puts its robot, no "
    "physics); each part timed on its own, its callees taken out: calls per second per robot, "
    "us per call (median, p99), ms per second per robot. Baselines in the same run, one after "
    "the other: the messaging floor's agent process (zform.tooling.floor, N = 4, bytes only, "
    "mesh: Zenoh and the intakes with nothing computed) and a real agent in flight (`zform up`, "
    "N = 4, realtime, default scheduler), CPU per second; "
    "in_flight_minus_floor_minus_parts_ms_per_s is what neither explains (contention, the GIL, "
    "cache and the codecs' share of the floor's own work). *_loop_us: the codecs on a plan "
    "of that flight and on a pose, each alone in a hot loop (their floor; the rows time them in "
    "place); plan_msgpack_*_loop_us, the same-run baseline: msgpack's own unpack and pack of "
    "that plan to a dict and back, with no check and no array. Targets (the lean-agent "
    "issue): plan decode and encode <= 8 us, a replan p50 <= 100 us and p99 <= 150 us, the "
    "virtual-leader host's extra <= 50 us, an agent <= 80 ms/s in flight.",
    "floor": "The transport floor (zform.tooling.floor): a world and N agents as separate "
    "processes on loopback, peered as `zform up` peers them, exchanging the team's messages at "
    "the paper's rates (a pose per robot at 150 Hz, a command per robot at 50 Hz, a plan per "
    "robot at 40 Hz to every agent and the world) through the real processes' intakes, with "
    "nothing else running: no estimator, controller, planner or physics. Patterns: poses only; "
    "poses and commands; all three as bytes (real messages encoded once, never decoded), in a "
    "mesh (every process a peer of every other, as `zform up`) and in a star (the world a "
    "router, the agents its clients: `zform up --topology star`); all three encoded and "
    "decoded each time (codec), in a mesh. world_late_frames: frames the world published more "
    "than a frame late. CPU: user + system time of each process over "
    "its measured 8 s, per second; cpu_share: all of them over all cores. Baseline in the same "
    "run: the full team (`zform bench runtime`'s ring scenario, realtime clock, default "
    "scheduler, mesh, launcher included) at N = 4 and 8; above_floor is its share minus the "
    "mesh's bytes-only floor of the same N.",
    "planner": "Replan time per robot, 4 axes. Baseline in the same run: the paper's Schur "
    "formula evaluated naively in float64 each call. Accuracy (docs/model.md §4): the largest "
    "distance over the horizon between a plan and the exact rational solution of the same QP, "
    "for the shipped closed form and the naive one, over 40 random realistic targets (positions "
    "1-10 m, speeds 1-3 m/s). Bounded replans apart: piqp_active_bounds_median_us sets up a "
    "new piqp solver per bounded axis (as without a kept QP), "
    "piqp_active_bounds_reused_median_us keeps one and updates its bounds (planner.BoundedQP, "
    "as each robot does). Budget: the 25 ms planning period.",
    "physics": "One 1 kHz physics step (onboard attitude firmware, motors, rigid body) for N "
    "vehicles in one batch; the per-vehicle cost against N = 1 in the same run. Baseline in the "
    "same run: step_us is the numpy step, one call per tick; compiled_step_us is the compiled "
    "kernel (zform.vehicle.compiled, numba) that the world and the simulator run, per tick, "
    "timed over the 7 ticks of one mocap frame in one call.",
    "sim": "Study 1 closed loop with full dynamics: one trial alone (real-time factor) against "
    "the batched Monte Carlo in the same run.",
    "study1-settings": "Study 1, 1000 trials per setting (seeds 0-999): near misses (centre "
    "distance < d_r = 0.7 m or inside the downwash ellipsoid) and the minimum separation per "
    "trial; the kinematic bound of this geometry is Δ/√2 = 0.7071 m (1/√2 m), only 7 mm above d_r.",
    "runtime": "World + N agents as separate processes on loopback, realtime clock. Control "
    "deadline: a command leaves within one mocap period (6.67 ms) of its pose's arrival in the "
    "agent (the time a pose waits behind a replan or a preempted loop counts; a pose that came "
    "while the loop was still busy with the one before is stamped when taken and counted in the "
    "agents' poses_found_waiting, and world_rtt has its wait); the world publishes each frame "
    "on time. Latency: pose arrival to command sent, worst agent's percentile. Replans run on "
    "their own thread (zform.runtime.worker); a replan is late if it is out more than 25 ms "
    "after its pose, superseded if a newer one was asked for before it started (both count in "
    "plan_miss_rate). world_rtt: the whole loop timed by the world on its own clock, from "
    "handing a pose to Zenoh to the command answering it reaching the world's inbox "
    "(zform.runtime.roundtrip): both transport hops and every wait the agents' own stamps "
    "cannot see; a command is late (world_late_*) if that takes more than one mocap period. "
    "CPU: user + system time of the flight, all threads, per second; cpu_share is the team's "
    "share of all cores, the launcher (`zform up`'s own process, which hears every plan) "
    "included. Memory: peak resident set (VmHWM) of the largest agent and of the world, MB. "
    "Largest N: control miss rates (agents' and world's) and the planning "
    "miss rate all under 1 %, at that size and every smaller one. Baseline in "
    "the same run: N = 4 on the default scheduler against SCHED_FIFO (`--rt-priority 10`: "
    "agents' control at 10, their replans at 9, the world at 11), alternating; the scale sweep "
    "runs under SCHED_FIFO, each size twice in turn: replans one level below control (9, the "
    "default) and at control priority (10, `--plan-priority 10`, where each replan yields the "
    "CPU before and after its solve). The scheduling and "
    "replan_priority columns are what the processes report they got. "
    "Second baseline in the same run, at N = 6 under SCHED_FIFO: the world's 1 kHz physics as "
    "numpy calls (`--physics numpy`) against the compiled frame kernel (zform.vehicle.compiled); "
    "world_physics is what the world reports it ran. Third baseline in the same run, N = 4 on "
    "the default scheduler: replans aligned on the 40 Hz ticks (`--aligned-replans`, as "
    "`zform sim` and lockstep) against staggered by one mocap frame per robot (i - 1 mod 3, "
    "realtime's default), alternating; replans is what the agents report. Fourth baseline in "
    "the same run, N = 4 under SCHED_FIFO: agents taking their poses from a Python callback "
    "thread through a condition variable (`--mocap-intake callback`, the earlier intake) against "
    "waiting for them in Zenoh's own ring (zform.runtime.transport.WaitInbox, the default), "
    "alternating; mocap_intake is what the agents report.",
    "failover": "SIGKILL of the leader robot of `leader-follow`, repeated, at t = 6 s (holding "
    "a V) and t = 9 s (in the middle of the V -> line change, 8-12 s) in turn; times from the "
    "kill. Each run twice, alternating: on the default scheduler and under SCHED_FIFO "
    "(`--rt-priority 10`), same seed and kill time. Targets: detected <= 50 ms, new leader's "
    "plan <= 100 ms, no collision, back within 0.1 m of the shape within 3 s ('back' is the "
    "time from detection after which the live robots' shape error stays below 0.1 m to the "
    "end of the run, shape changes included). Robots within 1.4 m of the falling vehicle, "
    "where the world's mocap sees it, hold their shape point until it is farther or has "
    "landed (zform.team.agent_core).",
    "rotorpy": "zform's physics against RotorPy 3.0.0 (zform.tooling.rotorpy_check): the same "
    "vehicle parameters (RotorPy's dictionary built from zform's; the Hummingbird and the "
    "Crazyflie) and the same commands "
    "(zform's 50 Hz SE(3) controller and 1 kHz attitude firmware; RotorPy gets the firmware's "
    "rotor speeds as cmd_motor_speeds, held over its solve_ivp RK45 step). Drag off in both, then "
    "the flight "
    "with each model's drag. Tolerance: 3 ticks of time shift at the run's peak speed and rate "
    "(zform's semi-implicit Euler is first order). Cost per simulated second side by side, 1 ms "
    "ticks, Hummingbird: RotorPy steps one vehicle at a time, zform N vehicles in one batch.",
    "vehicles": "The studies with the shipped vehicles (zform.tooling.vehicles_bench): Study 2 "
    "(`zform sim study2 --speed K --trials 5 --vehicle V`) at v to 4v with RotorPy's "
    "Hummingbird (`hummingbird`, rotors give 10 times the weight) and with the real airframe's "
    "thrust limit (`hummingbird-real-thrust`, 4.9 times), then Study 1 at the Crazyflie's scale "
    "(`zform sim crazyflie-square-to-line --trials 40`), seeds from 0. `saturated_pct`: share "
    "of physics ticks, over the vehicles, at which some rotor command was at a speed limit "
    "(either); `at_max_pct`: at the top speed, the thrust limit; `longest_saturation_s`: the "
    "longest such run of one vehicle. Near misses: inside d_r (0.7 m; the Crazyflie's 0.25 m).",
    "faults": "The in-process simulator under injected message faults (zform.tooling.faults): "
    "Study 1 (`square-to-line`) over one-way delay x loss, a jitter cell (delay uniform in "
    "50-150 ms) and a burst cell (Gilbert-Elliott, mean run 5 messages) at loss 0.1, and the "
    "worst cell again on seeds from 10000, then the 300 ms cells at loss 0.1 and 0.3 with "
    "`assignment = live` (Algorithm 2 with every trade through the handshake, compared with the "
    "same layer setting's no-fault `local` cell). " + _FAULT_COLUMNS,
    "recording": "What recording a flight costs (zform.tooling.recording_bench). CPU: `zform "
    "up` of an 8-robot ring (150 Hz mocap, 12 s) in lockstep with the recorder off and on, in "
    "turn (`--runs` pairs, at most 5); every process of the run counted (world, agents, "
    "launcher, recorder), per simulated second; the figure compares the medians, and each "
    "pair's own difference is listed to show the spread. Size: the "
    "in-process simulator records a 16-robot ring flown for 2 minutes (the channels of "
    "docs/recording.md); MB per robot-minute. Targets: <= 10 % more CPU, <= 1.5 MB per "
    "robot-minute.",
    "compose": "The team across Docker containers (zform.tooling.compose_bench): a world and "
    "N = 8, 16, 32 agents, one process per container on a private Docker network "
    "(`docker/make-compose.py N`: the world is the Zenoh router, the agents its clients), "
    "flying `zform bench scoped`'s ring scenario for 8 s with neighbour-scoped plans in "
    "lockstep. Collisions and convergence from the world's report; plans received and CPU "
    "per simulated second from each agent's counters (`--stats`). Target (the lean-agent "
    "issue): N = 32 with zero collisions, converged, plans received per agent flat in N.",
    "faults-scenarios": "The other scenarios in the in-process simulator at 0 / 100 / 300 ms "
    "with loss 0.1 (none at 0 ms), as `zform bench faults` does Study 1. " + _FAULT_COLUMNS,
}


def markdown_section(name: str, result: dict[str, Any]) -> str:
    """The section of benchmark ``name`` in BENCHMARKS.md: heading, when and where it was
    measured, what it measures, then :func:`markdown_table`."""
    head = (
        f"## zform bench {name}\n\n"
        f"Measured {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')} on "
        f"{platform.machine()} / Python {platform.python_version()} / {_cpu_count()} CPUs "
        f"with `zform bench {name}`. {DESCRIPTIONS.get(name, '')}\n\n"
    )
    return head + markdown_table(result) + "\n\n"


def markdown_table(result: dict[str, Any]) -> str:
    """A benchmark's results as a markdown table: one row per ``rows`` entry (then the other
    figures as a list), or one row per figure."""
    if "rows" in result:
        rows = result["rows"]
        # Every column any row has, in the order they first appear (a row of another kind,
        # such as a baseline, may carry columns the first row lacks).
        keys = list(dict.fromkeys(k for r in rows for k in r))
        lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
        for r in rows:
            lines.append("| " + " | ".join(_fmt(r.get(k)) for k in keys) + " |")
        extra = [f"- {k}: {_fmt(v)}" for k, v in result.items() if k != "rows"]
        body = "\n".join(lines + (["", *extra] if extra else []))
    else:
        lines = ["| metric | value |", "|---|---|"]
        lines += [f"| {k} | {_fmt(v)} |" for k, v in result.items()]
        body = "\n".join(lines)
    return body


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _cpu_count() -> int:
    import os

    return os.cpu_count() or 1


def update_benchmarks_file(path: Path, name: str, section: str) -> None:
    """Replace (or add) the section of benchmark ``name`` in the markdown file ``path``
    (``zform bench NAME --markdown BENCHMARKS.md``), keeping every other section.

    A section runs to the next ``## `` heading of any kind, so hand-written sections after
    it stay; a new benchmark's section goes after the last ``## zform bench`` section, before
    any hand-written one. A missing file is created with the benchmarks file's heading."""
    marker = f"## zform bench {name}\n"
    text = (
        path.read_text()
        if path.exists()
        else "# zform benchmarks\n\nEach section is written by the command it names.\n\n"
    )
    if marker in text:
        start = text.index(marker)
        nxt = text.find("\n## ", start + len(marker))
        text = text[:start] + section + (text[nxt + 1 :] if nxt >= 0 else "")
    else:
        last = text.rfind("\n## zform bench ")
        after = text.find("\n## ", last + 1) if last >= 0 else text.find("\n## ")
        if after < 0:
            text = text.rstrip("\n") + "\n\n" + section
        else:
            text = text[: after + 1] + section + text[after + 1 :]
    from zform.records import write_text_atomic

    write_text_atomic(path, text)


def _study1_variant(
    *,
    range_m: float | None = None,
    transition_s: float = 4.0,
    gain_scale: float = 1.0,
    assignment: str = "local",
    progress: str = "linear",
    scale: float = 1.0,
) -> Any:
    """Study 1 with one set of settings (h, transition time, gains, assignment rule)."""
    from dataclasses import replace

    from zform.scenario_file import load_scenario

    sc = load_scenario("square-to-line")
    shapes = [
        replace(s, params={k: v * scale for k, v in s.params.items()}) for s in sc.formation.shapes
    ]
    first = replace(shapes[1], start_s=1.0, duration_s=transition_s)
    back_start = first.start_s + transition_s + 2.0
    second = replace(shapes[2], start_s=back_start, duration_s=transition_s)
    form = replace(
        sc.formation,
        shapes=(shapes[0], first, second),
        assignment=assignment,
        progress=progress,
        range_m=sc.formation.range_m if range_m is None else range_m,
    )
    return replace(
        sc,
        formation=form,
        duration_s=back_start + transition_s + 3.0,
        control=replace(sc.control, position_gain_scale=gain_scale),
    )


STUDY1_VARIANTS: dict[str, dict[str, Any]] = {
    "paper (h=Δ, 4 s, gains x1)": {},
    "h=1.5Δ": {"range_m": 1.5 * 0.98995},
    "h=3 m": {"range_m": 3.0},
    "transition 8 s": {"transition_s": 8.0},
    "gains x2": {"gain_scale": 2.0},
    "optimal (Hungarian)": {"assignment": "optimal"},
    "h=3 m, 8 s, gains x2": {"range_m": 3.0, "transition_s": 8.0, "gain_scale": 2.0},
    "optimal, 8 s, gains x2": {"assignment": "optimal", "transition_s": 8.0, "gain_scale": 2.0},
    "optimal, 8 s, constant-snap b(t)": {
        "assignment": "optimal",
        "transition_s": 8.0,
        "progress": "constant-snap",
    },
    "optimal, 8 s, constant-snap, shapes x1.02": {
        "assignment": "optimal",
        "transition_s": 8.0,
        "progress": "constant-snap",
        "scale": 1.02,
    },
    "h=3 m, 8 s, constant-snap, shapes x1.02": {
        "range_m": 3.0,
        "transition_s": 8.0,
        "progress": "constant-snap",
        "scale": 1.02,
    },
}


def bench_study1_settings(trials: int = 1000, workers: int = 2) -> dict[str, Any]:
    """Near misses of Study 1 under each setting: rate, minimum separation distribution."""
    import math

    from zform.sim.simulator import run_trials

    rows = []
    bound = 1.0 / math.sqrt(2.0)  # Δ/√2 for the 1 m square -> 1 m line geometry (docs/model.md §9)
    for name, kw in STUDY1_VARIANTS.items():
        sc = _study1_variant(**kw)
        results, _, wall = run_trials(sc, trials, 0, workers=workers, record=0)
        seps = np.array([r.min_separation_m for r in results])
        rows.append(
            {
                "setting": name,
                "trials": trials,
                "collisions": sum(r.collisions for r in results),
                "near_misses": sum(r.near_misses for r in results),
                "trials_with_near_miss": sum(r.near_misses > 0 for r in results),
                "min_sep_min_m": float(seps.min()),
                "min_sep_p5_m": float(np.percentile(seps, 5)),
                "min_sep_median_m": float(np.median(seps)),
                "below_kinematic_bound": int(np.sum(seps < bound)),
                "converged": sum(r.converged for r in results),
                "max_swaps": max(r.swaps for r in results),
                "wall_s": wall,
            }
        )
    return {"rows": rows}


def bench_rotorpy() -> dict[str, Any]:
    """zform against RotorPy: same vehicle, same commands (zform.tooling.rotorpy_check).

    Agreement per segment for each vehicle of ``rotorpy_check.CROSS_CHECKED_VEHICLES`` (drag off
    in both; then the flight with each model's drag), and, for the Hummingbird, the physics
    cost per simulated second measured side by side: zform at N = 1 ... 64 in one batch,
    RotorPy at N = 1, 2, 4 stepped one vehicle after the other (its numpy ``Multirotor``; the
    torch ``BatchedMultirotor`` needs RotorPy's ``batched`` extra, not installed). 1 ms ticks.
    RotorPy is timed at two command levels: ``cmd_motor_speeds`` (plant only, less work than
    zform's step, which also runs the attitude firmware and mixer) and ``cmd_ctatt`` (its own
    attitude loop and mixer inside the step: the like-for-like workload).
    """
    from zform.tooling import rotorpy_check as rc
    from zform.vehicle.params_file import load_vehicle

    rows = []
    for name in rc.CROSS_CHECKED_VEHICLES:
        rows += _rotorpy_agreement_rows(name)
    params = load_vehicle()
    free = rc.drag_free(params)
    result: dict[str, Any] = {"rows": rows}
    result.update(_rotorpy_cost(free))
    return result


def _rotorpy_agreement_rows(name: str) -> list[dict[str, Any]]:
    """The cross-check of the shipped vehicle ``name`` against RotorPy, one row a segment."""
    import math

    from zform.tooling import rotorpy_check as rc
    from zform.vehicle.params_file import load_vehicle

    params = load_vehicle(name)
    free = rc.drag_free(params)
    rows = []
    for label, p, aero in (("off", free, False), ("on", params, True)):
        vehicle = rc.make_rotorpy_vehicle(p, aero=aero)
        segments = rc.cross_check_segments(p)
        for segment in segments if not aero else segments[-1:]:
            zform_run, rotorpy_run = rc.run_segment(segment, p, vehicle)
            agreement = rc.compare_runs(rotorpy_run, zform_run)
            if aero:
                tol_p, tol_a = rc.DRAG_POSITION_TOLERANCE_M, rc.DRAG_ATTITUDE_TOLERANCE_RAD
            else:
                tol_p, tol_a = rc.tolerance_for(agreement)
            rows.append(
                {
                    "vehicle": name,
                    "segment": segment.name,
                    "drag": label,
                    "simulated_s": segment.duration_s,
                    **rc.as_mapping(agreement),
                    "tol_position_m": tol_p,
                    "tol_attitude_deg": math.degrees(tol_a),
                    "within": agreement.position_max_m <= tol_p
                    and agreement.attitude_max_rad <= tol_a,
                }
            )
    return rows


def _rotorpy_cost(free: Any) -> dict[str, Any]:
    """zform's and RotorPy's physics cost per simulated second for the drag-free ``free``."""
    import math

    from zform.tooling import rotorpy_check as rc
    from zform.vehicle.quadrotor import AttitudeCommand, hover_state, step

    # cost per simulated second, 1 ms ticks, from a hover with a command off hover (a 0.1 rad
    # roll and 5 % extra thrust) so that the rotors and the body move
    dt, ticks = 1e-3, 200
    per_sim_s = 1.0 / (ticks * dt)
    tilt = np.array([math.cos(0.05), math.sin(0.05), 0.0, 0.0])  # [w, x, y, z]

    def zform_cost(n: int) -> float:
        state = hover_state(np.tile([0.0, 0.0, 1.0], (n, 1)), free)
        command = AttitudeCommand(
            thrust_n=np.full(n, 1.05 * free.weight_n),
            attitude=np.tile(tilt, (n, 1)),
            angular_velocity=np.zeros((n, 3), order="F"),
        )
        t0 = time.perf_counter()
        for _ in range(ticks):
            state = step(state, command, free, dt)
        return (time.perf_counter() - t0) * per_sim_s

    controls: dict[str, dict[str, Any]] = {
        "cmd_motor_speeds": {
            "cmd_motor_speeds": np.array([1.02, 0.99, 1.02, 0.99]) * free.hover_rotor_speed_rad_s
        },
        "cmd_ctatt": {"cmd_thrust": 1.05 * free.weight_n, "cmd_q": np.roll(tilt, -1)},
    }

    def rotorpy_cost(n: int, abstraction: str = "cmd_motor_speeds") -> float:
        vehicles = [
            rc.make_rotorpy_vehicle(free, control_abstraction=abstraction) for _ in range(n)
        ]
        states = [
            {
                "x": np.array([0.0, 0.0, 1.0]),
                "v": np.zeros(3),
                "q": np.array([0.0, 0.0, 0.0, 1.0]),
                "w": np.zeros(3),
                "wind": np.zeros(3),
                "rotor_speeds": np.full(4, free.hover_rotor_speed_rad_s),
            }
            for _ in range(n)
        ]
        control = controls[abstraction]
        t0 = time.perf_counter()
        for _ in range(ticks):
            for i, vehicle in enumerate(vehicles):
                states[i] = vehicle.step(states[i], control, dt)
        return (time.perf_counter() - t0) * per_sim_s

    # N = 1 side by side: the three alternate, 7 rounds, medians of the per-round ratios
    rounds = [(zform_cost(1), rotorpy_cost(1), rotorpy_cost(1, "cmd_ctatt")) for _ in range(7)]
    med = statistics.median
    result: dict[str, Any] = {}
    result["zform_s_per_simulated_s_N1"] = med(z for z, _, _ in rounds)
    result["rotorpy_s_per_simulated_s_N1"] = med(r for _, r, _ in rounds)
    result["rotorpy_ctatt_s_per_simulated_s_N1"] = med(c for _, _, c in rounds)
    result["step_time_ratio_N1_rotorpy_over_zform"] = med(r / z for z, r, _ in rounds)
    result["step_time_ratio_N1_rotorpy_ctatt_over_zform"] = med(c / z for z, _, c in rounds)
    rotorpy_n = {1: result["rotorpy_s_per_simulated_s_N1"]}
    for n in (2, 4):
        pairs = [(zform_cost(n), rotorpy_cost(n)) for _ in range(3)]
        rotorpy_n[n] = med(r for _, r in pairs)
        result[f"rotorpy_s_per_simulated_s_N{n}"] = rotorpy_n[n]
        result[f"speedup_over_rotorpy_N{n}"] = med(r / z for z, r in pairs)
    result["rotorpy_N4_over_4x_N1"] = rotorpy_n[4] / (4.0 * rotorpy_n[1])
    for n in (1, 4, 16, 64):
        result[f"zform_s_per_simulated_s_N{n}_batch"] = med(zform_cost(n) for _ in range(5))
    for n in (16, 64):  # RotorPy at N: N x its N = 1 cost (linear, rotorpy_N4_over_4x_N1)
        cost = result[f"zform_s_per_simulated_s_N{n}_batch"]
        result[f"speedup_over_rotorpy_N{n}"] = n * rotorpy_n[1] / cost
    return result
