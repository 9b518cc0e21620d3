"""The deterministic in-process team simulator.

Runs T trials of a scenario at once: one :class:`~zform.team.world_core.WorldBatch` with all
T x N vehicles, one :class:`~zform.team.agent_core.AgentBatch` with all T x N robots, and a
:class:`~zform.sim.bus.MemoryBus` between them, at the paper's rates (physics 1 kHz, mocap
150 Hz, commands 50 Hz, planning 40 Hz; Sect. V). Trial k's randomness (initial corners,
mocap noise, message faults) comes from its own seed, so a trial's result does not depend
on the batch it ran in.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from zform.recording.recorder import TeamRecorder
from zform.recording.spec import RecordingSpec
from zform.scenario import Scenario
from zform.sim.bus import MemoryBus, TrialStreams
from zform.sim.handshake import HandshakeMonitor
from zform.team.agent_core import AgentBatch, virtual_leader_broadcast
from zform.team.broadcast import NeighbourView, PlanBroadcast, heard_senders
from zform.team.hazard import Obstacles, unpiloted_obstacles
from zform.team.outcome import TrialResult
from zform.team.progress import CONVERGED_TOLERANCE_M, ShapeProgress
from zform.team.schedule import ShapeSchedule, build_group_trajectory
from zform.team.setup import agent_config, initial_slots
from zform.team.world_core import FailsafeConfig, WorldBatch
from zform.vehicle.params_file import load_vehicle
from zform.vehicle.safety import SafetyMonitor

FloatArray = NDArray[np.float64]

__all__ = ["CONVERGED_TOLERANCE_M", "Recording", "run_trials"]

RECORD_HZ = 20.0


@dataclass
class Recording:
    """Time series of the first few trials, for plots (Fig. 5 and Fig. 6 of the paper)."""

    time: list[float] = field(default_factory=list)
    positions: list[FloatArray] = field(default_factory=list)  # each (R, N, 3), m
    desired: list[FloatArray] = field(default_factory=list)  # each (R, N, 4): g + q_i
    reference: list[FloatArray] = field(default_factory=list)  # each (4,): g(t)
    transitions: list[tuple[float, float]] = field(default_factory=list)
    # The separation layer and the holds at ACTIVITY_HZ (team.separation.ActivityLog):
    # activity_time (A,), layer_shift_m and hold (A, R, N).
    activity: dict[str, FloatArray] = field(default_factory=dict)

    def arrays(self) -> dict[str, FloatArray]:
        return {
            "time": np.asarray(self.time),
            "positions": np.asarray(self.positions),
            "desired": np.asarray(self.desired),
            "reference": np.asarray(self.reference),
            **self.activity,
        }


def run_batch(
    scenario: Scenario,
    seeds: list[int],
    *,
    record: int = 0,
    on_progress: Callable[[float], None] | None = None,
    mcap: RecordingSpec | None = None,
) -> tuple[list[TrialResult], Recording]:
    """Simulate one trial per seed, all at once. Returns per-trial results and a recording of
    the first ``record`` trials; ``mcap`` records the first trials to MCAP or serves the
    first one live (zform.recording), reading the batch and changing nothing in it."""
    vehicle = load_vehicle(scenario.vehicle_file)
    cfg = agent_config(scenario, vehicle)
    schedule = ShapeSchedule.from_scenario(scenario)
    traj = build_group_trajectory(scenario)
    trials = len(seeds)
    n = scenario.robots
    rates = scenario.rates
    dt = 1.0 / rates.physics_hz
    streams = TrialStreams(seeds)

    slots = np.stack([initial_slots(scenario, s) for s in seeds])  # (T, N)
    g0 = traj.evaluate(0.0)
    offsets0 = schedule.to_world(schedule.offsets[0][slots], 0.0)  # (T, N, 4), world axes
    positions0 = (g0[None, None, :3] + offsets0[..., :3]).reshape(-1, 3)
    yaw0 = np.full(trials * n, g0[3])
    world = WorldBatch(
        vehicle,
        positions0,
        yaw0,
        dt=dt,
        failsafe=FailsafeConfig(command_timeout_s=scenario.control.command_timeout_s),
    )
    robot_ids = np.tile(np.arange(1, n + 1), trials)
    agents = AgentBatch(cfg, schedule, traj, robot_ids, positions0, slots.reshape(-1), n + 1)
    bus = MemoryBus(
        trials,
        n,
        cfg.order,
        1.0 / rates.plan_hz,
        loss=scenario.network.loss,
        delay_s=scenario.network.delay_ms / 1000.0,
        jitter_s=scenario.network.jitter_ms / 1000.0,
        burst_messages=scenario.network.burst_messages,
        streams=streams,
    )
    safety = SafetyMonitor(
        trials,
        n,
        physical_diameter_m=vehicle.physical_diameter_m,
        effective_diameter_m=scenario.formation.effective_diameter_m,
        downwash_radius_m=vehicle.downwash_radius_m,
        downwash_half_height_m=vehicle.downwash_half_height_m,
    )
    mocap_cfg = scenario.mocap
    rec = Recording(
        transitions=[(s.start_s, s.start_s + s.duration_s) for s in scenario.transitions]
    )
    record = min(record, trials)

    steps = round(scenario.duration_s / dt)
    mocap_every = rates.physics_hz / rates.mocap_hz
    plan_every = round(rates.physics_hz / rates.plan_hz)
    command_every = round(rates.physics_hz / rates.command_hz)
    record_every = round(rates.physics_hz / RECORD_HZ)
    next_mocap = 0.0
    plan_seq = 0
    sq_err = np.zeros((trials, 3))
    err_samples = 0
    sending = np.ones((trials, n + 1), dtype=bool)
    sending[:, 0] = scenario.leader == "virtual"  # a robot-led team has no virtual leader
    handshakes = HandshakeMonitor(trials, n)
    progress = ShapeProgress(schedule, traj, scenario.duration_s, trials)
    everyone = np.ones((trials, n), dtype=bool)
    tape = _Tape.open(mcap, scenario, seeds, cfg.stale_s, cfg.horizon_s)
    for k in range(steps + 1):
        t = k * dt
        if k >= next_mocap:
            next_mocap += mocap_every
            st = world.state
            noise = streams.normal("mocap", (n, 4)).reshape(-1, 4)
            pos = st.position + mocap_cfg.position_noise_m * noise[:, :3]
            att = _yaw_perturbed(st.attitude, mocap_cfg.yaw_noise_rad * noise[:, 3])
            agents.on_pose(t, pos, att)
            if tape is not None:
                tape.poses(t, pos, att)
        if k % plan_every == 0:
            view = bus.deliver() if k > 0 else None
            if view is None:
                out = agents.broadcast()
            else:
                before = agents.trade
                obstacles = _obstacles(view, robot_ids, world, trials, n)
                out = agents.plan(t, view, obstacles.flying_dead, obstacles.position)
                handshakes.update(t, before, agents.trade)
            leader = virtual_leader_broadcast(traj, agents.solver, t, plan_seq, (trials, 1))
            msgs = _concat_senders(leader, out.reshaped((trials, n)))
            bus.publish(msgs, sending)
            plan_seq += 1
            if tape is not None:
                tape.plans(t, traj.evaluate(t), out, schedule.to_world(agents.shape_point, t), view)
            if t >= 0.0:
                gt = traj.evaluate(t)
                desired = gt[None, :] + schedule.to_world(agents.shape_point, t)  # (T*N, 4)
                actual = world.state.position.reshape(trials, n, 3)
                des = desired.reshape(trials, n, 4)[..., :3]
                # Shape error: the formation's shape, independent of where the group is
                # (centroid-relative), per axis.
                e = (actual - actual.mean(axis=1, keepdims=True)) - (
                    des - des.mean(axis=1, keepdims=True)
                )
                sq_err += np.mean(e**2, axis=1)
                err_samples += 1
                progress.update(
                    t,
                    actual,
                    agents.slot.reshape(trials, n),
                    everyone,
                    des.reshape(trials, n, 3) - gt[None, None, :3],
                )
        if k % command_every == 0:
            world.apply(agents.command(t))
        if record and k % record_every == 0:
            gt = traj.evaluate(t)
            rec.time.append(t)
            rec.positions.append(world.state.position.reshape(trials, n, 3)[:record].copy())
            rec.desired.append(
                (gt[None, :] + schedule.to_world(agents.shape_point, t))
                .reshape(trials, n, 4)[:record]
                .copy()
            )
            rec.reference.append(gt.copy())
        safety.update(world.state.position.reshape(trials, n, 3))
        world.step()
        if on_progress is not None and k % 500 == 0:
            on_progress(k / steps)
    if tape is not None:
        tape.close()

    # Final shape error: each robot against its final slot, centroid-relative.
    final_offsets = schedule.offsets[-1]
    slot = agents.slot.reshape(trials, n)
    goal = np.where(
        (slot >= 0)[..., None],
        final_offsets[np.clip(slot, 0, None)][..., :3],
        agents.shape_point.reshape(trials, n, 4)[..., :3],
    )
    goal = schedule.to_world(goal, scenario.duration_s)  # the shape as the world sees it
    actual = world.state.position.reshape(trials, n, 3)
    e = (actual - actual.mean(axis=1, keepdims=True)) - (goal - goal.mean(axis=1, keepdims=True))
    final_err = np.max(np.linalg.norm(e, axis=-1), axis=1)
    permutation_ok = np.array([sorted(row.tolist()) == list(range(n)) for row in slot])
    rms_axis = np.sqrt(sq_err / max(err_samples, 1))
    rms = np.sqrt(np.sum(sq_err, axis=1) / max(err_samples, 1))
    summary = safety.summary()
    swaps = agents.trades_completed.reshape(trials, n).sum(axis=1) // 2
    hs = handshakes.counts()
    converged = progress.converged() & permutation_ok
    to_shape = progress.time_to_shape_s()
    sc = agents.safety
    per_trial = lambda a: a.reshape(trials, n)  # noqa: E731
    # world.step ran steps + 1 ticks per vehicle.
    saturated_ticks = per_trial(world.saturation[:, 0]).sum(axis=1)
    at_max_ticks = per_trial(world.saturation[:, 3]).sum(axis=1)
    longest_saturation = per_trial(world.saturation[:, 2]).max(axis=1)
    results = [
        TrialResult(
            seed=int(seeds[i]),
            collisions=int(summary.collisions[i]),
            near_misses=int(summary.near_misses[i]),
            min_separation_m=float(summary.min_separation_m[i]),
            final_shape_error_m=float(final_err[i]),
            rms_shape_error_m=float(rms[i]),
            rms_shape_error_axis_m=[float(x) for x in rms_axis[i]],
            swaps=int(swaps[i]),
            converged=bool(converged[i]),
            time_to_shape_s=[float(v) if math.isfinite(v) else None for v in to_shape[i]],
            max_tracking_error_m=float(progress.max_tracking_m[i]),
            rms_tracking_error_m=float(progress.rms_tracking_m[i]),
            safety_interventions=int(per_trial(sc.interventions)[i].sum()),
            safety_filtered_s=float(per_trial(sc.filtered_s)[i].sum()),
            safety_max_change_mps2=float(per_trial(sc.max_change_mps2)[i].max()),
            safety_max_shift_m=float(per_trial(sc.max_shift_m)[i].max()),
            stale_information=int(per_trial(sc.stale)[i].sum()),
            mispredicted_plans=int(per_trial(sc.mispredicted)[i].sum()),
            max_prediction_error_m=float(per_trial(sc.max_prediction_error_m)[i].max()),
            off_plan=int(per_trial(sc.off_plan)[i].sum()),
            max_off_plan_m=float(per_trial(sc.max_off_plan_m)[i].max()),
            future_stamps=int(per_trial(sc.future_stamps)[i].sum()),
            permutation_violations=int(hs.permutation_violations[i]),
            owner_conflicts=int(hs.owner_conflicts[i]),
            aborted_handshakes=int(hs.aborted[i]),
            reclaimed_slots=int(hs.reclaimed[i]),
            stuck_handshakes=int(hs.stuck[i]),
            unfinished_handshakes=int(hs.unfinished[i]),
            longest_handshake_s=float(hs.longest_s[i]),
            saturated_fraction=float(saturated_ticks[i]) / (n * (steps + 1)),
            saturated_at_max_fraction=float(at_max_ticks[i]) / (n * (steps + 1)),
            longest_saturation_s=float(longest_saturation[i]) * dt,
        )
        for i in range(trials)
    ]
    if record:
        activity = agents.activity.arrays(slice(0, record * n))
        for key in ("layer_shift_m", "hold"):
            activity[key] = activity[key].reshape(-1, record, n)
        rec.activity = activity
    return results, rec


def _yaw_perturbed(attitude: FloatArray, dyaw: FloatArray) -> FloatArray:
    """Left-multiply by a small rotation about world z (mocap heading noise)."""
    c, s = np.cos(dyaw / 2.0), np.sin(dyaw / 2.0)
    w, x, y, z = attitude[:, 0], attitude[:, 1], attitude[:, 2], attitude[:, 3]
    return np.stack([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w], axis=1)


def _concat_senders(leader: PlanBroadcast, robots: PlanBroadcast) -> PlanBroadcast:
    out = {}
    for name in leader.__dataclass_fields__:
        out[name] = np.concatenate([getattr(leader, name), getattr(robots, name)], axis=1)
    return PlanBroadcast(**out)


# --------------------------------------------------------------------------- Monte Carlo


_Job = tuple[Scenario, list[int], int, RecordingSpec | None]


def _worker(args: _Job) -> tuple[list[TrialResult], Recording]:
    scenario, seeds, record, mcap = args
    return run_batch(scenario, seeds, record=record, mcap=mcap)


def _indexed_worker(
    job: tuple[int, _Job],
) -> tuple[int, tuple[list[TrialResult], Recording]]:
    index, args = job
    # The pool already runs one batch per core: a BLAS that also threads its large products
    # puts two spinning threads on each core and slows every batch down.
    with threadpool_limits(limits=1, user_api="blas"):
        return index, _worker(args)


def run_trials(
    scenario: Scenario,
    trials: int,
    seed: int,
    *,
    workers: int = 2,
    record: int = 10,
    chunk: int = 250,
    on_progress: Callable[[int, int], None] | None = None,
    mcap: RecordingSpec | None = None,
) -> tuple[list[TrialResult], Recording, float]:
    """Run ``trials`` trials with seeds seed, seed+1, ...; returns results, recording, wall time.

    Trials are cut into chunks (each one vectorised batch) spread over ``workers`` processes;
    the first chunk also records its first ``record`` trials for the plots, and the first
    trials of ``mcap`` to MCAP (it is at least that many trials long).
    """
    start = time.perf_counter()
    seeds = [seed + i for i in range(trials)]
    size = max(1, min(chunk, math.ceil(trials / max(1, 2 * workers))))
    if mcap is not None:
        size = max(size, mcap.count(trials))
    chunks = [seeds[i : i + size] for i in range(0, trials, size)]
    by_index: dict[int, list[TrialResult]] = {}
    rec = Recording()
    done = 0
    if workers <= 1 or len(chunks) == 1:
        for i, c in enumerate(chunks):
            res, r = run_batch(
                scenario, c, record=record if i == 0 else 0, mcap=mcap if i == 0 else None
            )
            if i == 0:
                rec = r
            by_index[i] = res
            done += len(c)
            if on_progress:
                on_progress(done, trials)
    else:
        import multiprocessing as mp

        jobs: list[tuple[int, _Job]] = [
            (i, (scenario, c, record if i == 0 else 0, mcap if i == 0 else None))
            for i, c in enumerate(chunks)
        ]
        # A Pool, not a ProcessPoolExecutor: leaving its block on an exception (SIGTERM made
        # SystemExit, Ctrl-C) terminates the workers instead of running the queued chunks.
        with mp.get_context("fork").Pool(processes=workers) as pool:
            for i, (res, r) in pool.imap_unordered(_indexed_worker, jobs):
                if i == 0:
                    rec = r
                by_index[i] = res
                done += len(chunks[i])
                if on_progress:
                    on_progress(done, trials)
    results = [r for i in sorted(by_index) for r in by_index[i]]
    return results, rec, time.perf_counter() - start


def _obstacles(
    view: NeighbourView, robot_ids: NDArray[np.int64], world: WorldBatch, trials: int, n: int
) -> Obstacles:
    """The robots' obstacles (zform.team.hazard) from the world's failsafe state, as the
    world process reports it: every receiver of a trial hears of every vehicle of it."""
    if not np.any(world.failsafe):  # the usual case: every vehicle piloted, none landed
        return unpiloted_obstacles(view, robot_ids)
    senders = np.zeros((trials, n + 1), dtype=bool)
    senders[:, 1:] = (world.failsafe != 0).reshape(trials, n) & ~world.landed.reshape(trials, n)
    unpiloted = np.repeat(senders, n, axis=0)
    at = np.full((trials, n + 1, 3), np.nan)
    at[:, 1:] = world.state.position.reshape(trials, n, 3)
    landed = np.zeros((trials, n + 1), dtype=bool)
    landed[:, 1:] = world.landed.reshape(trials, n)
    return unpiloted_obstacles(
        view, robot_ids, unpiloted, np.repeat(at, n, axis=0), np.repeat(landed, n, axis=0)
    )


class _Tape:
    """The simulator's side of a recording: the first trials of a batch, fed to recorders.

    Reads the batch's arrays and copies what it logs; the simulation never reads back.
    """

    NEIGHBOURS_EVERY = 4  # plan ticks: /robot_<id>/neighbours at 10 Hz

    def __init__(
        self,
        recorders: list[TeamRecorder],
        n: int,
        stale_s: float,
        realtime: bool,
    ) -> None:
        self.recorders = recorders
        self.n = n
        self.ids = list(range(1, n + 1))
        self.stale_s = stale_s
        self.realtime = realtime
        self._wall0: float | None = None
        self._ticks = 0

    @classmethod
    def open(
        cls,
        spec: RecordingSpec | None,
        scenario: Scenario,
        seeds: list[int],
        stale_s: float,
        horizon_s: float,
    ) -> _Tape | None:
        if spec is None:
            return None
        transitions = [(s.start_s, s.shape) for s in scenario.transitions]
        recorders = []
        for k in range(spec.count(len(seeds))):
            meta = {"source": "zform sim", "scenario": scenario.name, "seed": str(seeds[k])}
            recorders.append(
                spec.open(
                    k,
                    range(1, scenario.robots + 1),
                    d_r_m=scenario.formation.effective_diameter_m,
                    horizon_s=horizon_s,
                    transitions=transitions,
                    metadata=meta,
                )
            )
        return cls(recorders, scenario.robots, stale_s, spec.realtime)

    def poses(self, t: float, pos: FloatArray, att: FloatArray) -> None:
        if self.realtime:
            self._pace(t)
        n = self.n
        for r, rec in enumerate(self.recorders):
            rec.poses(t, self.ids, pos[r * n : (r + 1) * n], att[r * n : (r + 1) * n])

    def plans(
        self,
        t: float,
        reference: FloatArray,
        out: PlanBroadcast,
        offsets: FloatArray,
        view: NeighbourView | None,
    ) -> None:
        """``offsets``: every robot's shape point in world axes (g + offset: its desired
        position)."""
        n = self.n
        self._ticks += 1
        heard = None
        if view is not None and self._ticks % self.NEIGHBOURS_EVERY == 1:
            heard = heard_senders(view, t, self.stale_s)
        for r, rec in enumerate(self.recorders):
            rec.reference(reference)
            for i in range(n):
                row = r * n + i
                rid = i + 1
                rec.desired(t, rid, reference + offsets[row])
                rec.plan(
                    float(out.t0[row]),
                    rid,
                    out.coefficients[row],
                    slot=int(out.slot[row]),
                    role=int(out.role[row]),
                    hold=int(out.hold[row]),
                    trade_phase=int(out.trade_phase[row]),
                )
                if heard is not None:
                    senders = np.nonzero(heard[row])[0]
                    rec.neighbours(t, rid, [int(k) for k in senders if k != rid])

    def _pace(self, t: float) -> None:
        now = time.perf_counter()
        if self._wall0 is None:
            self._wall0 = now - t
        ahead = self._wall0 + t - now
        if ahead > 0:
            time.sleep(ahead)

    def close(self) -> None:
        for rec in self.recorders:
            rec.close()
