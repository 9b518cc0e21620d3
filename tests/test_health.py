"""Heartbeat health checks: the process's file (zform.runtime.health) and the image's
shell check (docker/healthcheck.sh) that reads it."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

from zform.runtime.health import BEAT_PERIOD_S, Heartbeat

SCRIPT = Path(__file__).resolve().parent.parent / "docker" / "healthcheck.sh"


def test_beats_only_when_healthy_and_at_most_once_per_period(tmp_path: Path) -> None:
    path = tmp_path / "health"
    hb = Heartbeat(path)
    hb.beat(False)
    assert not path.exists()
    hb.beat(True)
    first = path.read_text()
    hb.beat(True)  # within the period: no write
    assert path.read_text() == first
    hb._last -= BEAT_PERIOD_S  # as if a period had passed
    time.sleep(0.01)
    hb.beat(True)
    assert float(path.read_text()) > float(first)
    hb.clear()
    assert not path.exists()
    Heartbeat(None).beat(True)  # no path: nothing to do, no error


def _check(env_file: Path | None, **extra: str) -> int:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ZFORM_")}
    if env_file is not None:
        env["ZFORM_HEALTH_FILE"] = str(env_file)
    env.update(extra)
    return subprocess.run(["sh", str(SCRIPT)], env=env, timeout=20, check=False).returncode


def test_shell_check_reads_the_heartbeat_age(tmp_path: Path) -> None:
    path = tmp_path / "health"
    assert _check(path) == 1  # no file yet
    Heartbeat(path).beat()
    assert _check(path) == 0
    old = time.time() - 30
    os.utime(path, (old, old))
    assert _check(path) == 1  # stale: the process stopped beating
    assert _check(path, ZFORM_HEALTH_MAX_AGE="60") == 0
