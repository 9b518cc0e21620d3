"""Plots like the paper's Fig. 5 (x-y paths of 10 trials) and Fig. 6 (relative shape per axis).

Only this module imports matplotlib (with the Agg backend: no display needed).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

AXIS_COLOURS = ("tab:red", "tab:green", "tab:blue")  # x, y, z as in Fig. 6


def _pyplot():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_paths(
    path: Path, time: FloatArray, positions: FloatArray, reference: FloatArray, title: str
) -> Path:
    """Fig. 5: x-y projection of each recorded trial, start (squares) and end (circles) marked.

    positions (S, R, N, 3) m over S samples, R trials, N robots; reference (S, 4) g(t).
    Paths are drawn relative to the group reference so that trials overlay.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 6))
    rel = positions[..., :2] - reference[:, None, None, :2]
    trials, robots = rel.shape[1], rel.shape[2]
    colours = plt.get_cmap("tab10")
    for r in range(trials):
        for i in range(robots):
            ax.plot(rel[:, r, i, 0], rel[:, r, i, 1], color=colours(i % 10), lw=0.7, alpha=0.6)
    ax.scatter(
        rel[0, :, :, 0].ravel(),
        rel[0, :, :, 1].ravel(),
        marker="s",
        s=60,
        facecolors="none",
        edgecolors="tab:blue",
        label="start",
    )
    ax.scatter(
        rel[-1, :, :, 0].ravel(),
        rel[-1, :, :, 1].ravel(),
        marker="o",
        s=60,
        facecolors="none",
        edgecolors="tab:red",
        label="end",
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x relative to group reference (m)")
    ax.set_ylabel("y relative to group reference (m)")
    ax.set_title(title)
    ax.legend(loc="upper right")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_relative_shape(
    path: Path,
    time: FloatArray,
    positions: FloatArray,
    desired: FloatArray,
    transitions: list[tuple[float, float]],
    title: str,
) -> Path:
    """Fig. 6: desired (dotted) vs tracked (solid) relative shape x_j - x_1 per axis, trial 0.

    positions (S, R, N, 3), desired (S, R, N, 4); transition start and end times as black
    dotted lines.
    """
    plt = _pyplot()
    robots = positions.shape[2]
    fig, axes = plt.subplots(
        robots - 1, 1, figsize=(8, 2.2 * (robots - 1)), sharex=True, squeeze=False
    )
    for j in range(1, robots):
        ax = axes[j - 1, 0]
        tracked = positions[:, 0, j, :] - positions[:, 0, 0, :]
        wanted = desired[:, 0, j, :3] - desired[:, 0, 0, :3]
        for a in range(3):
            ax.plot(time, tracked[:, a], color=AXIS_COLOURS[a], lw=1.2)
            ax.plot(time, wanted[:, a], color=AXIS_COLOURS[a], lw=1.0, ls=":")
        for t1, t2 in transitions:
            ax.axvline(t1, color="k", ls=":", lw=0.8)
            ax.axvline(t2, color="k", ls=":", lw=0.8)
        ax.set_ylabel(f"s_1,{j + 1} (m)")
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    axes[0, 0].set_title(title + "  (x red, y green, z blue; dotted = desired)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_separation(
    path: Path,
    time: FloatArray,
    positions: FloatArray,
    activity: dict[str, FloatArray],
    transitions: list[tuple[float, float]],
    title: str,
    diameter_m: float | None = None,
) -> Path:
    """The separation layer at work, trial 0: the closest pair's distance over time (top),
    how far the layer moved each robot's plan, with the time any robot held its shape point
    shaded (bottom).

    positions (S, R, N, 3) at ``time``; ``activity`` as ``ActivityLog.arrays`` with
    ``layer_shift_m`` and ``hold`` (A, R, N) at ``activity_time`` (A,).
    """
    plt = _pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    x = positions[:, 0]  # (S, N, 3)
    gaps = np.linalg.norm(x[:, :, None] - x[:, None, :], axis=-1)
    n = x.shape[1]
    gaps[:, np.arange(n), np.arange(n)] = np.inf
    top.plot(time, gaps.min(axis=(1, 2)), color="k", lw=1.2, label="closest pair")
    if diameter_m is not None:
        top.axhline(diameter_m, color="tab:red", ls="--", lw=0.9, label=f"d_r = {diameter_m} m")
    top.set_ylabel("distance (m)")
    top.legend(loc="upper right")
    at = activity["activity_time"]
    shift = activity["layer_shift_m"][:, 0]  # (A, N)
    held = np.any(activity["hold"][:, 0] > 0, axis=1)
    colours = plt.get_cmap("tab10")
    for i in range(shift.shape[1]):
        bottom.plot(at, shift[:, i], color=colours(i % 10), lw=1.0, label=f"robot {i + 1}")
    if np.any(held):
        bottom.fill_between(
            at, 0.0, 1.0, where=held, color="0.85", transform=bottom.get_xaxis_transform(),
            label="a robot holds",
        )  # fmt: skip
    bottom.set_ylabel("plan moved by the layer (m)")
    bottom.set_xlabel("time (s)")
    bottom.legend(loc="upper right", fontsize="small", ncol=2)
    for ax in (top, bottom):
        for t1, t2 in transitions:
            ax.axvline(t1, color="k", ls=":", lw=0.8)
            ax.axvline(t2, color="k", ls=":", lw=0.8)
        ax.grid(True, alpha=0.3)
    top.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_run(
    directory: str | Path,
    scenario: str,
    arrays: dict[str, FloatArray],
    transitions: list[tuple[float, float]],
    diameter_m: float | None = None,
) -> list[Path]:
    """Write fig5-paths.png, fig6-shape.png and, when the arrays hold what the separation
    layer did, separation.png into ``directory``; returns the paths."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    if arrays["positions"].size == 0:
        return []
    trials = arrays["positions"].shape[1]
    written = [
        plot_paths(
            out / "fig5-paths.png",
            arrays["time"],
            arrays["positions"],
            arrays["reference"],
            f"{scenario}: x-y paths of {trials} trial{'' if trials == 1 else 's'}",
        ),
        plot_relative_shape(
            out / "fig6-shape.png",
            arrays["time"],
            arrays["positions"],
            arrays["desired"],
            transitions,
            f"{scenario}: relative shape",
        ),
    ]
    if arrays.get("layer_shift_m") is not None and arrays["layer_shift_m"].size:
        written.append(
            plot_separation(
                out / "separation.png",
                arrays["time"],
                arrays["positions"],
                arrays,
                transitions,
                f"{scenario}: separation layer",
                diameter_m,
            )
        )
    return written


def plot_recording(directory: str | Path, scenario: str, npz_path: Path, sc: object) -> list[Path]:
    """Plots of a multi-process run from the world's recording (``report.npz``)."""
    if not Path(npz_path).exists():
        return []
    data = np.load(npz_path)
    arrays = {k: data[k] for k in ("time", "positions", "desired", "reference")}
    arrays.update(agents_activity(Path(npz_path).parent, int(sc.robots)))  # type: ignore[attr-defined]
    transitions = [(s.start_s, s.start_s + s.duration_s) for s in sc.transitions]  # type: ignore[attr-defined]
    diameter = float(sc.formation.effective_diameter_m)  # type: ignore[attr-defined]
    return plot_run(directory, scenario, arrays, transitions, diameter)


def agents_activity(workdir: Path, robots: int) -> dict[str, FloatArray]:
    """What each agent's separation layer did (``activity`` of ``agent<i>.json`` in
    ``workdir``) on one time grid: ``activity_time`` (A,), ``layer_shift_m`` and ``hold``
    (A, 1, N); robots without a file are zeros. Empty when no agent wrote one."""
    import json

    from zform.errors import InvalidReport
    from zform.runtime.report import Activity, read_agent_report

    series: dict[int, Activity] = {}
    for i in range(1, robots + 1):
        path = workdir / f"agent{i}.json"
        try:
            act = read_agent_report(json.loads(path.read_text()), str(path)).activity
        except (OSError, ValueError, InvalidReport):
            continue
        if act.t:
            series[i] = act
    if not series:
        return {}
    period = min(a.period_s for a in series.values())
    start = min(a.t[0] for a in series.values())
    end = max(a.t[-1] for a in series.values())
    grid = start + period * np.arange(math.floor((end - start) / period + 1e-6) + 1.0)
    shift = np.zeros((grid.size, 1, robots))
    hold = np.zeros((grid.size, 1, robots))
    for i, act in series.items():
        # A sample is taken at the first replan at or after its tick: it belongs to that tick.
        ticks = np.floor((np.asarray(act.t) - start) / period + 1e-6).astype(int)
        at = np.clip(ticks, 0, grid.size - 1)
        np.maximum.at(shift[:, 0, i - 1], at, np.asarray(act.layer_shift_m, dtype=float))
        np.maximum.at(hold[:, 0, i - 1], at, np.asarray(act.hold, dtype=float))
    return {"activity_time": grid, "layer_shift_m": shift, "hold": hold}
