"""Models of network faults, shared by the simulator's bus and the runtime's injector.

Both inject the same faults from the same settings (``--loss``, ``--delay``, ``--jitter``,
``--burst``): independent losses, or bursts of losses after Gilbert and Elliott (a link is in
a good state, where nothing is lost, or a bad one, where everything is), and a delay uniform
in ``delay ± jitter``.
"""

from __future__ import annotations


def burst_loss_rates(loss: float, burst_messages: float) -> tuple[float, float] | None:
    """Gilbert-Elliott transition probabilities (good -> bad, bad -> good) per message for an
    overall ``loss`` and a mean bad run of ``burst_messages``; None for independent losses.

    The bad state lasts a geometric number of messages with mean 1 / leave; its stationary
    probability ``enter / (enter + leave)`` is the loss.
    """
    if burst_messages <= 0.0 or loss <= 0.0:
        return None
    leave = 1.0 / burst_messages
    enter = loss * leave / (1.0 - loss)
    return min(enter, 1.0), leave
