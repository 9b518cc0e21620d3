"""Recordings (zform.recording): read back with the ``mcap`` reader, against what was flown.

The simulator's recording of a trial is checked against the trial itself (its poses, its
results unchanged by recording); a ``zform up`` recording against the run's report; the live
view by a WebSocket client that subscribes to a pose channel.
"""

from __future__ import annotations

import base64
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from short_scenarios import short_study1
from testkit import assert_all_gone, run_launcher

from zform.recording.channels import (
    EventTracker,
    Level,
    min_separation_m,
    plan_polyline,
    shape_error_m,
)
from zform.recording.spec import RecordingSpec
from zform.runtime.launcher import Action, Launcher
from zform.runtime.report import parse_team_report
from zform.runtime.transport import free_tcp_port
from zform.scenario_file import load_scenario
from zform.sim.simulator import run_batch

SHORT = short_study1("rec-short", duration_s=3.0, change_at_s=0.5, change_for_s=2.0)
ROBOT_CHANNELS = {
    "pose": "foxglove.PoseInFrame",
    "desired": "foxglove.PoseInFrame",
    "plan": "foxglove.SceneUpdate",
    "state": None,  # JSON
    "neighbours": None,
}
TEAM_CHANNELS = {
    "/tf": "foxglove.FrameTransforms",
    "/team/reference": "foxglove.PoseInFrame",
    "/team/metrics": None,
    "/team/safety": "foxglove.SceneUpdate",
    "/events": "foxglove.Log",
}


def _scenario(tmp_path: Path, text: str = SHORT) -> Any:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return load_scenario(str(path))


def _read(path: Path) -> tuple[Any, dict[str, list[tuple[int, Any]]]]:
    """The summary and every message, decoded, by topic, in file order."""
    decoders = DecoderFactory()
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[decoders])
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.message_encoding == "json":
                value: Any = json.loads(message.data)
            else:
                decode = decoders.decoder_for(channel.message_encoding, schema)
                assert decode is not None, channel.topic
                value = decode(message.data)
            out[channel.topic].append((message.log_time, value))
    return summary, out


def _check_layout(summary: Any, messages: dict[str, list[tuple[int, Any]]], robots: int) -> None:
    """Every channel of every robot, with its schema, and monotonic time on each."""
    schemas = {c.topic: summary.schemas.get(c.schema_id) for c in summary.channels.values()}
    expected = dict(TEAM_CHANNELS)
    for rid in range(1, robots + 1):
        expected |= {f"/robot_{rid}/{k}": v for k, v in ROBOT_CHANNELS.items()}
    assert set(schemas) == set(expected)
    for topic, name in expected.items():
        schema = schemas[topic]
        if name is None:
            assert schema.encoding == "jsonschema", topic
        else:
            assert schema.name == name and schema.encoding == "protobuf", topic
    for topic, rows in messages.items():
        times = [t for t, _ in rows]
        assert times == sorted(times), f"{topic}: log times go back"


# ----------------------------------------------------------------------- pure parts
def test_plan_polyline_samples_the_plan_over_its_horizon() -> None:
    rng = np.random.default_rng(3)
    c = rng.normal(size=(4, 11))
    line = plan_polyline(c, 1.0, points=6)
    tau = np.linspace(0.0, 1.0, 6)
    for axis in range(3):
        ref = np.polynomial.polynomial.polyval(tau, c[axis])
        np.testing.assert_allclose(line[:, axis], ref, rtol=1e-12, atol=1e-12)


def test_team_figures() -> None:
    actual = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 2.0, 1.0]])
    # The same shape elsewhere: no shape error.
    elsewhere = actual + np.array([5.0, -3.0, 2.0])
    assert shape_error_m(actual, elsewhere) == pytest.approx(0.0, abs=1e-12)
    moved = actual.copy()
    moved[0, 0] += 0.3  # one robot off by 0.3 m: centroid-relative error, RMS over robots
    e = (moved - moved.mean(0)) - (actual - actual.mean(0))
    assert shape_error_m(moved, actual) == pytest.approx(np.sqrt(np.mean(np.sum(e**2, 1))))
    assert min_separation_m(actual) == pytest.approx(1.0)
    assert min_separation_m(actual[:1]) == float("inf")


def test_event_tracker_reports_trades_holds_failover_losses_and_shape_changes() -> None:
    tr = EventTracker(transitions=[(1.0, "line")])
    assert tr.robot(0.0, 1, slot=0, role=1, hold=0) == []
    assert tr.robot(0.0, 2, slot=1, role=2, hold=0) == []
    (shape,) = tr.robot(1.0, 2, slot=1, role=2, hold=0)
    assert shape.kind == "shape" and shape.time_s == 1.0 and "line" in shape.text
    (trade,) = tr.robot(1.5, 2, slot=0, role=2, hold=0)
    assert trade.kind == "trade" and "1 -> 0" in trade.text
    assert tr.robot(1.6, 2, slot=-1, role=2, hold=0) == []  # in transit: no trade yet
    (hold,) = tr.robot(2.0, 2, slot=-1, role=2, hold=1)
    assert hold.kind == "hold" and hold.level == Level.WARNING
    (failover,) = tr.robot(2.5, 2, slot=-1, role=1, hold=1)
    assert failover.kind == "failover" and "robot 2 leads" in failover.text
    (lost,) = tr.lost(2.4, [1], "gone")
    assert lost.kind == "lost" and lost.robot_id == 1
    assert tr.lost(2.6, [1], "gone") == []  # once


# ----------------------------------------------------------------------- simulator
def test_a_simulated_trial_records_its_flight_and_is_unchanged_by_it(tmp_path: Path) -> None:
    sc = _scenario(tmp_path)
    path = tmp_path / "trial.mcap"
    (plain,), _ = run_batch(sc, [4])
    (recorded,), rec = run_batch(sc, [4], record=1, mcap=RecordingSpec(mcap_path=path))
    assert recorded == plain  # recording reads the batch, changes nothing
    summary, messages = _read(path)
    _check_layout(summary, messages, sc.robots)
    frames = round(sc.duration_s * sc.rates.mocap_hz) + 1
    for rid in range(1, sc.robots + 1):
        assert len(messages[f"/robot_{rid}/pose"]) == frames
        # The pose at t = 1 s is the trial's, to the mocap noise (the simulator's own
        # 20 Hz recording holds the true positions).
        t_ns, pose = next(m for m in messages[f"/robot_{rid}/pose"] if m[0] >= 1_000_000_000)
        k = int(np.argmin(np.abs(np.asarray(rec.time) - t_ns / 1e9)))
        true = rec.positions[k][0, rid - 1]
        got = np.array([pose.pose.position.x, pose.pose.position.y, pose.pose.position.z])
        assert pose.frame_id == "world"
        assert np.linalg.norm(got - true) < 0.01
        heard = [m["heard"] for _, m in messages[f"/robot_{rid}/neighbours"]]
        assert heard and all(rid not in h and set(h) <= set(range(sc.robots + 1)) for h in heard)
        assert any(0 in h for h in heard)  # the virtual leader is heard
        polyline = messages[f"/robot_{rid}/plan"][5][1].entities[0].lines[0].points
        assert len(polyline) == 11
    # The shape change: one event for it, at its start.
    shapes = [m for _, m in messages["/events"] if m.name == "shape"]
    assert [s.timestamp.seconds + s.timestamp.nanos * 1e-9 for s in shapes] == [0.5]
    metrics = [m for _, m in messages["/team/metrics"]]
    # Sampled at 50 Hz from mocap poses: never below the trial's minimum (every physics
    # step, true positions) by more than the mocap noise, and near it.
    sampled = min(m["min_separation_m"] for m in metrics)
    assert recorded.min_separation_m - 0.01 <= sampled <= recorded.min_separation_m + 0.05
    # The tf tree names every robot's frame (the d_r spheres are locked to them).
    children = {t.child_frame_id for _, m in messages["/tf"] for t in m.transforms}
    assert children == {f"robot_{r}" for r in range(1, sc.robots + 1)}
    sphere = messages["/team/safety"][0][1].entities[0].spheres[0]
    assert sphere.size.x == pytest.approx(sc.formation.effective_diameter_m)


def test_zform_sim_records_the_first_trials(tmp_path: Path) -> None:
    sc_path = tmp_path / "scenario.toml"
    sc_path.write_text(SHORT)
    out = tmp_path / "sim.mcap"
    cmd = [sys.executable, "-m", "zform", "sim", str(sc_path), "--trials", "3", "--workers", "1"]
    done = subprocess.run(
        [*cmd, "--mcap", str(out), "--record-trials", "2"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    second = tmp_path / "sim-trial1.mcap"
    assert out.exists() and second.exists() and not (tmp_path / "sim-trial2.mcap").exists()
    assert f"recording written: {out}" in done.stdout + done.stderr
    # A recording is never overwritten.
    again = subprocess.run([*cmd, "--mcap", str(out)], capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and "exists" in again.stdout + again.stderr


# ----------------------------------------------------------------------- zform up
def test_a_zform_up_recording_matches_its_report(tmp_path: Path) -> None:
    # Robot 1 hosts the virtual leader (the lowest id): killing it is a loss and a failover.
    sc = _scenario(
        tmp_path, short_study1("rec-up", duration_s=4.0, change_at_s=0.5, change_for_s=3.0)
    )
    path = tmp_path / "flight.mcap"
    launcher = Launcher(
        str(tmp_path / "scenario.toml"),
        sc,
        agents=sc.robots,
        clock="lockstep",
        actions=[Action("kill", 1, 2.5)],
        workdir=tmp_path / "run",
        timeout_s=180.0,
        mcap=path,
    )
    doc, pids = run_launcher(launcher)
    assert len(set(pids)) == sc.robots + 2  # world, agents, recorder
    report = parse_team_report(doc)
    assert report.runtime is not None and report.runtime.recording is not None
    rec = report.runtime.recording
    assert rec.path == str(path) and rec.complete
    summary, messages = _read(path)
    _check_layout(summary, messages, sc.robots)
    # What the file holds is what the recorder says it wrote.
    kinds: Counter[str] = Counter()
    for topic, rows in messages.items():
        kind = topic.rsplit("/", 1)[-1]
        if topic == "/events":
            kinds.update(f"event.{m.name}" for _, m in rows)
        elif topic.startswith("/team/"):
            kinds["team" if kind in ("reference", "metrics") else kind] += len(rows)
        else:
            kinds[kind if kind != "tf" else "tf"] += len(rows)
    kinds["team"] //= 2  # /team/reference and /team/metrics are one write
    assert dict(kinds) == rec.written
    # Poses: every one the recorder heard is in the file, and it heard (almost) every one the
    # world sent (mocap is dropped, not queued, when a link is congested). They come as
    # team-wide frames, one per mocap frame and every robot in each.
    world_sent = report.runtime.world.sent
    assert rec.written["pose"] == rec.heard.mocap == sc.robots * rec.heard.mocap_frames
    assert world_sent.mocap == sc.robots * world_sent.mocap_frames
    assert rec.heard.mocap_frames >= 0.95 * world_sent.mocap_frames
    # Neighbours as each agent reports them: telemetry, 10 Hz of the flight.
    for rid in range(1, sc.robots + 1):
        reports = messages[f"/robot_{rid}/neighbours"]
        flown_s = 2.5 if rid == 1 else sc.duration_s  # robot 1 is killed at 2.5 s
        assert len(reports) >= 0.8 * flown_s * 10
        assert all(rid not in m["heard"] for _, m in reports)
        if rid > 1:  # after the kill, the others stop hearing robot 1
            assert 1 not in messages[f"/robot_{rid}/neighbours"][-1][1]["heard"]
    assert rec.events.get("shape") == 1
    assert report.summary.collisions == 0
    # The kill: robot 1 lost once (its presence ended), robot 2 takes over the reference.
    events = [(t / 1e9, m.name, m.message) for t, m in messages["/events"]]
    lost = [e for e in events if e[1] == "lost"]
    assert len(lost) == 1 and "robot 1 lost" in lost[0][2] and 2.4 <= lost[0][0] <= 3.5
    (failover,) = [e for e in events if e[1] == "failover"]
    assert "robot 2 hosts" in failover[2] and failover[0] >= 2.4
    assert rec.events == dict(Counter(e[1] for e in events))


# ----------------------------------------------------------------------- live view
def test_zform_sim_serves_a_trial_live_over_the_foxglove_protocol(tmp_path: Path) -> None:
    websockets = pytest.importorskip("websockets.sync.client")
    sc_path = tmp_path / "scenario.toml"
    sc_path.write_text(SHORT)
    port = free_tcp_port()
    live = ["--foxglove", "--foxglove-port", str(port)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "zform", "sim", str(sc_path), *live],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        poses = _live_poses(websockets, port, "/robot_1/pose", want=20, timeout_s=60.0)
        assert len(poses) >= 20
        times = [t for t, _ in poses]
        assert times == sorted(times)
        # Real time: 20 poses at 150 Hz take about 0.13 s of the wall clock, not a burst of a
        # batch; the stamps are simulated time.
        assert 0.0 <= times[0] / 1e9 <= 3.0
        for _, (x, y, z) in poses:
            assert abs(x) < 3 and abs(y) < 3 and 0.5 < z < 2.5
        proc.wait(timeout=60)
        assert proc.returncode == 0, proc.stdout.read() if proc.stdout else ""
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        assert_all_gone([proc.pid])


def _live_poses(ws: Any, port: int, topic: str, *, want: int, timeout_s: float) -> list[Any]:
    """Connect as a Foxglove client, subscribe to ``topic`` and decode ``want`` poses."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    deadline = time.monotonic() + timeout_s
    conn = None
    while conn is None:
        try:
            conn = ws.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    poses: list[Any] = []
    with conn:
        decode = None
        while len(poses) < want and time.monotonic() < deadline:
            frame = conn.recv(timeout=max(0.1, deadline - time.monotonic()))
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    for ch in msg["channels"]:
                        if ch["topic"] == topic:
                            fds = descriptor_pb2.FileDescriptorSet.FromString(
                                base64.b64decode(ch["schema"])
                            )
                            pool = descriptor_pool.DescriptorPool()
                            for fd in fds.file:
                                pool.Add(fd)
                            cls = message_factory.GetMessageClass(
                                pool.FindMessageTypeByName(ch["schemaName"])
                            )
                            decode = cls.FromString
                            sub = {
                                "op": "subscribe",
                                "subscriptions": [{"id": 1, "channelId": ch["id"]}],
                            }
                            conn.send(json.dumps(sub))
                continue
            # Binary message data: opcode 1, subscription id (u32), log time (u64), payload.
            if frame[0] != 1 or decode is None:
                continue
            stamp = int.from_bytes(frame[5:13], "little")
            p = decode(frame[13:]).pose.position
            poses.append((stamp, (p.x, p.y, p.z)))
    return poses
