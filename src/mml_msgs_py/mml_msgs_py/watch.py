"""Watching inputs on wall time, and counting what never arrived (pure
Python, no ROS): the pieces of the rig's one safety rule.

Every node of the rig watches each input that can hold the field -- field
commands and samples, headings, the swimmer's and the controller's status
heartbeats -- with a :class:`Watchdog`, and counts messages lost on the
way with :class:`SequenceGaps` (from the middleware's publication sequence
numbers).  docs/interfaces.md, *Safety*, states the rule.
"""

from __future__ import annotations


class Watchdog:
    """The age of an input, counted in time this process could listen.

    ``feed(now)`` when the input is seen; ``check(now)`` is True once its
    age exceeds ``timeout_s`` (``now``: a monotonic clock, s).  Unarmed
    (never fed) it never trips: an input that never came is not a fault.

    The age grows by the time between two checks, but by at most
    ``max_gap_s`` per check: a process that did not run for a while
    (stopped, starved, busy in one long callback) cannot know whether its
    peers were silent meanwhile, so such a gap counts only ``max_gap_s``,
    and a stall of the watcher itself never trips it.  Checked at least
    every ``max_gap_s``, it trips exactly ``timeout_s`` after the input
    went silent.
    """

    def __init__(self, timeout_s: float, max_gap_s: float = 0.2):
        if not timeout_s > 0:
            raise ValueError(f"timeout_s: must be > 0, got {timeout_s!r}")
        self.timeout = float(timeout_s)
        self.max_gap = float(max_gap_s)
        self.armed = False
        self.tripped = False
        self.trips = 0
        self.age = 0.0
        self._last = None

    def feed(self, now: float) -> bool:
        """The input was seen; True if this ends a trip (it recovered)."""
        recovered = self.tripped
        self.armed, self.tripped, self.age, self._last = True, False, 0.0, now
        return recovered

    def check(self, now: float) -> bool:
        """Whether the input is overdue (True from the check that trips it
        until the next ``feed``)."""
        if not self.armed:
            return False
        gap = 0.0 if self._last is None else now - self._last
        self._last = now
        self.age += min(max(gap, 0.0), self.max_gap)
        if self.age > self.timeout and not self.tripped:
            self.tripped = True
            self.trips += 1
        return self.tripped

    def disarm(self) -> None:
        """Forget the input (it is not expected any more)."""
        self.armed = self.tripped = False
        self.age = 0.0
        self._last = None


class SequenceGaps:
    """Messages a reader never got, from the publication sequence numbers
    the middleware hands out with each message (1, 2, 3, ... per writer).

    The message info does not say which writer a number comes from, so
    each writer is a *stream*: a number continues the stream with the
    largest last number below it, and a number below every stream starts
    a new one (a new or restarted writer) -- unless it fills a hole counted
    before: a message delivered out of order (a late joiner getting the
    writer's history while live messages already arrive) is not lost, and
    is taken off the count when it comes.  With one writer this is exact;
    with several, the total is right and its split between them a guess.
    """

    MAX_STREAMS = 64
    MAX_HOLES = 256

    def __init__(self):
        self._streams: list[int] = []
        self._holes: list[list[int]] = []      # [first, last] missing, newest last
        self.lost = 0
        self.seen = 0

    def _fill(self, seq: int) -> bool:
        for h in self._holes:
            if h[0] <= seq <= h[1]:
                self.lost -= 1
                if h[0] == h[1]:
                    self._holes.remove(h)
                elif seq == h[0]:
                    h[0] += 1
                elif seq == h[1]:
                    h[1] -= 1
                else:
                    self._holes.insert(self._holes.index(h) + 1, [seq + 1, h[1]])
                    h[1] = seq - 1
                return True
        return False

    def note(self, seq) -> int:
        """Take one message's sequence number (None: the middleware gave
        none, nothing counted); returns how many were missed before it
        (negative: a late one filled a hole)."""
        if seq is None:
            return 0
        seq = int(seq)
        self.seen += 1
        if self._fill(seq):
            return -1
        best = -1
        for i, last in enumerate(self._streams):
            if last < seq and (best < 0 or last > self._streams[best]):
                best = i
        if best < 0:
            self._streams.append(seq)
            del self._streams[:-self.MAX_STREAMS]
            return 0
        gap = seq - self._streams[best] - 1
        if gap > 0:
            self._holes.append([self._streams[best] + 1, seq - 1])
            del self._holes[:-self.MAX_HOLES]
        self._streams[best] = seq
        self.lost += gap
        return gap
