"""Safety holds near a dead robot still in the air (AgentBatch.plan, zform.team.agent_core).

A robot within the hazard radius of a dead, flying vehicle freezes its shape point; the hold
spreads to robots near a holding one and ends when the vehicle has landed or is out of the
radius. Where the vehicle is comes from the world's mocap when given, else from its last
broadcast. The team here is leader-follow's V (spacing 1.2 m): robots 2 and 3 are 1.2 m
from robot 1, robot 4 is 1.2 m behind robot 3 and 2.4 m from robot 1.
"""

from __future__ import annotations

import numpy as np
import pytest

from zform.scenario_file import load_scenario
from zform.team.agent_core import AgentBatch
from zform.team.broadcast import NeighbourView, PlanBroadcast
from zform.team.hazard import unpiloted_obstacles
from zform.team.schedule import ShapeSchedule, build_group_trajectory
from zform.team.setup import agent_config, initial_slots
from zform.vehicle.params_file import load_vehicle

DEAD = 1  # robot 1 (the leader) is dead


@pytest.fixture
def team() -> tuple[AgentBatch, PlanBroadcast]:
    """Robots 2..4 of leader-follow in one batch, and every robot's first broadcast."""
    sc = load_scenario("leader-follow")
    cfg = agent_config(sc, load_vehicle(sc.vehicle_file))
    schedule = ShapeSchedule.from_scenario(sc)
    traj = build_group_trajectory(sc)
    slots = initial_slots(sc, 0)
    g0 = traj.evaluate(0.0)
    positions = g0[None, :3] + schedule.offsets[0, slots, :3]
    everyone = AgentBatch(cfg, schedule, traj, np.arange(1, 5), positions, slots, sc.robots + 1)
    robots = AgentBatch(
        cfg, schedule, traj, np.arange(2, 5), positions[1:], slots[1:], sc.robots + 1
    )
    return robots, everyone.broadcast()


def _view(sent: PlanBroadcast, receivers: int) -> NeighbourView:
    """Every receiver holds every robot's broadcast; the dead robot is not alive."""
    k = sent.batch_shape[0] + 1
    latest = PlanBroadcast.empty((receivers, k), sent.coefficients.shape[-1] - 1)
    for r in range(receivers):
        latest.put((np.full(k - 1, r), np.arange(1, k)), sent)
    valid = np.ones((receivers, k), dtype=bool)
    valid[:, 0] = False  # a robot-led team has no virtual leader
    alive = valid.copy()
    alive[:, DEAD] = False
    return NeighbourView(latest=latest, valid=valid, alive=alive)


def _flying_dead(receivers: int, k: int = 5) -> np.ndarray:
    out = np.zeros((receivers, k), dtype=bool)
    out[:, DEAD] = True
    return out


def test_robots_next_to_a_flying_dead_robot_hold_and_the_hold_spreads(team):
    robots, sent = team
    robots.plan(0.5, _view(sent, 3), _flying_dead(3))
    # Robots 2 and 3 are 1.2 m from robot 1: level 1. Robot 4 is 2.4 m away but 1.2 m from
    # robot 3, which broadcast no hold yet: it holds once it hears robot 3's hold.
    assert robots.hold_level.tolist() == [1, 1, 0]
    relayed = robots.broadcast()
    sent2 = sent.copy()
    sent2.put(np.arange(1, 4), relayed)
    robots.plan(0.525, _view(sent2, 3), _flying_dead(3))
    assert robots.hold_level.tolist() == [1, 1, 2]


def test_no_hold_once_the_dead_robot_has_landed(team):
    robots, sent = team
    robots.plan(0.5, _view(sent, 3), np.zeros((3, 5), dtype=bool))
    assert robots.hold_level.tolist() == [0, 0, 0]


def test_the_hold_follows_the_vehicle_where_the_world_sees_it(team):
    robots, sent = team
    where = sent.position[DEAD - 1]
    # Far below its last broadcast (descending): out of everyone's radius, no hold.
    fallen = np.full((3, 5, 3), np.nan)
    fallen[:, DEAD] = where - np.array([0.0, 0.0, 1.5])
    robots.plan(0.5, _view(sent, 3), _flying_dead(3), fallen)
    assert robots.hold_level.tolist() == [0, 0, 0]
    # Drifted next to robot 4, far from where it last broadcast: robot 4 holds.
    drifted = np.full((3, 5, 3), np.nan)
    drifted[:, DEAD] = sent.position[3] + np.array([0.5, 0.0, 0.0])
    robots.plan(0.525, _view(sent, 3), _flying_dead(3), drifted)
    assert robots.hold_level[2] == 1


def test_unknown_positions_fall_back_to_the_last_broadcast(team):
    robots, sent = team
    unknown = np.full((3, 5, 3), np.nan)
    robots.plan(0.5, _view(sent, 3), _flying_dead(3), unknown)
    assert robots.hold_level.tolist() == [1, 1, 0]


def test_a_holding_robot_freezes_its_shape_point_through_a_shape_change(team):
    robots, sent = team
    sc = load_scenario("leader-follow")
    start = sc.transitions[0].start_s
    before = robots.shape_point.copy()
    robots.plan(start + 1.0, _view(sent, 3), _flying_dead(3))
    held = robots.hold_level > 0
    assert held.tolist() == [True, True, False]
    # The free robot moved toward the line; the held ones stayed where they were (relative
    # to the group reference), though the transition is under way.
    assert np.linalg.norm(robots.shape_point[2] - before[2]) > 0.1
    np.testing.assert_allclose(
        robots.shape_point[held], robots.broadcast().goal_point[held], atol=1e-12
    )


# ------------------------------------------------------------------ the world's measure of it
def test_the_world_measures_a_holding_robot_against_where_its_schedule_is() -> None:
    """In a shape change the world's desired point of a robot is its broadcast point moved on
    by eq. (8); a holding robot's broadcast point is frozen, and the world must not follow it:
    the shape error counts how far the hold has left it behind."""
    from dataclasses import replace

    from zform.runtime.messages import PlanMessage
    from zform.runtime.transport import TransportConfig
    from zform.runtime.world_process import WorldProcess
    from zform.tooling.fuzz import valid_message

    sc = load_scenario("leader-follow")
    world = WorldProcess(sc, TransportConfig(swarm="hazard-test"))
    sched = world.schedule
    start = sc.transitions[0].start_s  # V -> line, 4 s
    slot = 3
    v_point, line_point = sched.offsets[0, slot], sched.offsets[1, slot]
    base = valid_message("plan", 4)
    assert isinstance(base, PlanMessage)

    def plan(t0: float, point: np.ndarray, goal: np.ndarray, hold: int) -> PlanMessage:
        return replace(base, t0=t0, slot=slot, shape_point=point, goal_point=goal, hold=hold)

    g = world.trajectory.evaluate
    # Before the change: the V slot.
    world._plans = {4: plan(start - 0.5, v_point, v_point, 0)}
    des, _ = world._desired(start - 0.5)
    np.testing.assert_allclose(des[3], g(start - 0.5)[:3] + v_point[:3], atol=1e-12)
    # One second in, not holding: the broadcast point moved on toward the line slot.
    q1 = sched.advance(v_point, line_point, start, start + 1.0)
    world._plans = {4: plan(start + 1.0, q1, line_point, 0)}
    des, _ = world._desired(start + 1.0)
    np.testing.assert_allclose(des[3], g(start + 1.0)[:3] + q1[:3], atol=1e-12)
    # Then it holds for a second, broadcasting its frozen point as its goal.
    world._plans = {4: plan(start + 2.0, q1, q1, 1)}
    des, _ = world._desired(start + 2.0)
    q2 = sched.advance(q1, line_point, start + 1.0, start + 2.0)
    np.testing.assert_allclose(des[3], g(start + 2.0)[:3] + q2[:3], atol=1e-12)
    assert np.linalg.norm(q2[:3] - q1[:3]) > 0.5  # well away from the frozen point


# ------------------------------------------------------------------ the obstacles (team.hazard)
def _present(team) -> tuple[np.ndarray, NeighbourView]:
    """Robots 2-4 hold every robot's plan, and every robot is present."""
    robots, sent = team
    view = _view(sent, 3)
    view.alive[:] = view.valid
    return robots.robot_ids, view


def test_a_present_robot_piloted_is_no_obstacle_however_long_it_is_silent(team):
    ids, view = _present(team)
    assert not unpiloted_obstacles(view, ids).flying_dead.any()


def test_a_robot_gone_or_unpiloted_is_an_obstacle_until_it_lands(team):
    ids, view = _present(team)
    unpiloted = np.zeros((3, 5), dtype=bool)
    unpiloted[:, 3] = True  # robot 3's failsafe is on
    view.alive[:, DEAD] = False  # robot 1's agent is gone
    seen = np.full((3, 5, 3), np.nan)
    seen[:, 3] = [1.0, 2.0, 0.5]
    out = unpiloted_obstacles(view, ids, unpiloted, seen)
    # Robot 3 (row 1) is not its own obstacle; the virtual leader (sender 0) never is one.
    expected = np.zeros((3, 5), dtype=bool)
    expected[:, [DEAD, 3]] = True
    expected[1, 3] = False
    assert out.flying_dead.tolist() == expected.tolist()
    np.testing.assert_array_equal(out.position[0, 3], [1.0, 2.0, 0.5])
    assert np.isnan(out.position[:, DEAD]).all()  # not seen: its last broadcast stands in
    landed = np.zeros((3, 5), dtype=bool)
    landed[:, [DEAD, 3]] = True
    assert not unpiloted_obstacles(view, ids, unpiloted, seen, landed).flying_dead.any()


def test_a_robot_whose_plan_is_not_held_is_no_obstacle(team):
    ids, view = _present(team)
    view.alive[:, DEAD] = False
    view.valid[:, DEAD] = False
    assert not unpiloted_obstacles(view, ids).flying_dead.any()


def test_the_simulator_holds_robots_near_a_vehicle_its_failsafe_flies() -> None:
    """zform sim runs the classification from its world's failsafe: when robot 1's commands
    stop reaching its vehicle (its agent still broadcasting), the failsafe takes over after
    the command timeout and the robots near it hold, as the agent processes would."""
    from zform.sim import simulator

    sc = load_scenario("leader-follow")
    stop_s = 2.0
    apply = simulator.WorldBatch.apply
    seen: list[tuple[float, int]] = []
    classify = simulator._obstacles

    def apply_except_robot_1(world, command, mask=None):
        mask = np.ones(world.size, dtype=bool) if mask is None else mask.copy()
        mask[0] &= world.time < stop_s
        apply(world, command, mask)

    def counted(view, robot_ids, world, trials, n):
        out = classify(view, robot_ids, world, trials, n)
        seen.append((world.time, int(out.flying_dead.sum())))
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(simulator.WorldBatch, "apply", apply_except_robot_1)
        mp.setattr(simulator, "_obstacles", counted)
        _, rec = simulator.run_batch(sc, [0], record=1)
    timeout = sc.control.command_timeout_s
    assert all(k == 0 for t, k in seen if t < stop_s + timeout)
    assert max(k for t, k in seen) == 3  # robots 2-4 each hear of robot 1's failsafe
    hold = rec.activity["hold"]  # (A, 1, N)
    after = rec.activity["activity_time"] > stop_s + timeout
    assert hold[after][:, 0, 1:].max() >= 1  # a robot near it held
    assert hold[~after].max() == 0
