"""``zform bench faults``: the team under injected message faults, with and without the
separation layer, in the in-process simulator.

Study 1 (``square-to-line``) over one-way delay x loss, plus a jitter cell (delay uniform
in 50-150 ms) and a burst cell (Gilbert-Elliott, mean run of 5 messages) at 0.1 loss, and the
worst cell of the layer's rows again on fresh seeds (``zform bench faults``); the other
built-in scenarios at 0 / 100 / 300 ms with loss 0.1 (``zform bench faults-scenarios``).
Every cell runs twice in the same run: with the separation layer (``layer = on``) and
without it (the baseline, ``layer = off``). Per cell: the safety
figures (collisions, near misses, minimum separation), the trade handshake checked at every
plan step (:mod:`zform.sim.handshake`), convergence in the sense of
:mod:`zform.team.progress` (every shape reached in its window), the RMS shape error against
the no-fault cell's, the median time to each shape against the no-fault cell's, and what the
layer did.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from zform.team.progress import median_or_nan

if TYPE_CHECKING:
    from zform.scenario import Scenario
    from zform.team.outcome import TrialResult
    from zform.tooling.bench import BenchOptions

FAULT_LOSSES = (0.0, 0.1, 0.3)
FAULT_DELAYS_MS = (0.0, 50.0, 100.0, 200.0, 300.0)
FAULT_TRIALS = 500
"""Study 1 trials per cell unless ``--trials`` is given (the CLI's own default, 1000, counts
as not given)."""
OTHER_TRIALS = 100
"""Trials per cell of ``zform bench faults-scenarios`` unless ``--trials`` is given."""
OTHER_SCENARIOS = (
    "hexagon-to-v",
    "leader-follow",
    "study2",
    "grid-to-line-9",
    "helix-12",
    "grid-turn-9",
)
OTHER_DELAYS_MS = (0.0, 100.0, 300.0)
FRESH_SEED = 10000
CLI_DEFAULT_TRIALS = 1000


def fault_trials(requested: int) -> int:
    """Trials per Study 1 cell: ``requested``, or :data:`FAULT_TRIALS` for the CLI default."""
    return FAULT_TRIALS if requested == CLI_DEFAULT_TRIALS else requested


@dataclass(frozen=True)
class Cell:
    """One fault setting: loss, delay (ms), jitter (ms), mean burst (messages, 0: none)."""

    loss: float
    delay_ms: float
    jitter_ms: float = 0.0
    burst: float = 0.0

    @property
    def label(self) -> str:
        parts = [f"{self.delay_ms:g} ms"]
        if self.jitter_ms:
            parts[0] = f"{self.delay_ms - self.jitter_ms:g}-{self.delay_ms + self.jitter_ms:g} ms"
        parts.append(f"loss {self.loss:g}")
        if self.burst:
            parts.append(f"bursts of {self.burst:g}")
        return ", ".join(parts)


LIVE_CELLS = (Cell(0.1, 300.0), Cell(0.3, 300.0))
"""Study 1 cells flown again with ``assignment = "live"`` (every trade by messages)."""


def study1_cells() -> list[Cell]:
    cells = [Cell(loss, delay) for loss in FAULT_LOSSES for delay in FAULT_DELAYS_MS]
    cells.append(Cell(0.1, 100.0, jitter_ms=50.0))
    cells.append(Cell(0.1, 100.0, burst=5.0))
    return cells


def _row(
    scenario: str,
    cell: Cell,
    assignment: str,
    layer: bool,
    seeds: range,
    results: list[TrialResult],
    wall: float,
    reference: dict[str, Any] | None,
) -> dict[str, Any]:
    seps = np.array([r.min_separation_m for r in results])
    rms = float(np.sqrt(np.mean([r.rms_shape_error_m**2 for r in results])))
    changes = max((len(r.time_to_shape_s) for r in results), default=0)
    medians = [
        median_or_nan([v for r in results if (v := r.time_to_shape_s[k]) is not None])
        for k in range(changes)
    ]
    row: dict[str, Any] = {
        "scenario": scenario,
        "faults": cell.label,
        "assignment": assignment,
        "layer": "on" if layer else "off",
        "seeds": f"{seeds.start}-{seeds.stop - 1}",
        "collisions": sum(r.collisions for r in results),
        "trials_with_collision": sum(r.collisions > 0 for r in results),
        "near_misses": sum(r.near_misses for r in results),
        "min_sep_m": float(seps.min()),
        "min_sep_p5_m": float(np.percentile(seps, 5)),
        "below_0.6m": int(np.sum(seps < 0.6)),
        "converged_pct": 100.0 * sum(r.converged for r in results) / len(results),
        "rms_shape_m": rms,
        "rms_vs_nofault": rms / reference["rms_shape_m"] if reference else 1.0,
        "median_to_shape_s": "/".join("-" if math.isnan(v) else f"{v:.2f}" for v in medians),
        "to_shape_vs_nofault_s": _worst_delay(medians, reference),
        "max_tracking_m": max(r.max_tracking_error_m for r in results),
        "perm_violations": sum(r.permutation_violations for r in results),
        "max_swaps": max(r.swaps for r in results),
        "layer_plans_changed": sum(r.safety_interventions for r in results),
        "layer_max_shift_m": max(r.safety_max_shift_m for r in results),
        "wall_s": wall,
        "_medians": medians,
    }
    return row


def _worst_delay(medians: list[float], reference: dict[str, Any] | None) -> float:
    """Largest excess of a shape's median time to shape over the no-fault cell's, s."""
    if reference is None:
        return 0.0
    excess = [
        m - r for m, r in zip(medians, reference["_medians"], strict=False) if math.isfinite(m)
    ]
    if len(excess) < len(medians):
        return math.inf
    return max(excess, default=0.0)


def _run_cell(
    base: Scenario,
    cell: Cell,
    layer: bool,
    seeds: range,
    workers: int,
    assignment: str | None = None,
) -> tuple[list[TrialResult], float]:
    from zform.sim.simulator import run_trials

    sc = base.with_overrides(
        loss=cell.loss,
        delay_ms=cell.delay_ms,
        jitter_ms=cell.jitter_ms,
        burst_messages=cell.burst,
        safety=layer,
        assignment=assignment,
    )
    results, _, wall = run_trials(sc, len(seeds), seeds.start, workers=workers, record=0)
    return results, wall


def _sweep(
    name: str, cells: list[Cell], trials: int, workers: int, seed: int = 0
) -> list[dict[str, Any]]:
    from zform.scenario_file import load_scenario

    base = load_scenario(name)
    seeds = range(seed, seed + trials)
    rows: list[dict[str, Any]] = []
    reference: dict[bool, dict[str, Any]] = {}
    rule = base.formation.assignment
    for layer in (True, False):
        for cell in cells:
            results, wall = _run_cell(base, cell, layer, seeds, workers)
            ref = reference.get(layer)
            row = _row(name, cell, rule, layer, seeds, results, wall, ref)
            if cell.loss == 0.0 and cell.delay_ms == 0.0 and not cell.jitter_ms:
                reference[layer] = row
            rows.append(row)
            _log(row)
    return rows


def bench_faults(opts: BenchOptions, *, workers: int = 2) -> dict[str, Any]:
    """The fault grid of Study 1 and its worst cell on fresh seeds."""
    trials = fault_trials(opts.trials)
    rows = _sweep("square-to-line", study1_cells(), trials, workers)
    layer_rows = [r for r in rows if r["layer"] == "on"]
    worst = max(layer_rows, key=lambda r: (r["collisions"], -r["min_sep_m"]))
    cell = next(c for c in study1_cells() if c.label == worst["faults"])
    nofault = next(r for r in layer_rows if r["faults"] == Cell(0.0, 0.0).label)
    from zform.scenario_file import load_scenario

    nofault_off = next(r for r in rows if r["layer"] == "off" and r["faults"] == nofault["faults"])
    base = load_scenario("square-to-line")
    fresh = range(FRESH_SEED, FRESH_SEED + trials)
    for layer in (True, False):
        results, wall = _run_cell(base, cell, layer, fresh, workers)
        ref = nofault if layer else nofault_off
        rows.append(_row("square-to-line", cell, "local", layer, fresh, results, wall, ref))
        _log(rows[-1])
    # Algorithm 2 with every trade through the handshake, at the slowest cells: what the
    # slot maps resolved from the shapes take away (docs/safety.md §5).
    seeds = range(0, trials)
    for layer in (True, False):
        for live_cell in LIVE_CELLS:
            results, wall = _run_cell(base, live_cell, layer, seeds, workers, assignment="live")
            ref = nofault if layer else nofault_off
            rows.append(_row("square-to-line", live_cell, "live", layer, seeds, results, wall, ref))
            _log(rows[-1])
    for r in rows:
        r.pop("_medians", None)
    return {"rows": rows, "trials_per_cell": trials, "fresh_seeds_cell": worst["faults"]}


def bench_faults_scenarios(opts: BenchOptions, *, workers: int = 2) -> dict[str, Any]:
    """The other built-in scenarios at 0 / 100 / 300 ms with loss 0.1, with and without the
    layer (``zform bench faults-scenarios``; ``--trials`` per cell, default OTHER_TRIALS)."""
    trials = OTHER_TRIALS if opts.trials == CLI_DEFAULT_TRIALS else opts.trials
    rows: list[dict[str, Any]] = []
    for name in OTHER_SCENARIOS:
        cells = [Cell(0.0 if d == 0.0 else 0.1, d) for d in OTHER_DELAYS_MS]
        rows += _sweep(name, cells, trials, workers)
    for r in rows:
        r.pop("_medians", None)
    return {"rows": rows, "trials_per_cell": trials}


def _log(row: dict[str, Any]) -> None:
    """One finished cell on stderr: a long sweep shows where it is."""
    import sys

    keys = ("scenario", "faults", "layer", "collisions", "min_sep_m", "converged_pct", "wall_s")
    print(" ".join(f"{k}={row[k]}" for k in keys), file=sys.stderr, flush=True)
