"""Injected link faults: what a process drops or delays on receive, as a value.

:class:`FaultConfig` is the runtime counterpart of the in-process simulator's bus faults
(``zform sim --loss/--delay/--jitter``); :class:`zform.runtime.transport.Transport` applies it
(see its module docstring, "Injected faults"). It lives apart from the transport, with the
standard library alone, so that a process spec (:mod:`zform.runtime.process_spec`) can carry
it where zenoh is not installed (the Compose generator).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

from zform.errors import InvalidParameter

FAULT_TOPICS_DEFAULT: Final = ("plan",)
"""Topics faults apply to by default: the inter-robot plan broadcasts, which also carry the
trade handshake (Algorithm 2's two-sided protocol rides in every plan message). These are the
messages the in-process simulator's bus faults, so runtime and simulator results compare.
Mocap, commands, lockstep acks and world status model the testbed's own wired links; faulting
them tests the failsafe (a command timeout), not the formation protocol."""

FAULT_TOPICS_ALLOWED: Final = ("mocap", "cmd", "plan", "trade", "ack", "world")
"""Topics a :class:`FaultConfig` may name (third chunk of the key, :func:`keys.topic_of`)."""

MAX_FAULT_DELAY_MS: Final = 10_000.0
"""Largest injected delay + jitter, ms: beyond it a sample is as good as lost."""


@dataclass(frozen=True)
class FaultConfig:
    """Faults injected on receive (see :mod:`zform.runtime.transport`, "Injected faults").

    Attributes
    ----------
    loss : probability in [0, 1) that a sample on an affected topic is dropped
    delay_ms : fixed extra delay before delivery, ms, >= 0
    jitter_ms : ms, >= 0: a sample is delivered after ``delay_ms + U(-jitter_ms,
        jitter_ms)`` ms, never before it arrived (the simulator's bus draws the same, quantised
        to the plan period). With jitter, samples may arrive out of order; the receivers'
        sequence filters then drop the older one (counted ``"replayed"``).
    burst_messages : mean run of consecutive losses per sender key (Gilbert-Elliott: a key
        in its bad state loses every sample, in its good state none; overall loss ``loss``,
        as :func:`zform.sim.bus.burst_loss_rates`); 0 for independent losses
    seed : seed of this process's random stream (a process spec's ``seed`` + robot id)
    topics : topics affected, a subset of :data:`FAULT_TOPICS_ALLOWED`

    Delays are wall-clock time, unless the injector counts them on a simulated clock
    (:meth:`FaultInjector.use_clock`): agents do under the lockstep clock, where simulated
    time runs slower or faster than the wall.
    """

    loss: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    seed: int = 0
    topics: tuple[str, ...] = FAULT_TOPICS_DEFAULT
    burst_messages: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss", "delay_ms", "jitter_ms", "burst_messages"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InvalidParameter(f"faults {name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise InvalidParameter(f"faults {name} must be finite, got {value!r}")
            object.__setattr__(self, name, float(value))
        if not 0.0 <= self.loss < 1.0:
            raise InvalidParameter(f"faults loss must be in [0, 1), got {self.loss}")
        if self.delay_ms < 0.0 or self.jitter_ms < 0.0:
            raise InvalidParameter(
                f"faults delay_ms and jitter_ms must be >= 0, got {self.delay_ms}, {self.jitter_ms}"
            )
        if self.delay_ms + self.jitter_ms > MAX_FAULT_DELAY_MS:
            raise InvalidParameter(
                f"faults delay_ms + jitter_ms must be <= {MAX_FAULT_DELAY_MS:g}, "
                f"got {self.delay_ms + self.jitter_ms:g}"
            )
        if self.burst_messages != 0.0 and not 1.0 <= self.burst_messages <= 1e4:
            raise InvalidParameter(
                f"faults burst_messages must be 0 or in [1, 1e4], got {self.burst_messages}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise InvalidParameter(f"faults seed must be an int, got {self.seed!r}")
        if isinstance(self.topics, str):
            raise InvalidParameter(
                f"faults topics must be a sequence of names, got {self.topics!r}"
            )
        topics = tuple(self.topics)
        unknown = [t for t in topics if t not in FAULT_TOPICS_ALLOWED]
        if unknown or not topics:
            raise InvalidParameter(
                f"faults topics must be a non-empty subset of {FAULT_TOPICS_ALLOWED}, got {topics}"
            )
        object.__setattr__(self, "topics", tuple(dict.fromkeys(topics)))

    @property
    def active(self) -> bool:
        """True if any sample may be dropped or delayed."""
        return self.loss > 0.0 or self.delay_ms > 0.0 or self.jitter_ms > 0.0

    def settings(self) -> dict[str, Any]:
        """The fields of :class:`~zform.runtime.report.FaultSettings` (for run reports)."""
        return {
            "loss": self.loss,
            "delay_ms": self.delay_ms,
            "jitter_ms": self.jitter_ms,
            "burst_messages": self.burst_messages,
            "seed": self.seed,
            "topics": tuple(self.topics),
        }


NO_FAULTS: Final = FaultConfig()
"""The default: nothing dropped, nothing delayed."""
