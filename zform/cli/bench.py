"""``zform bench``: measured numbers, each against a baseline taken in the same run.

The machines are noisy, so every figure is reported next to a reference measured seconds
apart in the same process: the closed-form replan against the paper's naive float64 Schur
formula, piqp against the closed form, the physics step against a single-vehicle step, the
Monte Carlo against one trial. Results are printed, optionally written as JSON, and
``BENCHMARKS.md`` gets a section per benchmark (replaced on re-run).
"""

from __future__ import annotations

import platform
import statistics
import time
from collections.abc import Callable
from datetime import UTC, datetime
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
    from zform.planner import PlanBounds, follower_solver, solve_constrained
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
        unconstrained_ok = True
    except InfeasiblePlan:
        constrained, unconstrained_ok = [float("nan")], False
    med = statistics.median
    return {
        "closed_form_median_us": med(closed) * 1e6,
        "closed_form_p99_us": float(np.percentile(closed, 99)) * 1e6,
        "naive_schur_median_us": med(naive_t) * 1e6,
        "batched_per_robot_us": med(batched) / batch * 1e6,
        "piqp_active_bounds_median_us": med(constrained) * 1e6,
        "piqp_feasible": unconstrained_ok,
        "budget_us": 25000.0,
        "headroom_x": 25000.0 / (med(closed) * 1e6),
    }


def bench_physics() -> dict[str, Any]:
    """Physics step time vs N (attitude firmware, motors, rigid body), per step and vehicle."""
    from zform.vehicle.params import load_vehicle
    from zform.vehicle.quadrotor import (
        AttitudeCommand,
        VehicleState,
        hover_command,
        hover_state,
        step,
    )

    params = load_vehicle()
    rows = []
    for n in (1, 4, 16, 64, 256, 1024, 4096):
        pos = np.zeros((n, 3))
        pos[:, 2] = 1.0
        state = hover_state(pos, params)
        cmd = hover_command(state, params)
        number = max(20, 2000 // max(1, n // 16))

        def one_step(s: VehicleState = state, c: AttitudeCommand = cmd) -> object:
            return step(s, c, params, 1e-3)

        ts = _timeit(one_step, repeat=5, number=number)
        t = statistics.median(ts)
        rows.append(
            {
                "vehicles": n,
                "step_us": t * 1e6,
                "per_vehicle_us": t * 1e6 / n,
                "realtime_factor_at_1kHz": 1e-3 / t,
            }
        )
    return {"rows": rows}


def bench_sim(trials: int = 1000, workers: int = 2) -> dict[str, Any]:
    """Closed-loop real-time factor and Monte Carlo throughput for Study 1."""
    from zform.scenario import load_scenario
    from zform.sim.simulator import run_batch, run_trials, summarise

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


DESCRIPTIONS = {
    "planner": "Replan time per robot, 4 axes. Baseline in the same run: the paper's Schur "
    "formula evaluated naively in float64 each call (it is also ~1e-4 m wrong, PAPER-NOTES §4). "
    "Budget: the 25 ms planning period.",
    "physics": "One 1 kHz physics step (onboard attitude firmware, motors, rigid body) for N "
    "vehicles in one batch; the per-vehicle cost against N = 1 in the same run.",
    "sim": "Study 1 closed loop with full dynamics: one trial alone (real-time factor) against "
    "the batched Monte Carlo in the same run.",
    "study1-settings": "Study 1, 1000 trials per setting (seeds 0-999): near misses (centre "
    "distance < d_r = 0.7 m or inside the downwash ellipsoid) and the minimum separation per "
    "trial; the kinematic bound of this geometry is Δ/√2 = 0.7071 m (1/√2 m), only 7 mm above d_r.",
    "runtime": "World + N agents as separate processes on loopback, realtime clock. Control "
    "deadline: a command leaves within one mocap period (6.67 ms) of its pose; the world "
    "publishes each frame on time. Planning deadline: a replan within 25 ms.",
    "failover": "SIGKILL of the leader robot of `leader-follow` at t = 6 s, repeated; times from "
    "the kill. Targets: detected <= 50 ms, new leader's plan <= 100 ms, no collision, back within "
    "0.1 m of the shape within 3 s.",
}


def markdown_section(name: str, result: dict[str, Any]) -> str:
    head = (
        f"## zform bench {name}\n\n"
        f"Measured {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')} on "
        f"{platform.machine()} / Python {platform.python_version()} / {_cpu_count()} CPUs "
        f"with `zform bench {name}`. {DESCRIPTIONS.get(name, '')}\n\n"
    )
    if "rows" in result:
        rows = result["rows"]
        keys = list(rows[0])
        lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
        for r in rows:
            lines.append("| " + " | ".join(_fmt(r.get(k)) for k in keys) + " |")
        extra = [f"- {k}: {_fmt(v)}" for k, v in result.items() if k != "rows"]
        body = "\n".join(lines + (["", *extra] if extra else []))
    else:
        lines = ["| metric | value |", "|---|---|"]
        lines += [f"| {k} | {_fmt(v)} |" for k, v in result.items()]
        body = "\n".join(lines)
    return head + body + "\n\n"


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _cpu_count() -> int:
    import os

    return os.cpu_count() or 1


def update_benchmarks_file(path: Path, name: str, section: str) -> None:
    """Replace (or append) the section of benchmark ``name`` in BENCHMARKS.md."""
    marker = f"## zform bench {name}\n"
    text = (
        path.read_text()
        if path.exists()
        else "# zform benchmarks\n\nEach section is written by the command it names.\n\n"
    )
    if marker in text:
        start = text.index(marker)
        nxt = text.find("\n## zform bench ", start + len(marker))
        text = text[:start] + section + (text[nxt + 1 :] if nxt >= 0 else "")
    else:
        text = text.rstrip("\n") + "\n\n" + section
    from zform.cli.report import write_text_atomic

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

    from zform.scenario import load_scenario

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
    bound = 1.0 / math.sqrt(2.0)  # Δ/√2 for the 1 m square -> 1 m line geometry (PAPER-NOTES §9)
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
