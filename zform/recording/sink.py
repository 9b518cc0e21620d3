"""The one module that imports the Foxglove SDK: channels, an MCAP writer and a live server.

Why ``foxglove-sdk``: one library writes MCAP and serves Foxglove's WebSocket protocol from
the same channels (a Rust core, so a logged message costs a few microseconds and the
compression and the sockets run off the GIL), and it ships the Foxglove schemas
(``foxglove.PoseInFrame``, ``foxglove.FrameTransforms``, ``foxglove.SceneUpdate``,
``foxglove.Log``) that Foxglove's 3-D and plot panels understand. The files it writes are
plain MCAP with protobuf schemas, which the ``mcap`` reader, ROS 2 bags and Rerun open.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
from foxglove.channels import (
    FrameTransformsChannel,
    LogChannel,
    PoseInFrameChannel,
    SceneUpdateChannel,
)
from foxglove.mcap import MCAPWriteOptions
from foxglove.messages import (
    Color,
    Duration,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    Log,
    LogLevel,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)
from numpy.typing import ArrayLike

from zform.errors import ZformError
from zform.recording.channels import Event, Level

WORLD_FRAME = "world"
_LEVELS = {Level.INFO: LogLevel.Info, Level.WARNING: LogLevel.Warning, Level.ERROR: LogLevel.Error}
_STATE_SCHEMA = {
    "type": "object",
    "properties": {
        "slot": {"type": "integer"},
        "role": {"type": "string"},
        "hold": {"type": "integer"},
        "trade_phase": {"type": "integer"},
    },
}
_NEIGHBOURS_SCHEMA = {
    "type": "object",
    "properties": {
        "heard": {"type": "array", "items": {"type": "integer"}},
        "count": {"type": "integer"},
    },
}
_METRICS_SCHEMA = {
    "type": "object",
    "properties": {
        "shape_error_m": {"type": "number"},
        "min_separation_m": {"type": "number"},
    },
}
_SPHERE = Color(r=0.9, g=0.3, b=0.2, a=0.15)
_PLAN = Color(r=0.2, g=0.6, b=1.0, a=1.0)


class RecordingError(ZformError):
    """A recording could not be opened or served (path exists, port taken)."""


def robot_frame(robot_id: int) -> str:
    """The frame a robot's body is in: ``robot_<id>``."""
    return f"robot_{robot_id}"


def _stamp(t: float) -> Timestamp:
    ns = max(0, round(t * 1e9))
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _ns(t: float) -> int:
    return max(0, round(t * 1e9))


def _vector(position: ArrayLike) -> Vector3:
    px, py, pz = (float(v) for v in np.asarray(position, dtype=float)[:3])
    return Vector3(x=px, y=py, z=pz)


def _quaternion(quaternion_wxyz: Sequence[float]) -> Quaternion:
    w, x, y, z = (float(v) for v in quaternion_wxyz)
    return Quaternion(x=x, y=y, z=z, w=w)


def _pose(position: ArrayLike, quaternion_wxyz: Sequence[float]) -> Pose:
    return Pose(position=_vector(position), orientation=_quaternion(quaternion_wxyz))


def _yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    return (float(np.cos(yaw / 2.0)), 0.0, 0.0, float(np.sin(yaw / 2.0)))


class _Robot:
    """The channels of one robot."""

    def __init__(self, robot_id: int, ctx: foxglove.Context) -> None:
        base = f"/robot_{robot_id}"
        self.frame = robot_frame(robot_id)
        self.pose_key = f"{base}/pose"
        self.pose = PoseInFrameChannel(f"{base}/pose", context=ctx)
        self.desired = PoseInFrameChannel(f"{base}/desired", context=ctx)
        self.plan = SceneUpdateChannel(f"{base}/plan", context=ctx)
        self.state = foxglove.Channel(f"{base}/state", schema=_STATE_SCHEMA, context=ctx)
        self.neighbours = foxglove.Channel(
            f"{base}/neighbours", schema=_NEIGHBOURS_SCHEMA, context=ctx
        )


class FoxgloveSink:
    """Writes a team's channels to an MCAP file and/or serves them live.

    Parameters
    ----------
    robot_ids : the team's robots (channels are declared for these)
    d_r_m : the safety distance d_r, m (the radius of each robot's sphere in /team/safety)
    mcap_path : file to write (must not exist), or None
    live_port : port of a Foxglove WebSocket server on 127.0.0.1, or None
    metadata : strings written to the file's ``zform`` metadata record

    Thread safety: every method may be called from any thread; calls are serialised.
    """

    def __init__(
        self,
        robot_ids: Sequence[int],
        d_r_m: float,
        *,
        mcap_path: Path | None = None,
        live_port: int | None = None,
        live_host: str = "127.0.0.1",
        metadata: dict[str, str] | None = None,
    ) -> None:
        if mcap_path is None and live_port is None:
            raise RecordingError("a recording needs an MCAP path, a live port, or both")
        self.robot_ids = tuple(int(r) for r in robot_ids)
        self.d_r_m = float(d_r_m)
        self.counts: Counter[str] = Counter()
        self._last: dict[str, int] = {}
        self._lock = threading.Lock()
        self._ctx = foxglove.Context()
        self._writer: Any = None
        self._server: Any = None
        self.mcap_path = mcap_path
        if mcap_path is not None:
            try:
                # Compression on the writer's own thread: zstd's worker threads cost more CPU
                # than they save at a few hundred kB a second.
                options = MCAPWriteOptions(compression_threads=0)
                self._writer = foxglove.open_mcap(
                    mcap_path, context=self._ctx, writer_options=options
                )
            except Exception as e:  # the SDK raises its own errors for a path it cannot use
                raise RecordingError(f"cannot write {mcap_path}: {e}") from e
            if metadata:
                self._writer.write_metadata("zform", dict(metadata))
        if live_port is not None:
            try:
                self._server = foxglove.start_server(
                    name="zform", host=live_host, port=live_port, context=self._ctx
                )
            except Exception as e:
                self.close()
                raise RecordingError(f"cannot serve on {live_host}:{live_port}: {e}") from e
        self.live_port = self._server.port if self._server is not None else None
        self._robots = {rid: _Robot(rid, self._ctx) for rid in self.robot_ids}
        self._tf = FrameTransformsChannel("/tf", context=self._ctx)
        self._reference = PoseInFrameChannel("/team/reference", context=self._ctx)
        self._metrics = foxglove.Channel("/team/metrics", schema=_METRICS_SCHEMA, context=self._ctx)
        self._safety = SceneUpdateChannel("/team/safety", context=self._ctx)
        self._events = LogChannel("/events", context=self._ctx)
        self._closed = False

    def _clamp(self, channel: str, ns: int) -> int:
        """A log time no earlier than the channel's last: readers replay a channel in log
        time order, while the messages of a monitor arrive a little out of order (a plan
        batch, an event seen in a presence change). Each message's header keeps its own
        time stamp."""
        ns = max(ns, self._last.get(channel, 0))
        self._last[channel] = ns
        return ns

    # ----------------------------------------------------------------- robots
    def poses(
        self,
        t: float,
        robot_ids: Sequence[int],
        positions: np.ndarray,
        attitudes_wxyz: np.ndarray,
        *,
        transforms: bool = True,
    ) -> None:
        """Mocap poses at ``t``: ``(K, 3)`` m and ``(K, 4)`` unit quaternions [w, x, y, z];
        with ``transforms``, also the robots' frames on /tf."""
        stamp, ns = _stamp(t), _ns(t)
        xyz = np.asarray(positions, dtype=float).tolist()
        wxyz = np.asarray(attitudes_wxyz, dtype=float).tolist()
        with self._lock:
            frames = []
            for rid, (px, py, pz), (w, x, y, z) in zip(robot_ids, xyz, wxyz, strict=True):
                v = Vector3(x=px, y=py, z=pz)
                r = Quaternion(x=x, y=y, z=z, w=w)
                robot = self._robots[rid]
                robot.pose.log(
                    PoseInFrame(
                        timestamp=stamp,
                        frame_id=WORLD_FRAME,
                        pose=Pose(position=v, orientation=r),
                    ),
                    log_time=self._clamp(robot.pose_key, ns),
                )
                if not transforms:
                    continue
                frames.append(
                    FrameTransform(
                        timestamp=stamp,
                        parent_frame_id=WORLD_FRAME,
                        child_frame_id=robot.frame,
                        translation=v,
                        rotation=r,
                    )
                )
            self.counts["pose"] += len(robot_ids)
            if transforms:
                self._tf.log(FrameTransforms(transforms=frames), log_time=self._clamp("tf", ns))
                self.counts["tf"] += 1

    def desired(self, t: float, robot_id: int, position: ArrayLike, yaw: float) -> None:
        """Where the shape puts robot ``robot_id`` at ``t``: g(t) + q_i(t), m, and its yaw."""
        with self._lock:
            self._robots[robot_id].desired.log(
                PoseInFrame(
                    timestamp=_stamp(t),
                    frame_id=WORLD_FRAME,
                    pose=_pose(position, _yaw_quaternion(yaw)),
                ),
                log_time=self._clamp(f"desired{robot_id}", _ns(t)),
            )
            self.counts["desired"] += 1

    def plan(self, t: float, robot_id: int, polyline: np.ndarray) -> None:
        """Robot ``robot_id``'s current plan at ``t`` as a ``(M, 3)`` polyline, m."""
        xyz = np.asarray(polyline, dtype=float).tolist()
        points = [Point3(x=x, y=y, z=z) for x, y, z in xyz]
        entity = SceneEntity(
            timestamp=_stamp(t),
            frame_id=WORLD_FRAME,
            id=f"plan_{robot_id}",
            lines=[LinePrimitive(thickness=0.02, points=points, color=_PLAN)],
        )
        with self._lock:
            self._robots[robot_id].plan.log(
                SceneUpdate(entities=[entity]), log_time=self._clamp(f"plan{robot_id}", _ns(t))
            )
            self.counts["plan"] += 1

    def state(
        self, t: float, robot_id: int, *, slot: int, role: str, hold: int, trade_phase: int
    ) -> None:
        """Robot ``robot_id``'s broadcast slot, role, safety hold level and trade phase."""
        msg = {"slot": int(slot), "role": role, "hold": int(hold), "trade_phase": int(trade_phase)}
        with self._lock:
            self._robots[robot_id].state.log(msg, log_time=self._clamp(f"state{robot_id}", _ns(t)))
            self.counts["state"] += 1

    def neighbours(self, t: float, robot_id: int, heard: Sequence[int]) -> None:
        """The senders robot ``robot_id`` reports having heard (0: the virtual leader)."""
        ids = sorted(int(k) for k in heard)
        with self._lock:
            self._robots[robot_id].neighbours.log(
                {"heard": ids, "count": len(ids)},
                log_time=self._clamp(f"neighbours{robot_id}", _ns(t)),
            )
            self.counts["neighbours"] += 1

    # ------------------------------------------------------------------- team
    def team(
        self, t: float, reference: ArrayLike, shape_error_m: float, min_separation_m: float
    ) -> None:
        """Group reference g(t) (x, y, z m, yaw rad) and the team's figures at ``t``."""
        ns = _ns(t)
        g = np.asarray(reference, dtype=float)
        metrics = {"shape_error_m": float(shape_error_m)}
        if np.isfinite(min_separation_m):
            metrics["min_separation_m"] = float(min_separation_m)
        with self._lock:
            self._reference.log(
                PoseInFrame(
                    timestamp=_stamp(t),
                    frame_id=WORLD_FRAME,
                    pose=_pose(g[:3], _yaw_quaternion(float(g[3]))),
                ),
                log_time=self._clamp("reference", ns),
            )
            self._metrics.log(metrics, log_time=self._clamp("metrics", ns))
            self.counts["team"] += 1

    def safety_spheres(self, t: float) -> None:
        """A sphere of diameter d_r around every robot, locked to its frame.

        Sent once a second so that a viewer joining late sees them too.
        """
        size = Vector3(x=self.d_r_m, y=self.d_r_m, z=self.d_r_m)
        entities = [
            SceneEntity(
                timestamp=_stamp(t),
                frame_id=robot_frame(rid),
                id=f"d_r_{rid}",
                frame_locked=True,
                lifetime=Duration(sec=2, nsec=0),
                spheres=[SpherePrimitive(size=size, color=_SPHERE)],
            )
            for rid in self.robot_ids
        ]
        with self._lock:
            self._safety.log(SceneUpdate(entities=entities), log_time=self._clamp("safety", _ns(t)))
            self.counts["safety"] += 1

    def event(self, e: Event) -> None:
        """An event, as a log line."""
        with self._lock:
            self._events.log(
                Log(
                    timestamp=_stamp(e.time_s),
                    level=_LEVELS[e.level],
                    message=e.text,
                    name=e.kind,
                ),
                log_time=self._clamp("events", _ns(e.time_s)),
            )
            self.counts[f"event.{e.kind}"] += 1

    # -------------------------------------------------------------- lifecycle
    def close(self) -> None:
        """Finish the file and stop the server (idempotent)."""
        with self._lock:
            if getattr(self, "_closed", False):
                return
            self._closed = True
            if self._writer is not None:
                self._writer.close()
            if self._server is not None:
                self._server.stop()

    def __enter__(self) -> FoxgloveSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
