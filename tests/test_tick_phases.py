"""The agents' frame-driven loop schedule: 50 Hz commands and 40 Hz replans from 150 Hz mocap,
each robot offset by whole frames so that the team's work spreads over the frames."""

from __future__ import annotations

import itertools
import math

import pytest

from zform.runtime.agent_process import EPS_S, frame_phase_s, next_tick_s

MOCAP_HZ = 150.0


def _fired_frames(robot_id: int, rate_hz: float, seconds: float) -> list[int]:
    """Frames on which the agent's check (agent_process._on_pose) starts the loop's work."""
    phase = frame_phase_s(robot_id, rate_hz, MOCAP_HZ)
    due = phase
    fired = []
    for frame in range(round(seconds * MOCAP_HZ)):
        t = frame / MOCAP_HZ
        if t + EPS_S >= due:
            fired.append(frame)
            due = next_tick_s(t, rate_hz, phase)
    return fired


def test_phases_are_whole_frames_within_one_period() -> None:
    for rate in (40.0, 50.0):
        phases = [frame_phase_s(i, rate, MOCAP_HZ) for i in range(1, 8)]
        assert phases[:4] == pytest.approx([0.0, 1 / MOCAP_HZ, 2 / MOCAP_HZ, 0.0])
        assert max(phases) < 1.0 / rate
    assert frame_phase_s(5, 150.0, MOCAP_HZ) == 0.0  # one frame per period: no offset


@pytest.mark.parametrize("rate", [40.0, 50.0])
def test_every_robot_keeps_the_rate_and_the_team_spreads_over_frames(rate: float) -> None:
    seconds = 4.0
    fired = {i: _fired_frames(i, rate, seconds) for i in (1, 2, 3)}
    for frames in fired.values():
        # The rate is kept (no tick skipped or doubled) ...
        assert len(frames) == pytest.approx(seconds * rate, abs=1)
        # ... and no two starts are more than a period plus one frame apart.
        gaps = [b - a for a, b in itertools.pairwise(frames)]
        assert max(gaps) <= math.ceil(MOCAP_HZ / rate) + 1
    # Robots 1, 2, 3 never start on the same frame: the team's work is spread out.
    assert not set(fired[1]) & set(fired[2])
    assert not set(fired[2]) & set(fired[3])
    assert not set(fired[1]) & set(fired[3])


@pytest.mark.parametrize(
    ("lockstep", "aligned", "phase_frames"),
    [(False, False, 1), (False, True, 0), (True, False, 0)],
)
def test_an_agent_staggers_its_replans_in_realtime_only(
    lockstep: bool, aligned: bool, phase_frames: int
) -> None:
    """Robot 2 replans one mocap frame after the ticks in realtime, on them in lockstep (as
    `zform sim`) or with aligned replans; it reports the phase it used."""
    from zform.runtime.agent_process import AgentProcess
    from zform.runtime.settings import AgentSettings
    from zform.runtime.transport import TransportConfig
    from zform.scenario_file import load_scenario

    scenario = load_scenario("square-to-line")
    agent = AgentProcess(
        scenario,
        2,
        TransportConfig(swarm="phase-test", connect=("tcp/127.0.0.1:9",)),
        lockstep=lockstep,
        settings=AgentSettings(aligned_replans=aligned),
    )
    expected = phase_frames / scenario.rates.mocap_hz
    assert agent.stats.replan_phase_s == pytest.approx(expected)
    assert agent.report().replan_phase_s == pytest.approx(expected)
