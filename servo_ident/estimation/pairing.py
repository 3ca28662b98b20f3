# Copyright 2026 servo_ident developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
Pair u and y samples by stamp and release the pairs in stamp order.

docs/design.md, topic contract: the identifier pairs the input ``u`` and the output ``y`` by their
stamps, never by arrival order; unmatched or late samples are counted, and a gap in the sample
sequence restarts the regressor history instead of joining samples that do not belong
together. :class:`StampPairer` is that rule, free of ROS: stamps are integer nanoseconds.

Release rule (with a sample period ``T`` > 0):

- a complete pair whose stamp is the next one on the grid (one period after the last released
  pair, rounded to whole periods) is released at once, so in-order streams see no latency;
- a pair after a hole waits until the hole fills, or until a sample ``window`` periods newer
  than the missing one has been seen (or ``window`` pairs are waiting); then the hole is
  given up, counted as a gap, and the pair is released with ``gap=True`` (the caller restarts
  its regressor history);
- a sample for a slot that is already released is dropped: a ``duplicate`` when that stamp
  was released (or is already held), ``late`` otherwise;
- a complete pair more than ``window`` periods older than the last released one means the
  clock went back (a restarted simulation, a looping bag): the buffers are cleared and the
  pair starts a new sequence with ``gap=True``.

With ``T = 0`` there is no grid: pairs are released as soon as they complete, in-order
arrival is assumed, a pair older than the last released one is dropped as late, and no gap is
ever detected.
"""

from collections import deque
import heapq
from typing import Callable, Dict, List, Optional, Tuple

#: ``sink(stamp_ns, u, y, gap)`` receives each released pair; ``gap`` is True when the pair
#: does not follow the previously released pair (a hole or a clock jump in between).
PairSink = Callable[[int, float, float, bool], None]


class StampPairer:
    """
    Pair two stamped sample streams with a bounded reorder buffer.

    Parameters
    ----------
    sink : callable
        Called as ``sink(stamp_ns, u, y, gap)`` for each released pair, in stamp order.
    sample_time_ns : int
        Sample period ``T`` in nanoseconds; 0 turns gap detection and reordering off.
    window : int
        How many sample periods a sample may arrive late and still be used (>= 1); it also
        bounds the buffers (at most ``window`` complete pairs waiting, ``4 * window + 16``
        lone halves per stream).

    Attributes
    ----------
    n_pairs : int
        Pairs released to the sink.
    n_unmatched : int
        Lone samples whose partner never arrived (evicted from the buffer).
    n_duplicate : int
        Samples whose stamp was already received on the same stream.
    n_out_of_order : int
        Samples older than the newest stamp seen on their own stream (used or not).
    n_late : int
        Samples dropped because their slot had already been released or given up.
    n_gaps : int
        Holes given up (pairs released with ``gap=True`` after a hole).
    n_missing : int
        Sample periods missing across those holes.
    n_rewinds : int
        Backward clock jumps that restarted the sequence.

    """

    def __init__(self, sink: PairSink, *, sample_time_ns: int, window: int = 50) -> None:
        if not callable(sink):
            raise ValueError('sink must be callable')
        if isinstance(sample_time_ns, bool) or not isinstance(sample_time_ns, int) \
                or sample_time_ns < 0:
            raise ValueError(f'sample_time_ns must be an int >= 0, got {sample_time_ns!r}')
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ValueError(f'window must be an int >= 1, got {window!r}')
        self._sink = sink
        self.sample_time_ns = sample_time_ns
        self.window = window
        self._half = sample_time_ns // 2
        self._horizon = window * sample_time_ns
        self._cap = 4 * window + 16
        self._pending: Tuple[Dict[int, float], Dict[int, float]] = ({}, {})
        self._newest_own = [None, None]
        self._pairs: Dict[int, Tuple[float, float]] = {}
        self._ready: List[int] = []
        self._released: deque = deque()
        self._released_set = set()
        self._last: Optional[int] = None
        self._newest: Optional[int] = None
        self.n_pairs = 0
        self.n_unmatched = 0
        self.n_duplicate = 0
        self.n_out_of_order = 0
        self.n_late = 0
        self.n_gaps = 0
        self.n_missing = 0
        self.n_rewinds = 0

    # -- input ---------------------------------------------------------------------------

    def add_u(self, stamp_ns: int, value: float) -> None:
        """Add one input sample ``u`` stamped ``stamp_ns``."""
        self._add(0, stamp_ns, value)

    def add_y(self, stamp_ns: int, value: float) -> None:
        """Add one output sample ``y`` stamped ``stamp_ns``."""
        self._add(1, stamp_ns, value)

    def _add(self, side: int, stamp: int, value: float) -> None:
        newest_own = self._newest_own[side]
        if newest_own is not None and stamp < newest_own:
            self.n_out_of_order += 1
        elif newest_own is None or stamp > newest_own:
            self._newest_own[side] = stamp
        last = self._last
        if last is not None and stamp <= last:
            if stamp in self._released_set:
                self.n_duplicate += 1
                return
            if not self._horizon or stamp >= last - self._horizon:
                self.n_late += 1
                return
            # Far older than anything we would wait for: maybe the clock went back. Keep it;
            # if its partner comes too, _complete restarts the sequence.
        mine = self._pending[side]
        if stamp in mine or stamp in self._pairs:
            self.n_duplicate += 1
            return
        other = self._pending[1 - side]
        partner = other.pop(stamp, None)
        if partner is None:
            mine[stamp] = value
            if len(mine) > self._cap:
                del mine[next(iter(mine))]
                self.n_unmatched += 1
        elif side == 0:
            self._complete(stamp, value, partner)
        else:
            self._complete(stamp, partner, value)
        if self._newest is None or stamp > self._newest:
            self._newest = stamp
            if self._ready:
                self._drain()

    def _complete(self, stamp: int, u: float, y: float) -> None:
        last = self._last
        if last is not None and stamp < last - self._horizon:
            self._rewind()
            self._release(stamp, u, y, True)
            return
        if not self._horizon:
            # No grid: _add has already dropped anything at or before the last stamp.
            self._release(stamp, u, y, False)
            return
        if not self._ready and (last is None
                                or (stamp - last + self._half) // self.sample_time_ns <= 1):
            self._release(stamp, u, y, False)
            return
        self._pairs[stamp] = (u, y)
        heapq.heappush(self._ready, stamp)
        self._drain()

    # -- release -------------------------------------------------------------------------

    def _drain(self) -> None:
        ready = self._ready
        ts = self.sample_time_ns
        while ready:
            stamp = ready[0]
            last = self._last
            gap = False
            if last is not None:
                steps = (stamp - last + self._half) // ts
                if steps > 1:
                    hole = last + ts
                    if self._newest - hole < self._horizon and len(ready) <= self.window:
                        return
                    gap = True
                    self.n_gaps += 1
                    self.n_missing += steps - 1
            heapq.heappop(ready)
            u, y = self._pairs.pop(stamp)
            self._release(stamp, u, y, gap)
            if gap:
                self._evict_through(stamp)

    def _release(self, stamp: int, u: float, y: float, gap: bool) -> None:
        self._last = stamp
        released = self._released
        released.append(stamp)
        self._released_set.add(stamp)
        if len(released) > self._cap:
            self._released_set.discard(released.popleft())
        self.n_pairs += 1
        self._sink(stamp, u, y, gap)

    def _evict_through(self, stamp: int) -> None:
        """Count and drop lone halves at or before ``stamp``: their partner cannot be used."""
        for pending in self._pending:
            stale = [s for s in pending if s <= stamp]
            for s in stale:
                del pending[s]
            self.n_unmatched += len(stale)

    def _rewind(self) -> None:
        self.n_rewinds += 1
        self.n_unmatched += sum(len(p) for p in self._pending) + 2 * len(self._pairs)
        self._clear()

    def _clear(self) -> None:
        for pending in self._pending:
            pending.clear()
        self._pairs.clear()
        self._ready.clear()
        self._released.clear()
        self._released_set.clear()
        self._newest_own = [None, None]
        self._last = None
        self._newest = None

    # -- control -------------------------------------------------------------------------

    def flush(self) -> None:
        """Release every waiting complete pair now, giving up the holes before them."""
        saved = self._horizon, self.window
        self._horizon, self.window = 0, 0
        try:
            self._drain()
        finally:
            self._horizon, self.window = saved

    def restart(self) -> None:
        """Forget every buffered sample and the sequence position; counters are kept."""
        self._clear()

    @property
    def n_pending(self) -> int:
        """Return how many samples (halves and waiting pairs) the buffer holds."""
        return sum(len(p) for p in self._pending) + 2 * len(self._pairs)

    @property
    def last_stamp(self) -> Optional[int]:
        """Return the stamp of the last released pair (None before the first)."""
        return self._last

    def counters(self) -> Dict[str, int]:
        """Return every counter by name (for diagnostics)."""
        return {'pairs': self.n_pairs, 'unmatched': self.n_unmatched,
                'duplicate': self.n_duplicate, 'out_of_order': self.n_out_of_order,
                'late': self.n_late, 'gaps': self.n_gaps, 'missing': self.n_missing,
                'rewinds': self.n_rewinds, 'pending': self.n_pending}
