"""The ahead-of-time build of the kernels (numba.pycc): setup.py adds :data:`cc`'s extension.

The result, ``zform.kernels._compiled``, is an ordinary extension module: importing it loads
no numba and no LLVM, which is what keeps an agent process small (docs/contributing.md
§9). The code is generic x86-64 (or the build machine's architecture), so a
wheel built on one host runs on another.
"""

from __future__ import annotations

from numba.pycc import CC

from zform.kernels import confidence, schedule, separation, source_digest, target, trade

DIGEST = source_digest()


def _digest() -> int:
    return DIGEST  # a constant of the compiled code (numba freezes global ints)


cc = CC("_compiled")
cc.verbose = False
cc.export("separation_check", separation.CHECK_SIGNATURE)(separation.check)
cc.export("separation_positions", separation.POSITIONS_SIGNATURE)(separation.positions)
cc.export("separation_monitor", separation.MONITOR_SIGNATURE)(separation.monitor)
cc.export("schedule_advance", schedule.ADVANCE_SIGNATURE)(schedule.advance)
cc.export("schedule_profiles", schedule.PROFILES_SIGNATURE)(schedule.profiles)
cc.export("schedule_neighbourhood", schedule.NEIGHBOURHOOD_SIGNATURE)(schedule.neighbourhood)
cc.export("trade_step", trade.STEP_SIGNATURE)(trade.step)
cc.export("trade_exchange", trade.EXCHANGE_SIGNATURE)(trade.exchange)
cc.export("confidence_gate", confidence.GATE_SIGNATURE)(confidence.gate)
cc.export("target", target.TARGET_SIGNATURE)(target.target)
cc.export(
    "schedule_projected_profiles", schedule.PROJECTED_PROFILES_SIGNATURE
)(schedule.projected_profiles)
cc.export("source_digest", "i8()")(_digest)
