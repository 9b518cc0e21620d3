"""The in-memory bus: plan broadcasts between agents, with injected delay and loss.

Every plan tick each robot publishes one message; a receiver keeps, per sender, the newest
message it has received (sequence-number filter: a late, older message never replaces a
newer one, as in the Zenoh runtime). Each tick and for each (receiver, sender) pair, a
message of age ``1 + delay`` ticks arrives unless it is lost; delays are quantised to the
plan period (25 ms at 40 Hz). Randomness comes from per-trial streams, so a trial's result
depends on its seed only, never on how trials are batched.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from zform.network import burst_loss_rates
from zform.team.broadcast import NeighbourView, PlanBroadcast

IntArray = NDArray[np.int64]


class TrialStreams:
    """Per-trial random streams, drawn in chunks for speed."""

    def __init__(self, seeds: list[int], chunk: int = 64) -> None:
        self._rngs = [np.random.default_rng([int(s), 0x5A17]) for s in seeds]
        self._chunk = chunk
        self._buffers: dict[str, tuple[NDArray[np.float64], int]] = {}

    def uniform(self, name: str, shape: tuple[int, ...]) -> NDArray[np.float64]:
        """(T, *shape) uniforms in [0, 1), one draw per call per trial."""
        return self._next(name, shape, "uniform")

    def normal(self, name: str, shape: tuple[int, ...]) -> NDArray[np.float64]:
        """(T, *shape) standard normals."""
        return self._next(name, shape, "normal")

    def _next(self, name: str, shape: tuple[int, ...], kind: str) -> NDArray[np.float64]:
        buf = self._buffers.get(name)
        if buf is None or buf[1] >= self._chunk:
            size = (self._chunk, *shape)
            if kind == "uniform":
                data = np.stack([r.random(size) for r in self._rngs], axis=1)
            else:
                data = np.stack([r.standard_normal(size) for r in self._rngs], axis=1)
            buf = (data, 0)
        data, i = buf
        self._buffers[name] = (data, i + 1)
        return data[i]


class MemoryBus:
    """Plan broadcasts of T trials with K senders each; receivers are the N robots of a trial.

    Parameters
    ----------
    trials, robots : T and N
    order : polynomial order p
    plan_period_s : δ (1/40 s)
    loss : probability a message is lost
    delay_s, jitter_s : mean one-way delay and its uniform jitter (± jitter)
    burst_messages : mean run of consecutive losses on a link (Gilbert-Elliott: a link in
        its bad state loses every message, in its good state none; the overall loss is
        ``loss``); 0 for independent losses
    lease_s : a sender silent for longer is declared dead (presence, A3 plus liveliness)
    streams : per-trial random streams
    """

    def __init__(
        self,
        trials: int,
        robots: int,
        order: int,
        plan_period_s: float,
        *,
        loss: float = 0.0,
        delay_s: float = 0.0,
        jitter_s: float = 0.0,
        burst_messages: float = 0.0,
        lease_s: float = 0.5,
        streams: TrialStreams,
    ) -> None:
        self.trials = trials
        self.robots = robots
        self.senders = robots + 1
        self.period = plan_period_s
        self.loss = loss
        self.delay_s = delay_s
        self.jitter_s = jitter_s
        self.burst = burst_loss_rates(loss, burst_messages)
        self.link_bad = np.zeros((trials, robots, robots + 1), dtype=bool)
        self.lease_ticks = max(1, int(np.ceil(lease_s / plan_period_s)))
        max_age = 1 + int(np.ceil((delay_s + jitter_s) / plan_period_s)) + 1
        self.depth = max_age + 1
        self.history = PlanBroadcast.empty((self.depth, trials, self.senders), order)
        self.tick = -1
        self.view_tick = np.full((trials, robots, self.senders), -(10**9), dtype=np.int64)
        self.last_sent = np.full((trials, self.senders), -(10**9), dtype=np.int64)
        self.streams = streams
        self.received = 0
        self.lost = 0
        t_idx, r_idx, s_idx = np.meshgrid(
            np.arange(trials), np.arange(robots), np.arange(self.senders), indexing="ij"
        )
        self._t_idx, self._s_idx = t_idx.reshape(-1), s_idx.reshape(-1)
        self._self = s_idx == r_idx + 1
        self.inbox: PlanBroadcast | None = None

    def publish(self, messages: PlanBroadcast, sending: NDArray[np.bool_]) -> None:
        """Store this tick's messages, batch shape (T, K); ``sending`` (T, K) marks live senders.

        Rows of silent senders are stored too but never delivered: a delivery checks that the
        sender was sending at the tick of the message (``last_sent``).
        """
        self.tick += 1
        self.history.put(np.array([self.tick % self.depth]), messages.reshaped((1, *sending.shape)))
        self.last_sent = np.where(sending, self.tick, self.last_sent)

    def deliver(self) -> NeighbourView:
        """The receivers' views after this tick's deliveries: batch (T*N, K)."""
        shape = (self.trials, self.robots, self.senders)
        if self.loss == 0.0 and self.delay_s == 0.0 and self.jitter_s == 0.0:
            candidate = np.full(shape, self.tick, dtype=np.int64)
            arrived = np.ones(shape, dtype=bool)
        else:
            u = self.streams.uniform("jitter", shape[1:])
            delay = self.delay_s + self.jitter_s * (2.0 * u - 1.0)
            # deliver() runs before this tick's publish: age 0 is the message of the previous
            # plan tick (one period old), each further tick of delay one period more.
            age = np.rint(np.maximum(delay, 0.0) / self.period).astype(np.int64)
            age = np.minimum(age, self.depth - 1)
            candidate = self.tick - age
            u_loss = self.streams.uniform("loss", shape[1:])
            if self.burst is None:
                arrived = u_loss >= self.loss
            else:
                enter, leave = self.burst
                self.link_bad = np.where(self.link_bad, u_loss >= leave, u_loss < enter)
                arrived = ~self.link_bad
        # A dead sender sends nothing after its last tick; nothing exists before tick 0.
        sent = (candidate <= self.last_sent[:, None, :]) & (candidate >= 0)
        arrived &= sent
        self.received += int(np.count_nonzero(arrived & ~self._self))
        self.lost += int(np.count_nonzero(~arrived & ~self._self & sent))
        # Sequence filter: only a newer message replaces the one held.
        newer = arrived & (candidate > self.view_tick)
        if self.inbox is None or np.all(newer):
            rows = self.history.take(
                ((candidate.reshape(-1) % self.depth), self._t_idx, self._s_idx)
            )
            self.inbox = rows.reshaped((self.trials * self.robots, self.senders))
        elif np.any(newer):
            flat = newer.reshape(-1)
            sel = np.nonzero(flat)[0]
            rows = self.history.take(
                ((candidate.reshape(-1)[sel] % self.depth), self._t_idx[sel], self._s_idx[sel])
            )
            recv = sel // self.senders
            send = sel % self.senders
            self.inbox.put((recv, send), rows)
        self.view_tick = np.where(newer, candidate, self.view_tick)
        held = (self.view_tick >= 0).reshape(-1, self.senders)
        # Presence: a sender is alive while it sent within the lease.
        alive = (self.tick - self.last_sent) <= self.lease_ticks  # (T, K)
        alive_v = np.repeat(alive, self.robots, axis=0)
        return NeighbourView(latest=self.inbox, valid=held, alive=alive_v)

