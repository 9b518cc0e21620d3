"""Which senders a robot treats as obstacles: robots whose vehicles fly with no agent piloting.

A robot that died, or whose agent stopped, leaves its vehicle in the air: the onboard failsafe
levels it, holds altitude, then descends where it stopped, across the paths of the others
(docs/runtime.md §6). :func:`unpiloted_obstacles` marks, for every receiver of a batch, the
senders that are such obstacles; :meth:`zform.team.agent_core.AgentBatch.plan` then holds the
robots near one. The agent process (from the world's status) and the simulator (from its
world's failsafe state) run the same classification.

A sender counts when its plan is held and either its presence is gone or the world reports its
vehicle unpiloted (failsafe on), and the world does not report it landed. Silence alone does
not count: on a lossy link a run of lost plans looks exactly like a stopped robot, and holding
for it puts robots off the common schedule for nothing (docs/runtime.md §6). A robot that
stops is reported unpiloted once its vehicle misses its commands for the command timeout; until
then its last plan, aged, is what the separation layer keeps clear of (docs/safety.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from zform.team.broadcast import NeighbourView

BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Obstacles:
    """The obstacles of one replan, batch (B, K).

    Attributes
    ----------
    flying_dead : senders whose vehicles fly unpiloted (dead, or failsafe on), not landed
    position : where each such vehicle is, m: the world's report, NaN where it gives none
        (the planner then takes the sender's last broadcast position)
    """

    flying_dead: BoolArray
    position: FloatArray


def unpiloted_obstacles(
    view: NeighbourView,
    robot_ids: IntArray,
    unpiloted: BoolArray | None = None,
    unpiloted_at: FloatArray | None = None,
    landed: BoolArray | None = None,
) -> Obstacles:
    """The obstacles of B receivers (ids ``robot_ids``) among K senders.

    ``unpiloted`` (B, K): vehicles the world reports in the air without a pilot;
    ``unpiloted_at`` (B, K, 3): where it saw each of them (NaN: unknown); ``landed`` (B, K):
    vehicles it reports landed. Sender 0 (the virtual leader) has no vehicle, and a receiver
    is never its own obstacle.
    """
    gone = ~view.alive
    if unpiloted is not None:
        gone = gone | unpiloted
    gone = view.valid & gone
    if landed is not None:
        gone &= ~landed
    gone[:, 0] = False
    gone[np.arange(len(robot_ids)), robot_ids] = False
    position = np.full((*gone.shape, 3), np.nan)
    if unpiloted_at is not None:
        position = np.where(gone[..., None], unpiloted_at, position)
    return Obstacles(flying_dead=gone, position=position)
