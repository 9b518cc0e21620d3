"""``zform bench faults``: Study 1 under injected plan-message loss and delay.

Runs the in-process simulator (:func:`zform.sim.simulator.run_trials`) on ``square-to-line``
over a grid of loss probabilities and one-way delays, and reports per cell the safety
figures (collisions, near misses, minimum separation) and the worst outcome of the trade
handshake, checked at every plan step (:mod:`zform.sim.handshake`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from zform.cli.bench import BenchOptions

FAULT_LOSSES = (0.0, 0.1, 0.3)
FAULT_DELAYS_MS = (0.0, 50.0, 100.0)
FAULT_TRIALS = 500
"""Trials per cell unless ``--trials`` is given (the CLI's own default, 1000, counts as not
given: 9 cells of 1000 would take the shared cores for a quarter of an hour)."""
CLI_DEFAULT_TRIALS = 1000


def fault_trials(requested: int) -> int:
    """Trials per cell: ``requested``, or :data:`FAULT_TRIALS` for the CLI default."""
    return FAULT_TRIALS if requested == CLI_DEFAULT_TRIALS else requested


def bench_faults(
    opts: BenchOptions, *, workers: int = 2, scenario: str = "square-to-line"
) -> dict[str, Any]:
    """Study 1 over loss x delay; one row per cell, seeds 0..trials-1 in every cell."""
    from zform.scenario import load_scenario
    from zform.sim.handshake import STUCK_HANDSHAKE_S
    from zform.sim.simulator import run_trials

    trials = fault_trials(opts.trials)
    base = load_scenario(scenario)
    rows = []
    for loss in FAULT_LOSSES:
        for delay in FAULT_DELAYS_MS:
            sc = base.with_overrides(loss=loss, delay_ms=delay, jitter_ms=0.0)
            results, _, wall = run_trials(sc, trials, 0, workers=workers, record=0)
            seps = np.array([r.min_separation_m for r in results])
            rows.append(
                {
                    "loss": loss,
                    "delay_ms": delay,
                    "trials": trials,
                    "collisions": sum(r.collisions for r in results),
                    "trials_with_collision": sum(r.collisions > 0 for r in results),
                    "near_misses": sum(r.near_misses for r in results),
                    "min_sep_min_m": float(seps.min()),
                    "min_sep_p5_m": float(np.percentile(seps, 5)),
                    "converged": sum(r.converged for r in results),
                    "perm_violations": sum(r.permutation_violations for r in results),
                    "owner_conflicts": sum(r.owner_conflicts for r in results),
                    "max_swaps": max(r.swaps for r in results),
                    "aborts_max": max(r.aborted_handshakes for r in results),
                    "aborts_mean": float(np.mean([r.aborted_handshakes for r in results])),
                    "reclaims_max": max(r.reclaimed_slots for r in results),
                    "stuck_max": max(r.stuck_handshakes for r in results),
                    "unfinished_max": max(r.unfinished_handshakes for r in results),
                    "longest_handshake_s": max(r.longest_handshake_s for r in results),
                    "wall_s": wall,
                }
            )
    return {
        "rows": rows,
        "scenario": scenario,
        "seeds": f"0..{trials - 1} in every cell",
        "stuck_threshold_s": STUCK_HANDSHAKE_S,
        "trade_timeout_s": base.control.trade_timeout_s,
        "plan_period_ms": 1000.0 / base.rates.plan_hz,
    }
