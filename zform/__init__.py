"""zform: decentralized formation control with variable shapes for aerial robots.

Implements Turpin, Michael & Kumar, "Decentralized Formation Control with Variable
Shapes for Aerial Robots", ICRA 2012, with the corrections described in docs/model.md.

Layout
------
- ``zform.polynomials``, ``zform.planner``, ``zform.trajectory``, ``zform.shapes``,
  ``zform.confidence``, ``zform.assignment``, ``zform.consensus``: the pure formation
  math (no I/O, no clock).
- ``zform.vehicle``: quadrotor rigid-body physics, onboard attitude firmware, mocap, safety.
- ``zform.control``: agent-side state estimation and SE(3) position control.
- ``zform.team``: the agent and world logic shared by the simulator and the processes.
- ``zform.sim``: the deterministic in-process team simulator (in-memory bus).
- ``zform.runtime``: the Zenoh adapter, key expressions, message schema, processes.
- ``zform.cli``: the typer command line, reports, plots and benchmarks.
"""

__version__ = "0.1.0"
