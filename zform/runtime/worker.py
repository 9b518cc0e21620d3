"""A thread that runs the latest request: the agent's replanning off its control loop.

Why: the pose-to-command path must answer within one mocap period, and a replan takes about
a millisecond of CPU (more on a loaded machine). Run in the control loop, a replan that
overran its frame delayed the next pose's command. On its own thread, the replan yields the
interpreter to the control loop within the switch interval (``sys.setswitchinterval``), and
under SCHED_FIFO it runs one priority level below control by default, or at it
(``--plan-priority``, :func:`zform.runtime.realtime.planning_priority`).

Requests carry a value (the replan time). A request made while an earlier one still waits is
superseded: only the newest is run, and the superseded one is counted, never silently lost.
An exception in the work function stops the worker and is re-raised by :meth:`check` in the
requesting thread, so a failing replan stops the agent exactly as it would inline.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")

JOIN_S = 2.0
"""How long :meth:`LatestRequestWorker.close` waits for a running request to finish, s."""


class LatestRequestWorker(Generic[T]):
    """Runs ``work(value)`` on one daemon thread for the newest requested value.

    Parameters
    ----------
    work : the function to run; called on the worker thread
    name : thread name (shows in debuggers and ``/proc``)
    on_start : called once on the worker thread before any work (e.g. to lower its priority)
    """

    def __init__(
        self,
        work: Callable[[T], None],
        *,
        name: str,
        on_start: Callable[[], object] | None = None,
    ) -> None:
        self._work = work
        self._on_start = on_start
        self._cv = threading.Condition()
        self._pending: tuple[T] | None = None
        self._busy = False
        self._closed = False
        self._error: BaseException | None = None
        self.completed = 0
        self.superseded = 0  # requests replaced by a newer one before they started
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def request(self, value: T) -> None:
        """Ask for ``work(value)``; replaces a request that has not started yet.

        Raises
        ------
        RuntimeError
            If the worker is closed; the work function's exception if it failed (see
            :meth:`check`).
        """
        self.check()
        with self._cv:
            if self._closed:
                raise RuntimeError("worker is closed")
            if self._pending is not None:
                self.superseded += 1
            self._pending = (value,)
            self._cv.notify()

    @property
    def busy(self) -> bool:
        """True while a request runs or waits."""
        with self._cv:
            return self._busy or self._pending is not None

    def check(self) -> None:
        """Re-raise, in the caller's thread, the exception the work function raised."""
        if self._error is not None:
            raise self._error

    def wait_idle(self, timeout_s: float) -> bool:
        """Wait until no request runs or waits (True), or ``timeout_s`` passes (False)."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while self._busy or self._pending is not None:
                left = deadline - time.monotonic()
                if left <= 0 or self._error is not None or not self._thread.is_alive():
                    return False
                self._cv.wait(left)
            return True

    def close(self, timeout_s: float = JOIN_S) -> None:
        """Drop a waiting request, let a running one finish (up to ``timeout_s``), stop."""
        with self._cv:
            self._closed = True
            self._pending = None
            self._cv.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    def _loop(self) -> None:
        if self._on_start is not None:
            self._on_start()
        while True:
            with self._cv:
                while self._pending is None and not self._closed:
                    self._cv.wait()
                if self._pending is None:  # closed
                    return
                (value,) = self._pending
                self._pending = None
                self._busy = True
            try:
                self._work(value)
            except BaseException as exc:  # re-raised by check() in the requesting thread
                self._error = exc
                with self._cv:
                    self._busy = False
                    self._closed = True
                    self._cv.notify_all()
                return
            with self._cv:
                self._busy = False
                self.completed += 1
                self._cv.notify_all()
