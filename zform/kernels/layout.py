"""How the kernels' packed arguments are laid out; importable without numba."""

from __future__ import annotations

# The ``params`` array of zform.kernels.separation.check (packed by zform.team.separation).
GAIN, SEPARATION, TRACKING, DEVIATION, CLOCK, WALL_MARGIN, TOLERANCE = range(7)
BOX_MIN = 7  # x, y, z at 7, 8, 9
BOX_MAX = 10  # x, y, z at 10, 11, 12
SEPARATION_PARAMS = 13

# The ``params`` array of zform.kernels.separation.monitor (packed by zform.team.separation).
MONITOR_MAX_AGE, MONITOR_CLOCK, MONITOR_PERIOD, MONITOR_TRACKING, MONITOR_DEVIATION = range(5)
MONITOR_HORIZON = 5
MONITOR_PARAMS = 6

# The ``kind`` of zform.kernels.schedule.advance: zform.shapes.Progress as a number.
PROGRESS_LINEAR, PROGRESS_CONSTANT_SNAP = 0, 1

# Phases of the trade handshake (zform.assignment, broadcast as small integers).
IDLE, PROPOSING, ACCEPTING, COMMITTED = range(4)

# Rows of the packed integer trade state of zform.kernels.trade (zform.assignment.TradeState).
(
    TRADE_SLOT,
    TRADE_PHASE,
    TRADE_PARTNER,
    TRADE_EPOCH,
    TRADE_GIVE,
    TRADE_TAKE,
    TRADE_TRADES,
    TRADE_PROPOSALS,
) = range(8)
TRADE_FIELDS = 8

# The ``params`` array of zform.kernels.trade.exchange (packed by zform.team.agent_core).
EXCHANGE_TIMEOUT, EXCHANGE_PERIOD, EXCHANGE_OFF_GOAL, EXCHANGE_HOLD_AGE = range(4)
EXCHANGE_PARAMS = 4

# The ``params`` array of zform.kernels.confidence.gate (packed by zform.team.agent_core).
(
    GATE_HAZARD_RADIUS,
    GATE_STALE,
    GATE_RANGE,
    GATE_PERIOD,
    GATE_LATE_TOLERANCE,
    GATE_RELEASE,
    GATE_LEADER_FLOOR,
    GATE_DISTANCE_POLICY,
    GATE_ROBOT_LEADER,
    GATE_MAX_HOLD_HOPS,
    GATE_HOLD_WAITING,
    GATE_DISTANCE_FLOOR,
) = range(12)
GATE_PARAMS = 12
GATE_BAD_DISTANCE = 1  # gate's return: a weighed sender at a non-finite distance

# Role codes of a plan broadcast (zform.team.broadcast), as the kernels compare them.
ROLE_VIRTUAL, ROLE_LEADER, ROLE_FOLLOWER = range(3)
