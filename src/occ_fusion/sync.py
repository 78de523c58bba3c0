"""N-way stamp synchroniser with exact or approximate (slop) matching and camera dropout.

Pure Python (no rclpy): the fusion node feeds it ``(input index, stamp in ns, payload)`` and gets
back complete sets; the tests drive it with shuffled stamped inputs the way ros2/message_filters
``test/test_approxsync.py`` drives its filter.

Matching
--------
Each input keeps a queue sorted by stamp. A set is one message per *active* input whose stamps
lie within ``slop`` of each other (``slop = 0``: identical stamps, exact matching). The queue
heads decide everything:

- if the oldest head is more than ``slop`` older than the newest head, the oldest head can never
  be part of a set (every message still to come on the newest head's input is at least as new as
  that head), so it is dropped as ``unmatched``. This needs only two non-empty queues, so a
  message missing on one camera is detected without waiting for the others;
- if every active input has a head and the heads span at most ``slop``, the heads form a set.

Each step costs O(N) for N inputs and pops at least one message, so a message costs amortised
O(N) -- unlike message_filters' ApproximateTimeSynchronizer, whose ``itertools.product`` over the
queues grows as ``queue_size ** N`` (fine for two topics, hopeless for eight). The price: a set
is emitted as soon as it is within ``slop``; there is no search for the tightest set. That is the
right trade for triggered cameras, whose frames are ``period`` apart with jitter well under it:
choose ``slop`` below half the frame period and every set is one frame of every camera.

Messages are assumed to arrive in stamp order *per input* (what DDS gives one writer); any order
across inputs is fine. Output sets have strictly increasing stamps: a message no newer than the
last set's stamp (or than the last message consumed on its input) is dropped as ``late``.

Dropout
-------
An input is *inactive* when it is declared absent (:meth:`StampSynchronizer.set_active`) or, with
``timeout_ns`` set, when the newest stamp seen on any input is more than ``timeout_ns`` ahead of
its last message (stamp time, not arrival time: a bag replayed at any rate behaves the same, and
a slow consumer does not make cameras look dead) and, with ``wall_timeout_ns`` set and the
messages' arrival times given (``add(..., wall_ns=...)``), nothing has arrived on it for
``wall_timeout_ns`` either: a flood played at many times real time, whose images of one camera
the middleware dropped for a moment, does not make that camera look dead; its frames are
dropped incomplete instead. Sets are then formed from the active inputs
only (``None`` in the inactive slots). A timed-out input becomes active again with its first
message that is no more than ``timeout_ns`` behind the newest stamp; a declared-absent one only
through ``set_active(i, True)``. Taking back happens even when that first message is itself
too late for its set (its successors will not be).

Drop reasons
------------
``late``, ``unmatched``, ``queue_full`` (the queue held ``queue_size`` messages waiting for a
slower input; the oldest goes), ``inactive`` (arrived on, or was queued on, an inactive input).

Frames
------
Drops count messages; ``frames_incomplete`` counts *frames*: the stamps (within ``slop`` of
each other: one frame) of which at least one message was dropped and that no set holds, e.g. a
frame one camera's image of which never came. A frame counted and later emitted after all (a
set formed without an input that went inactive) is taken off the count. The frames remembered
for this are the newest :data:`FRAME_MEMORY`; a frame of which no message arrived at all cannot
be counted here.
"""

from __future__ import annotations

import bisect
import dataclasses
from collections import deque

DROP_REASONS = ('late', 'unmatched', 'queue_full', 'inactive')
#: Frames (set stamps, dropped frame stamps) remembered to count ``frames_incomplete``.
FRAME_MEMORY = 256


@dataclasses.dataclass(frozen=True)
class SyncedSet:
    """One synchronised set.

    Attributes
    ----------
    stamp_ns : int
        The set's stamp: the newest stamp among its messages (ns). Equal to all of them in exact
        mode.
    items : tuple
        One payload per input, ``None`` for inputs that were inactive.
    stamps_ns : tuple
        One stamp per input (ns), ``None`` for inputs that were inactive.
    """

    stamp_ns: int
    items: tuple
    stamps_ns: tuple

    @property
    def present(self) -> tuple[int, ...]:
        """Indexes of the inputs that contributed a message."""
        return tuple(i for i, s in enumerate(self.stamps_ns) if s is not None)

    @property
    def spread_ns(self) -> int:
        """Newest minus oldest stamp in the set (ns)."""
        stamps = [s for s in self.stamps_ns if s is not None]
        return max(stamps) - min(stamps)


@dataclasses.dataclass(frozen=True)
class SyncUpdate:
    """What one call changed: the sets completed, the inputs that went absent or came back."""

    sets: tuple[SyncedSet, ...] = ()
    went_absent: tuple[int, ...] = ()
    came_back: tuple[int, ...] = ()

    def __bool__(self) -> bool:
        return bool(self.sets or self.went_absent or self.came_back)


def check_sync_settings(num_inputs, slop_ns, queue_size, timeout_ns) -> None:
    """Raise ValueError naming the bad synchroniser setting."""
    if int(num_inputs) < 1:
        raise ValueError(f'num_inputs must be >= 1, got {num_inputs}')
    if int(slop_ns) < 0:
        raise ValueError(f'slop_ns must be >= 0, got {slop_ns}')
    if int(queue_size) < 1:
        raise ValueError(f'queue_size must be >= 1, got {queue_size}')
    if timeout_ns is not None and int(timeout_ns) <= 0:
        raise ValueError(f'timeout_ns must be > 0 or None, got {timeout_ns}')


class StampSynchronizer:
    """Match messages from ``num_inputs`` inputs by stamp (see the module docstring).

    Parameters
    ----------
    num_inputs : int
        Number of inputs (cameras).
    slop_ns : int
        Largest stamp spread inside a set (ns); 0 for exact matching.
    queue_size : int
        Messages kept per input while waiting for the others.
    timeout_ns : int or None
        Stamp-time silence after which an input is declared absent (ns); None: never.
    """

    def __init__(self, num_inputs: int, slop_ns: int = 0, queue_size: int = 10,
                 timeout_ns: int | None = None, wall_timeout_ns: int | None = None):
        check_sync_settings(num_inputs, slop_ns, queue_size, timeout_ns)
        self.num_inputs = int(num_inputs)
        self.slop_ns = int(slop_ns)
        self.queue_size = int(queue_size)
        self.timeout_ns = None if timeout_ns is None else int(timeout_ns)
        self.wall_timeout_ns = None if wall_timeout_ns is None else int(wall_timeout_ns)
        self._last_wall: list[int | None] = [None] * num_inputs
        self._first_wall: int | None = None
        n = self.num_inputs
        # queues[i]: sorted list of (stamp_ns, seq, payload); seq keeps the sort off the payload.
        self._queues: list[list] = [[] for _ in range(n)]
        self._seq = 0
        self._last_consumed: list[int | None] = [None] * n
        self._last_seen: list[int | None] = [None] * n
        self._first_ns: int | None = None
        self._newest_ns: int | None = None
        self._last_set_ns: int | None = None
        # None: active; 'timeout' or 'declared': why it is inactive.
        self._inactive: list[str | None] = [None] * n
        self.received = [0] * n
        self.emitted = 0
        self.drops_by_input: list[dict[str, int]] = [dict.fromkeys(DROP_REASONS, 0)
                                                     for _ in range(n)]
        self.frames_incomplete = 0
        self._emitted_stamps: deque = deque(maxlen=FRAME_MEMORY)
        self._dropped_frames: deque = deque(maxlen=FRAME_MEMORY)

    # -- state ---------------------------------------------------------------------------------
    @property
    def active(self) -> tuple[bool, ...]:
        return tuple(r is None for r in self._inactive)

    @property
    def drops(self) -> dict[str, int]:
        """Dropped messages by reason, summed over inputs."""
        return {r: sum(d[r] for d in self.drops_by_input) for r in DROP_REASONS}

    def queued(self, index: int) -> int:
        """Messages waiting on input ``index``."""
        return len(self._queues[self._check_index(index)])

    def _check_index(self, index) -> int:
        i = int(index)
        if not 0 <= i < self.num_inputs:
            raise ValueError(f'input index must be in [0, {self.num_inputs}), got {index}')
        return i

    def _drop(self, index: int, reason: str, *stamps: int) -> None:
        self.drops_by_input[index][reason] += len(stamps)
        for stamp in stamps:
            self._drop_frame(stamp)

    def frame_dropped(self, stamp_ns: int) -> None:
        """Count the frame of ``stamp_ns`` as incomplete for a message dropped before it
        reached the synchroniser (a node's own queue); it is taken off the count if the frame
        still makes a set."""
        self._drop_frame(int(stamp_ns))

    def _drop_frame(self, stamp: int) -> None:
        slop = self.slop_ns
        if any(abs(stamp - s) <= slop for s in self._emitted_stamps):
            return        # a frame that made a set without this message
        if any(abs(stamp - s) <= slop for s in self._dropped_frames):
            return        # already counted
        self._dropped_frames.append(stamp)
        self.frames_incomplete += 1

    def _emitted(self, stamps) -> None:
        self._emitted_stamps.append(max(stamps))
        slop = self.slop_ns
        counted = [f for f in self._dropped_frames if any(abs(f - s) <= slop for s in stamps)]
        for f in counted:        # counted as incomplete while it still could make a set
            self._dropped_frames.remove(f)
            self.frames_incomplete -= 1

    # -- feeding -------------------------------------------------------------------------------
    def add(self, index: int, stamp_ns: int, payload, wall_ns: int | None = None) -> SyncUpdate:
        """Offer one message (``wall_ns``: when it arrived, for ``wall_timeout_ns``); returns
        the sets it completed and any dropout changes."""
        i = self._check_index(index)
        stamp = int(stamp_ns)
        self.received[i] += 1
        if wall_ns is not None:
            self._last_wall[i] = int(wall_ns)
            if self._first_wall is None:
                self._first_wall = int(wall_ns)
        if self._first_ns is None:
            self._first_ns = stamp
        came_back = ()
        if self._inactive[i] is not None:
            newest = stamp if self._newest_ns is None else max(self._newest_ns, stamp)
            if self._inactive[i] == 'declared' or (
                    self.timeout_ns is not None and newest - stamp > self.timeout_ns):
                # A camera that returns lagging more than the timeout would only flap.
                self._drop(i, 'inactive', stamp)
                return SyncUpdate()
            # Taken back even if this message is late: a camera that is usually the last of its
            # frame to arrive would otherwise lose every race against the sets formed without it.
            self._inactive[i] = None
            self._last_seen[i] = stamp
            came_back = (i,)
        if ((self._last_set_ns is not None and stamp <= self._last_set_ns)
                or (self._last_consumed[i] is not None and stamp <= self._last_consumed[i])):
            self._drop(i, 'late', stamp)
            return SyncUpdate(came_back=came_back)
        self._last_seen[i] = stamp if self._last_seen[i] is None else max(self._last_seen[i],
                                                                          stamp)
        self._newest_ns = stamp if self._newest_ns is None else max(self._newest_ns, stamp)
        q = self._queues[i]
        bisect.insort(q, (stamp, self._seq, payload), key=lambda e: (e[0], e[1]))
        self._seq += 1
        if len(q) > self.queue_size:
            oldest = q.pop(0)[0]
            self._drop(i, 'queue_full', oldest)
        went_absent = self._check_timeouts(wall_ns)
        sets = self._drain()
        return SyncUpdate(sets=tuple(sets), went_absent=went_absent, came_back=came_back)

    def set_active(self, index: int, active: bool) -> SyncUpdate:
        """Declare input ``index`` present or absent (absent stays absent until re-declared)."""
        i = self._check_index(index)
        if active:
            was = self._inactive[i]
            self._inactive[i] = None
            if was is not None and self._newest_ns is not None:
                # Restart its timeout from now, not from its last message before the absence.
                self._last_seen[i] = self._newest_ns
            return SyncUpdate(came_back=(i,) if was is not None else ())
        was_active = self._inactive[i] is None
        self._deactivate(i, 'declared')
        return SyncUpdate(sets=tuple(self._drain()), went_absent=(i,) if was_active else ())

    def _deactivate(self, i: int, reason: str) -> None:
        self._inactive[i] = reason
        if self._queues[i]:
            self._drop(i, 'inactive', *(e[0] for e in self._queues[i]))
            self._queues[i].clear()

    def _check_timeouts(self, wall_ns: int | None = None) -> tuple[int, ...]:
        if self.timeout_ns is None:
            return ()
        gone = []
        for j in range(self.num_inputs):
            if self._inactive[j] is not None:
                continue
            if self.wall_timeout_ns is not None and wall_ns is not None:
                # under overload a missing image is not a dead camera: it must also have
                # sent nothing for wall_timeout_ns of wall time
                last_wall = (self._last_wall[j] if self._last_wall[j] is not None
                             else self._first_wall)
                if int(wall_ns) - last_wall <= self.wall_timeout_ns:
                    continue
            last = self._last_seen[j] if self._last_seen[j] is not None else self._first_ns
            if self._newest_ns - last > self.timeout_ns:
                self._deactivate(j, 'timeout')
                gone.append(j)
        return tuple(gone)

    def _drain(self) -> list[SyncedSet]:
        out = []
        slop = self.slop_ns
        queues = self._queues
        while True:
            active = [j for j in range(self.num_inputs) if self._inactive[j] is None]
            if not active:
                return out
            heads = [(queues[j][0][0], j) for j in active if queues[j]]
            if not heads:
                return out
            newest = max(h[0] for h in heads)
            stale = [j for s, j in heads if newest - s > slop]
            if stale:
                for j in stale:
                    s, _, _ = queues[j].pop(0)
                    self._last_consumed[j] = s
                    self._drop(j, 'unmatched', s)
                continue
            if len(heads) < len(active):
                return out  # wait for the inputs with empty queues
            items = [None] * self.num_inputs
            stamps = [None] * self.num_inputs
            for j in active:
                s, _, payload = queues[j].pop(0)
                self._last_consumed[j] = s
                items[j] = payload
                stamps[j] = s
            self._last_set_ns = newest
            self.emitted += 1
            self._emitted([s for s in stamps if s is not None])
            out.append(SyncedSet(stamp_ns=newest, items=tuple(items), stamps_ns=tuple(stamps)))
            for j in active:
                while queues[j] and queues[j][0][0] <= newest:
                    s, _, _ = queues[j].pop(0)
                    self._last_consumed[j] = s
                    self._drop(j, 'late', s)

    def stats(self) -> dict:
        """A snapshot for diagnostics: received, emitted, drops (total and per input), active."""
        return {
            'received': list(self.received),
            'emitted': self.emitted,
            'frames_incomplete': self.frames_incomplete,
            'drops': self.drops,
            'drops_by_input': [dict(d) for d in self.drops_by_input],
            'active': list(self.active),
        }


def seconds_to_ns(seconds: float) -> int:
    """Seconds (float) to integer nanoseconds, rounded."""
    return int(round(float(seconds) * 1e9))

