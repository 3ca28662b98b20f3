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

"""Tests of the stamp pairer (docs/design.md: pair by stamp, count, restart on gaps)."""

import numpy as np
import pytest

from servo_ident.estimation.pairing import StampPairer

T = 1_000_000  # 1 ms in ns


class Sink:
    """Record what the pairer releases."""

    def __init__(self):
        self.rows = []

    def __call__(self, stamp, u, y, gap):
        self.rows.append((stamp, u, y, gap))

    @property
    def stamps(self):
        return [r[0] for r in self.rows]

    @property
    def gaps(self):
        return [r[0] for r in self.rows if r[3]]


def make(window=8, ts=T):
    sink = Sink()
    return StampPairer(sink, sample_time_ns=ts, window=window), sink


def messages(n, t0=5 * T):
    """Return the in-order message list [(side, stamp, value)] of n sample instants."""
    out = []
    for k in range(n):
        out.append(('u', t0 + k * T, float(k)))
        out.append(('y', t0 + k * T, 100.0 + k))
    return out


def feed(pairer, msgs):
    for side, stamp, value in msgs:
        (pairer.add_u if side == 'u' else pairer.add_y)(stamp, value)


def test_in_order_pairs_are_released_at_once_with_values():
    p, sink = make()
    for k in range(5):
        p.add_y(k * T, 100.0 + k)
        assert len(sink.rows) == k
        p.add_u(k * T, float(k))
        assert sink.rows[-1] == (k * T, float(k), 100.0 + k, False)
    assert p.n_pairs == 5 and p.n_pending == 0
    assert p.counters() == {'pairs': 5, 'unmatched': 0, 'duplicate': 0, 'out_of_order': 0,
                            'late': 0, 'gaps': 0, 'missing': 0, 'rewinds': 0, 'pending': 0}


def test_stamp_jitter_below_half_a_period_is_still_consecutive():
    p, sink = make()
    for k, jitter in enumerate([0, 200_000, -200_000, 200_000, 0]):
        p.add_u(k * T + jitter, 1.0)
        p.add_y(k * T + jitter, 2.0)
    assert len(sink.rows) == 5 and sink.gaps == [] and p.n_gaps == 0


def test_bounded_shuffle_with_duplicates_gives_the_clean_sequence():
    rng = np.random.default_rng(1)
    msgs = messages(400)
    first, rest = msgs[:2], msgs[2:]
    # each message moves by less than 6 positions (3 periods) against a window of 8
    order = np.argsort(np.arange(len(rest)) + rng.uniform(0, 6, len(rest)))
    shuffled = first + [rest[i] for i in order]
    dups = rng.choice(len(shuffled), 30, replace=False)
    for i in sorted(dups, reverse=True):
        shuffled.insert(min(i + int(rng.integers(1, 4)), len(shuffled)), shuffled[i])
    p, sink = make(window=8)
    feed(p, shuffled)
    assert sink.stamps == [5 * T + k * T for k in range(400)]
    assert [r[1] for r in sink.rows] == [float(k) for k in range(400)]
    assert [r[2] for r in sink.rows] == [100.0 + k for k in range(400)]
    assert sink.gaps == []
    assert p.n_duplicate == 30
    assert p.n_late == 0 and p.n_unmatched == 0 and p.n_gaps == 0
    assert p.n_out_of_order > 50  # the shuffle did reorder both streams


def test_dropped_half_is_a_gap_released_after_the_window():
    p, sink = make(window=8)
    msgs = [m for m in messages(30, t0=0) if m != ('y', 10 * T, 110.0)]
    upto = msgs.index(('u', 18 * T, 18.0))
    feed(p, msgs[:upto])
    # the hole at 10 is not given up yet: 11..17 are held (newest stamp 17 < 10 + 8)
    assert sink.stamps == [k * T for k in range(10)]
    assert p.n_pending == 1 + 2 * 7
    feed(p, msgs[upto:upto + 1])  # a stamp 8 periods after the hole arrives: give it up
    assert sink.stamps == [k * T for k in range(10)] + [k * T for k in range(11, 18)]
    assert (p.n_gaps, p.n_missing, p.n_unmatched, p.n_late) == (1, 1, 1, 0)
    p.add_y(10 * T, 110.0)  # the partner arriving now is too late for its slot
    assert p.n_late == 1
    feed(p, msgs[upto + 1:])
    assert sink.stamps == [k * T for k in range(30) if k != 10]
    assert sink.gaps == [11 * T]
    assert (p.n_gaps, p.n_missing, p.n_unmatched, p.n_late, p.n_pending) == (1, 1, 1, 1, 0)


def test_hole_given_up_when_too_many_pairs_wait():
    p, sink = make(window=4)
    p.add_u(0, 0.0)
    p.add_y(0, 0.0)
    # stamps far apart (10 periods): the horizon alone would give the hole up at once;
    # use an in-window spacing instead and check the count bound: 5 pairs waiting > 4
    for k in (2, 3, 4):
        p.add_u(k * T, 0.0)
        p.add_y(k * T, 0.0)
    assert sink.stamps == [0]
    p.add_y(5 * T, 0.0)  # newest 5 >= hole 1 + 4
    assert sink.stamps == [0, 2 * T, 3 * T, 4 * T]
    assert sink.gaps == [2 * T] and p.n_missing == 1


def test_multi_period_gap_counts_missing_periods():
    p, sink = make(window=3)
    feed(p, messages(3, t0=0))
    feed(p, [('u', 10 * T, 1.0), ('y', 10 * T, 2.0)])
    assert sink.stamps == [0, T, 2 * T, 10 * T] and sink.gaps == [10 * T]
    assert p.n_gaps == 1 and p.n_missing == 7


def test_duplicate_of_released_and_late_sample_are_counted_and_dropped():
    p, sink = make(window=4)
    feed(p, messages(10, t0=0))
    p.add_u(9 * T, 5.0)
    p.add_y(3 * T, 5.0)
    assert p.n_duplicate == 2 and p.n_late == 0 and len(sink.rows) == 10
    p.add_u(9 * T + T // 3, 5.0)  # off-grid, newer than nothing released: waits as a half
    assert p.n_pending == 1


def test_no_grid_releases_on_completion_and_drops_older():
    p, sink = make(ts=0)
    feed(p, [('u', 10, 1.0), ('y', 10, 2.0), ('u', 30, 3.0), ('y', 30, 4.0),
             ('y', 20, 9.0), ('u', 20, 9.0)])
    assert sink.stamps == [10, 30] and sink.gaps == []
    assert p.n_late == 2


def test_clock_rewind_restarts_the_sequence():
    p, sink = make(window=4)
    feed(p, messages(20, t0=100 * T))
    feed(p, messages(5, t0=0))
    assert sink.stamps[-5:] == [k * T for k in range(5)]
    assert sink.gaps == [0]
    assert p.n_rewinds == 1 and p.n_late == 0


def test_dead_stream_keeps_the_buffer_bounded():
    p, sink = make(window=4)
    for k in range(1000):
        p.add_u(k * T, 1.0)
    assert p.n_pending == 4 * 4 + 16
    assert p.n_unmatched == 1000 - p.n_pending
    assert sink.rows == []


def test_flush_releases_waiting_pairs_and_restart_forgets():
    p, sink = make(window=50)
    feed(p, [('u', 0, 0.0), ('y', 0, 0.0), ('u', 5 * T, 1.0), ('y', 5 * T, 1.0)])
    assert sink.stamps == [0]
    p.flush()
    assert sink.stamps == [0, 5 * T] and sink.gaps == [5 * T]
    p.restart()
    assert p.last_stamp is None and p.n_pending == 0
    feed(p, [('u', 2 * T, 0.0), ('y', 2 * T, 0.0)])  # older, but the sequence was forgotten
    assert sink.stamps[-1] == 2 * T and p.n_late == 0


@pytest.mark.parametrize('kwargs, reason', [
    ({'sample_time_ns': -1}, 'sample_time_ns must be an int >= 0'),
    ({'sample_time_ns': 1.0}, 'sample_time_ns must be an int >= 0'),
    ({'sample_time_ns': T, 'window': 0}, 'window must be an int >= 1'),
])
def test_constructor_validates(kwargs, reason):
    with pytest.raises(ValueError, match=reason):
        StampPairer(Sink(), **kwargs)
    with pytest.raises(ValueError, match='sink must be callable'):
        StampPairer(None, sample_time_ns=T)
