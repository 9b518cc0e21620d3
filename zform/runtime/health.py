"""Heartbeat file for container health checks.

A Docker HEALTHCHECK that opens its own Zenoh session (``zform health``) costs a Python start,
the imports and a session every interval, in every container at once: on a small machine those
bursts stall the flying processes for 100 ms and more (seen in the compose test). Instead each
process writes a tiny file from its own loop while it is healthy *on Zenoh* (the world: its
frame loop runs; an agent: its loop runs and the world's liveliness token is visible to it,
i.e. the router routes for it), and the health check only tests the file's age with the shell
(``docker/healthcheck.sh``). ``zform health`` remains the external probe for people.

The path is the processes' ``--health-file`` option (its default, ``ZFORM_HEALTH_FILE``, is set
in the image); without it nothing is written.
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path
from typing import Final

HEALTH_FILE_ENV: Final = "ZFORM_HEALTH_FILE"
BEAT_PERIOD_S: Final = 1.0
"""At most one write per period (the check allows several periods of silence)."""


class Heartbeat:
    """Touches ``path`` at most once per :data:`BEAT_PERIOD_S` while :meth:`beat` says healthy."""

    def __init__(self, path: str | Path | None) -> None:
        self.path = Path(path) if path else None
        self._last = -float("inf")

    def beat(self, healthy: bool = True) -> None:
        if self.path is None or not healthy:
            return
        now = time.monotonic()
        if now - self._last < BEAT_PERIOD_S:
            return
        self._last = now
        # Best effort: a health file that cannot be written makes the container unhealthy,
        # which is the truth; it must never stop the process.
        with contextlib.suppress(OSError):
            tmp = self.path.with_name(f".{self.path.name}.tmp")
            tmp.write_text(f"{time.time():.3f}\n")
            os.replace(tmp, self.path)

    def clear(self) -> None:
        """Remove the file (the process is stopping)."""
        if self.path is not None:
            with contextlib.suppress(OSError):
                self.path.unlink()
