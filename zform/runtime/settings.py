"""How the agent and world processes run: behaviour switches as typed settings.

Every switch is a field here, set by a CLI option (``zform agent``, ``zform world``,
``zform up``, whose ``envvar=`` defaults are documented in their help) and passed down to
the process; no module reads the environment to change what it does. The defaults are the
product's; the other values exist for the benchmarks that compare against them and for the
containers (the health file).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import TypeVar

from zform.errors import InvalidParameter

__all__ = [
    "DEFAULT_AGENT_SETTINGS",
    "DEFAULT_WORLD_SETTINGS",
    "AgentSettings",
    "MocapIntake",
    "Physics",
    "WorldSettings",
]

_E = TypeVar("_E", bound=StrEnum)


class MocapIntake(StrEnum):
    """How an agent's control loop receives its poses."""

    ring = "ring"
    """Zenoh's own ring; its receive thread wakes the loop (transport.WaitInbox)."""
    callback = "callback"
    """A Python callback per pose hands it on through a condition variable."""


class Physics(StrEnum):
    """How the world integrates the vehicles at 1 kHz."""

    compiled = "compiled"
    """The numba kernel (zform.vehicle.compiled) when numba imports, else numpy."""
    numpy = "numpy"
    """numpy calls per tick (the reference the kernel is tested against)."""


@dataclass(frozen=True)
class AgentSettings:
    """Behaviour switches of one agent process.

    Attributes
    ----------
    aligned_replans : in realtime, replan on the 40 Hz ticks themselves instead of on this
        robot's staggered mocap frame (lockstep always aligns them, as ``zform sim`` does)
    mocap_intake : :class:`MocapIntake`
    health_file : touched while the process is healthy (a container's HEALTHCHECK), or None
    """

    aligned_replans: bool = False
    mocap_intake: MocapIntake = MocapIntake.ring
    health_file: Path | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "mocap_intake", _choice(MocapIntake, self.mocap_intake))

    def argv(self) -> list[str]:
        """The ``zform agent`` options that give these settings (an AgentSpec's argv)."""
        out = ["--mocap-intake", self.mocap_intake.value]
        out.append("--aligned-replans" if self.aligned_replans else "--no-aligned-replans")
        if self.health_file is not None:
            out += ["--health-file", str(self.health_file)]
        return out


@dataclass(frozen=True)
class WorldSettings:
    """Behaviour switches of the world process.

    Attributes
    ----------
    physics : :class:`Physics`
    health_file : touched while the process is healthy (a container's HEALTHCHECK), or None
    """

    physics: Physics = Physics.compiled
    health_file: Path | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "physics", _choice(Physics, self.physics))

    def argv(self) -> list[str]:
        """The ``zform world`` options that give these settings (a WorldSpec's argv)."""
        out = ["--physics", self.physics.value]
        if self.health_file is not None:
            out += ["--health-file", str(self.health_file)]
        return out


def _choice(kind: type[_E], value: str) -> _E:
    try:
        return kind(value)
    except ValueError:
        allowed = ", ".join(m.value for m in kind)
        raise InvalidParameter(f"{value!r}: expected one of {allowed}") from None


DEFAULT_AGENT_SETTINGS = AgentSettings()
DEFAULT_WORLD_SETTINGS = WorldSettings()
