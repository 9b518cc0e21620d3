"""The live status table of ``zform up`` (robots, roles, slots, what the world reports)."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.live import Live
from rich.table import Table

from zform.runtime.launcher import Launcher


def status_table(launcher: Launcher) -> Table:
    """One frame of the table: time, safety counts and drops, then a row per agent."""
    live = launcher.live
    table = Table(
        title=f"zform up — t = {live.time:6.2f} s  collisions {live.collisions}  "
        f"near misses {live.near_misses}  dropped {launcher.drops.total}"
    )
    for col in ("robot", "pid", "process", "role", "slot", "alive"):
        table.add_column(col)
    for name, proc in launcher.procs.items():
        if not name.startswith("agent"):
            continue
        rid = int(name[5:])
        state = "running" if proc.poll() is None else f"exited {proc.returncode}"
        table.add_row(
            str(rid),
            str(proc.pid),
            state,
            live.roles.get(rid, "-"),
            str(live.slots.get(rid, "-")),
            "yes" if rid in live.alive else "no",
        )
    return table


def live_table(launcher: Launcher, *, quiet: bool, console: Console) -> dict[str, Any]:
    """Run the launcher, refreshing the table a few times a second; returns the report."""
    if quiet or not console.is_terminal:
        return launcher.run()
    first = status_table(launcher)
    with Live(first, console=console, refresh_per_second=4, transient=False) as view:
        return launcher.run(on_tick=lambda lch: view.update(status_table(lch)))
