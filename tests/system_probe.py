"""What this machine allows, found out by trying it in a child process."""

from __future__ import annotations

import subprocess
import sys


def fifo_granted() -> bool:
    """True if a process of this user may switch itself to SCHED_FIFO."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0
