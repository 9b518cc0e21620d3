"""Measurement tooling: the benchmarks, the fuzzer, the transport floor and the RotorPy
cross-check.

It ships because ``zform bench`` and ``zform fuzz`` are commands, and only those commands
import it: the numerical core, the team logic, the simulator and the agent and world
processes never do (tests/test_layering.py).

- :mod:`zform.tooling.bench`: ``zform bench NAME`` (the registry, the tables) and the
  planner, physics, simulator and Study 1 benchmarks;
- :mod:`zform.tooling.faults`: ``zform bench faults`` and ``faults-scenarios``;
- :mod:`zform.tooling.runtime_bench`: the multi-process benchmarks (runtime, failover,
  scoped, floor);
- :mod:`zform.tooling.floor`: the transport floor (the team's messages with nothing else);
- :mod:`zform.tooling.fuzz`: hostile messages at a live team (``zform fuzz``);
- :mod:`zform.tooling.rotorpy_check`: zform's physics against RotorPy.
"""
