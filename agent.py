#!/usr/bin/env python3
"""One robot as a process: ``python agent.py SCENARIO --id I [--endpoint E]``.

A thin entry point; the process lives in :mod:`zform.runtime.agent_process` and the options
are those of ``zform agent`` (``--help`` lists them).
"""

import sys

from zform.cli.main import app

if __name__ == "__main__":
    sys.exit(app(["agent", *sys.argv[1:]]))
