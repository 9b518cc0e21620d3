#!/usr/bin/env python3
"""The world as a process: ``python world.py SCENARIO [--clock realtime|lockstep] [--endpoint E]``.

A thin entry point; the process lives in :mod:`zform.runtime.world_process` and the options
are those of ``zform world`` (``--help`` lists them).
"""

import sys

from zform.cli.main import app

if __name__ == "__main__":
    sys.exit(app(["world", *sys.argv[1:]]))
