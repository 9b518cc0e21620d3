"""Zenoh seed router for a zform swarm in containers (optional compose profile ``router``).

The image carries no ``zenohd`` binary; a zenoh-python session opened in ``router`` mode
routes for every peer connected to it, which is all a seed needs: agents and the world
``ZFORM_CONNECT`` to it and discover each other through it. Runs until SIGTERM or SIGINT.

Environment
-----------
ZFORM_ROUTER_LISTEN
    Comma-separated zenoh endpoints to listen on (default ``tcp/0.0.0.0:7447``).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
from types import FrameType

import zenoh

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def router_config(listen: list[str]) -> zenoh.Config:
    """Build the zenoh configuration of a router listening on ``listen`` endpoints."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    return conf


def main() -> int:
    """Open the router session and block until SIGTERM/SIGINT; return the exit status."""
    listen = [
        e.strip()
        for e in os.environ.get("ZFORM_ROUTER_LISTEN", DEFAULT_LISTEN).split(",")
        if e.strip()
    ]
    stop = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    # PID 1 in a container gets no default SIGTERM handler: install one so `docker stop` is quick.
    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    with zenoh.open(router_config(listen)) as session:
        print(f"zform seed router {session.zid()} listening on {listen}", flush=True)
        while not stop.wait(1.0):
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
