"""A node's work on a thread of its own, on the newest input, through a bounded queue.

A ROS 2 callback that does a frame's whole work (fuse eight images, fit a skeleton) keeps the
executor away from the middleware for that long: meanwhile the subscriptions' queues fill, and
when the callback returns the executor serves the *oldest* messages still queued -- the node
then works behind real time by a queue's depth, and the middleware silently overwrites what no
longer fits. :class:`NewestWork` splits the two: the callback only hands its item over
(:meth:`NewestWork.put`, microseconds) and a worker thread calls ``work(item)``. The queue holds
at most ``size`` items waiting; an item put into a full queue pushes out the oldest waiting one,
which is *skipped* (never worked on) and counted: under overload the node always works on the
newest input and says how many it skipped. ``put(item, block=True)`` waits for room instead
(lossless: a reliable, paced pipeline in which nothing may be skipped).

A ``gate`` (a function, called under the queue's lock: it must not block) holds the worker
back before it takes an item while it returns False, at most ``gate_timeout`` s
(``gate_timeouts`` counts the waits that ran out); :meth:`poke` makes the worker ask again. The
fusion node uses it to fuse only as fast as the tracker answers: what piles up meanwhile is
skipped and counted like any full queue.

``size = 0`` has no thread: ``put`` calls ``work`` at once in the caller's thread (every item,
in order: the plain callback).

Pure Python (threading), no rclpy: the tests drive it directly. The work function must not
raise; if it does, ``on_error(exc)`` is called (default: the traceback on stderr) and the
worker goes on with the next item.
"""

from __future__ import annotations

import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable


class NewestWork:
    """``work(item)`` on a worker thread for the newest items (see the module docstring).

    Attributes
    ----------
    skipped : int
        Items pushed out of a full queue, never worked on.
    done : int
        Items whose ``work`` has returned (or raised).
    """

    def __init__(self, work: Callable, size: int = 1, name: str = 'worker',
                 on_error: Callable[[BaseException], None] | None = None,
                 on_skip: Callable[[object], None] | None = None,
                 gate: Callable[[], bool] | None = None, gate_timeout: float = 1.0):
        if int(size) < 0:
            raise ValueError(f'queue size must be >= 0, got {size}')
        self._work = work
        self.size = int(size)
        self._on_error = on_error or _print_error
        self._on_skip = on_skip
        self._gate = gate
        self.gate_timeout = float(gate_timeout)
        self.gate_timeouts = 0
        self._queue: deque = deque()
        self._cond = threading.Condition()
        self._busy = False
        self._closed = False
        self.skipped = 0
        self.done = 0
        self._thread = None
        if self.size:
            self._thread = threading.Thread(target=self._run, name=name, daemon=True)
            self._thread.start()

    @property
    def waiting(self) -> int:
        """Items in the queue, not yet taken by the worker."""
        with self._cond:
            return len(self._queue)

    def put(self, item, block: bool = False, timeout: float | None = None) -> bool:
        """Hand ``item`` over. Returns False when it was not queued (closed, or ``block`` and
        no room within ``timeout`` s); with ``block`` False a full queue skips its oldest."""
        if not self.size:
            if self._closed:
                return False
            self._call(item)
            return True
        skipped = None
        with self._cond:
            if self._closed:
                return False
            if block:
                if not self._cond.wait_for(lambda: self._closed or len(self._queue) < self.size,
                                           timeout):
                    return False
                if self._closed:
                    return False
            elif len(self._queue) >= self.size:
                skipped = self._queue.popleft()
                self.skipped += 1
            self._queue.append(item)
            self._cond.notify_all()
        if skipped is not None and self._on_skip is not None:
            self._on_skip(skipped)
        return True

    def poke(self) -> None:
        """Have the worker look at its ``gate`` again (it may have opened)."""
        with self._cond:
            self._cond.notify_all()

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Wait until the queue is empty and no work runs; False on timeout."""
        if not self.size:
            return True
        with self._cond:
            return self._cond.wait_for(lambda: not self._queue and not self._busy, timeout)

    def close(self, timeout: float = 10.0) -> bool:
        """Stop taking items, let the running ``work`` finish (the waiting ones are dropped,
        not counted as skipped) and join the thread; False when it did not end in
        ``timeout`` s."""
        with self._cond:
            self._closed = True
            self._queue.clear()
            self._cond.notify_all()
        if self._thread is None or self._thread is threading.current_thread():
            return True
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _call(self, item) -> None:
        try:
            self._work(item)
        except BaseException as exc:  # noqa: BLE001 -- said through on_error, the worker goes on
            self._on_error(exc)
        finally:
            self.done += 1

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._closed or self._queue)
                if self._gate is not None:
                    # downstream busy: wait (up to gate_timeout) before taking the newest item;
                    # meanwhile newer items push out the waiting ones
                    deadline = time.monotonic() + self.gate_timeout
                    while not self._closed and not self._gate():
                        left = deadline - time.monotonic()
                        if left <= 0:
                            self.gate_timeouts += 1
                            break
                        self._cond.wait(min(left, 0.05))
                if self._closed:
                    return
                item = self._queue.popleft()
                self._busy = True
                self._cond.notify_all()       # a blocked put may go on
            try:
                self._call(item)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()


def _print_error(exc: BaseException) -> None:
    print(f'{time.strftime("%H:%M:%S")} worker: {exc!r}\n'
          + ''.join(traceback.format_exception(exc)), file=sys.stderr)
