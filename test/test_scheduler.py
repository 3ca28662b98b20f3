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
The plant's scheduler core on a fake clock: deadlines, late commands, skips, watchdog, health.

Every time is an integer nanosecond chosen by the test; the oracle is the closed form of
servo_ident/loop/scheduler.py's docstring (sample k at start + k T_s).
"""

import numpy as np
import pytest

from servo_ident.loop.scheduler import (ERROR, HealthMonitor, HealthThresholds,
                                        LockstepScheduler, OK, RealtimeScheduler, WARN)

T = 1_000_000          # 1 ms
START = 5_000_000_123  # an arbitrary start on the caller's clock


def realtime(command_timeout=100 * T, **kw):
    return RealtimeScheduler(T, START, command_timeout, **kw)


def at(k, offset=0):
    """Return the instant of sample k plus ``offset`` ns."""
    return START + k * T + offset


# ----------------------------------------------------------------------- realtime
def test_due_returns_every_sample_whose_deadline_has_passed_with_closed_form_stamps():
    s = realtime()
    assert s.due(START - 1) == []
    ticks = s.due(at(0))                       # exactly at the deadline: due
    assert [t.k for t in ticks] == [0]
    assert s.due(at(1, -1)) == []
    ticks = s.due(at(4, T // 2))               # a late wake-up runs the overdue ones
    assert [t.k for t in ticks] == [1, 2, 3, 4]
    assert [t.stamp_ns for t in ticks] == [START + k * T for k in (1, 2, 3, 4)]
    assert s.next_deadline_ns() == at(5)


def test_start_at_moves_sample_0_before_the_loop_runs_and_not_after():
    s = realtime()
    s.start_at(at(500), stamp_origin_ns=42)
    assert s.due(at(499)) == []
    assert [(t.k, t.stamp_ns) for t in s.due(at(501))] == [(0, 42), (1, 42 + T)]
    assert s.n_skipped == 0
    with pytest.raises(RuntimeError):
        s.start_at(at(900))


def test_each_sample_holds_the_latest_command_that_arrived_by_its_deadline():
    s = realtime()
    s.due(at(0))
    s.command(0.1, at(0, 10))      # for sample 1
    s.command(0.2, at(1))          # exactly at sample 1's deadline: still for sample 1
    s.command(0.3, at(2, 1))       # just after sample 2's deadline: for sample 3
    # one late wake-up: each sample applies what had arrived by its own deadline
    ticks = s.due(at(4))
    assert [(t.k, t.command) for t in ticks] == [(1, 0.2), (2, 0.2), (3, 0.3), (4, 0.3)]
    # late = no command arrived in (t_{k-1}, t_k]: samples 2 and 4
    assert [t.late for t in ticks] == [False, True, False, True]
    assert s.n_late == 2 and s.n_commands == 3


def test_no_sample_counts_as_late_before_the_first_command():
    s = realtime()
    assert not any(t.late for t in s.due(at(20)))
    assert s.n_late == 0 and s.health.late_fraction == 0.0


def test_a_controller_answering_every_sample_is_never_late():
    s = realtime()
    for k in range(500):
        assert [(t.k, t.late) for t in s.due(at(k, 3))] == [(k, False)]
        s.command(0.01 * k, at(k, 400_000))
    assert s.n_late == 0 and s.k == 500


def test_falling_behind_skips_the_oldest_samples_and_stamps_stay_honest():
    s = realtime(max_catch_up=10, command_timeout=10_000 * T)
    s.due(at(0))
    s.command(0.5, at(0, 1))
    s.command(0.7, at(30, 1))          # arrives during the skipped stretch: for sample 31
    ticks = s.due(at(1000, 7))         # 1000 samples due, at most 10 run
    assert [t.k for t in ticks] == list(range(991, 1001))
    assert [t.stamp_ns for t in ticks] == [START + k * T for k in range(991, 1001)]
    assert s.n_skipped == 990
    assert s.last_command_k == 31      # the watchdog counts from the sample it arrived for
    # the skipped samples took the commands of their time: the newest is held
    assert {t.command for t in ticks} == {0.7}
    # the count advanced over the skipped samples: the next sample is the wall clock's next
    ticks = s.due(at(1001))
    assert [(t.k, t.stamp_ns) for t in ticks] == [(1001, START + 1001 * T)]
    # the stamps of everything run are start + k T_s, never a reused instant
    ks = [991 + i for i in range(10)] + [1001]
    assert len(set(ks)) == len(ks)


def test_skipped_samples_drive_the_health_level():
    th = HealthThresholds(window=1000, warn_fraction=0.01, error_fraction=0.1)
    s = realtime(max_catch_up=5, thresholds=th, command_timeout=10_000 * T)
    s.due(at(0))
    assert s.health.level()[0] == OK
    s.due(at(14))                      # 14 due, 5 run, 9 skipped: 0.9 %
    assert s.n_skipped == 9 and s.health.level()[0] == OK
    s.due(at(20))                      # 6 due, 5 run, 1 skipped: 10 skipped = 1 %
    assert s.n_skipped == 10 and s.health.level()[0] == WARN
    s.due(at(20 + 95))                 # 95 due, 90 skipped: 100 = 10 %
    level, reason = s.health.level()
    assert s.n_skipped == 100 and level == ERROR and 'skipped 10.0 %' in reason


def test_realtime_watchdog_centres_after_command_timeout_samples_and_releases():
    s = realtime(command_timeout=50 * T, max_catch_up=1000)
    s.due(at(0))
    s.command(0.4, at(0, 5))           # for sample 1
    ticks = s.due(at(200))
    commands = [t.command for t in ticks]
    # held over samples 1..50, centred from sample 51 = 1 + 50: silence (k - 1) T_s >= 50 T_s
    assert commands[:50] == [0.4] * 50 and commands[50:] == [0.0] * 150
    assert [(t.k, t.silence_ns) for t in ticks if t.tripped] == [(51, 50 * T)]
    assert s.watchdog_active and s.n_watchdog == 1
    # samples 2..51 are late (51 trips the watchdog); while it holds the valve, none counts
    assert s.n_late == 50
    s.command(-0.2, at(200, 1))
    t = s.due(at(201))[0]
    assert (t.command, t.late, t.tripped, t.released) == (-0.2, False, False, True)
    assert not s.watchdog_active
    ticks = s.due(at(251))
    assert s.n_watchdog == 2 and [t.k for t in ticks if t.tripped] == [251]
    assert not any(t.released for t in ticks)
    # a trip and a release within one late wake-up are both reported, in order
    s.command(0.3, at(260, 1))
    ticks = s.due(at(400))
    assert [(t.k, t.tripped, t.released) for t in ticks if t.tripped or t.released] == [
        (261, False, True), (311, True, False)]


def test_late_commands_cross_the_warn_and_error_thresholds():
    th = HealthThresholds(window=200, warn_fraction=0.05, error_fraction=0.2)
    s = realtime(thresholds=th, command_timeout=10_000 * T)
    rng = np.random.default_rng(7)
    missed = set(rng.choice(np.arange(40, 190), size=9, replace=False).tolist())
    for k in range(201):
        s.due(at(k))
        if k + 1 not in missed and k < 199:
            s.command(0.1, at(k, 500_000))      # the answer to sample k, for sample k + 1
        if k == 199:
            assert s.n_late == 9 and s.health.late_fraction == pytest.approx(9 / 200)
            assert s.health.level() == (OK, '')          # 4.5 % < 5 %
    assert s.n_late == 10 and s.health.level()[0] == WARN   # sample 200 late: 5 %
    for k in range(201, 231):                           # silent: 40 late of the last 200
        s.due(at(k))
    assert s.n_late == 40
    level, reason = s.health.level()
    assert level == ERROR and 'late 20.0 %' in reason
    # the window slides: 200 answered samples later it is OK again
    for k in range(231, 431):
        s.command(0.1, at(k - 1, 500_000))
        s.due(at(k))
    assert s.n_late == 40 and s.health.level() == (OK, '')


# ----------------------------------------------------------------------- health
def test_health_window_counts_only_the_last_window_samples():
    h = HealthMonitor(HealthThresholds(window=10, warn_fraction=0.1, error_fraction=0.3))
    for late in [True] * 3 + [False] * 10:
        h.record(late)
    assert h.late_fraction == 0.0 and h.level()[0] == OK
    h.record(True)
    assert h.late_fraction == pytest.approx(0.1) and h.level()[0] == WARN
    assert h.level(count_late=False) == (OK, '')
    h.record_skipped(25)
    assert h.skipped_fraction == 1.0 and h.late_fraction == 0.0 and h.level()[0] == ERROR
    h.set_thresholds(HealthThresholds(window=20, warn_fraction=0.5, error_fraction=0.9))
    assert h.skipped_fraction == pytest.approx(0.5) and h.level()[0] == WARN


@pytest.mark.parametrize('kw', [{'window': 0}, {'window': 2.5}, {'warn_fraction': 0.0},
                                {'warn_fraction': 0.2, 'error_fraction': 0.1},
                                {'error_fraction': 1.5}])
def test_invalid_thresholds_are_refused(kw):
    with pytest.raises(ValueError):
        HealthThresholds(**kw)


# ----------------------------------------------------------------------- lockstep
def lockstep(command_timeout=100 * T, timeout=10_000_000):
    return LockstepScheduler(T, command_timeout, timeout)


def test_lockstep_advances_on_each_command_with_stamps_k_ts():
    s = lockstep()
    now = 0
    ticks = []
    for k in range(50):
        assert s.published(now) == k * T
        ticks.append(s.command(0.01 * k, now + 1000))
        now += 5000
    assert [(t.k, t.stamp_ns, t.command) for t in ticks] == [
        (k, k * T, 0.01 * k) for k in range(50)]
    assert s.k == 50 and s.command(0.5, now) is None     # no sample published: no tick
    assert s.n_timeouts == 0 and s.n_stale == 0 and s.n_late == 0


def test_lockstep_command_ticks_carry_the_sample_and_its_command():
    s = lockstep()
    s.published(0)
    t = s.command(0.3, 10)
    assert (t.k, t.stamp_ns, t.command, t.late) == (0, 0, 0.3, False)
    s.published(20)
    assert s.check_timeout(20 + 9_999_999) is None     # not yet
    assert s.timeout_left_ns(20 + 9_999_999) == 1
    t = s.check_timeout(20 + 10_000_000)
    assert (t.k, t.stamp_ns, t.command, t.late) == (1, T, 0.3, True)
    assert s.n_timeouts == 1 and s.check_timeout(10 ** 12) is None   # not waiting


def test_lockstep_stale_answer_is_counted_and_not_applied_to_the_next_sample():
    s = lockstep(command_timeout=10 ** 12)
    now, applied = 0, []

    def value(k):
        return 0.01 * k

    for k in range(20):
        s.published(now)
        if k == 10:
            now += 10_000_000
            tick = s.check_timeout(now)            # sample 10 times out, holds value(9)
        else:
            if k == 11:
                assert s.command(value(10), now + 1) is None   # the late answer to 10: stale
            tick = s.command(value(k), now + 2)
        applied.append(tick.command)
        now += 100
    expected = [value(k) for k in range(20)]
    expected[10] = expected[9]
    assert applied == expected
    assert s.n_timeouts == 1 and s.n_stale == 1


def test_lockstep_watchdog_counts_the_time_waited_in_timeouts():
    # command_timeout 20 ms, timeouts of 10 ms: silence after j timeouts is j T_s + j * 10 ms
    s = lockstep(command_timeout=20 * T, timeout=10 * T)
    s.published(0)
    s.command(0.25, 1)
    now, ticks = 1, []
    for _ in range(5):
        s.published(now)
        now += 10 * T
        ticks.append(s.check_timeout(now))
    # the command was for sample 0; sample 1: silence 1 T_s + 10 ms -> held; sample 2:
    # 2 T_s + 20 ms >= 20 ms -> centred (after 2 timeouts, not after 20 samples)
    assert [t.command for t in ticks] == [0.25, 0.0, 0.0, 0.0, 0.0]
    assert [t.tripped for t in ticks] == [False, True, False, False, False]
    assert ticks[1].silence_ns == 2 * T + 20 * T
    assert s.n_watchdog == 1 and s.watchdog_active
    # an answer releases it and applies at once
    s.published(now)
    t = s.command(-0.1, now + 5)
    assert t.command == -0.1 and not s.watchdog_active


def test_lockstep_timeouts_drive_the_health_level():
    th = HealthThresholds(window=100, warn_fraction=0.01, error_fraction=0.1)
    s = LockstepScheduler(T, 10 ** 12, 1000, thresholds=th)
    now = 0
    for k in range(100):
        s.published(now)
        if k % 10 == 5:
            now += 1000
            s.check_timeout(now)
        else:
            s.command(0.0, now)
    assert s.n_timeouts == 10
    assert s.health.late_fraction == pytest.approx(0.1) and s.health.level()[0] == ERROR


def test_lockstep_timeouts_while_the_watchdog_holds_do_not_count_as_late():
    th = HealthThresholds(window=100, warn_fraction=0.01, error_fraction=0.1)
    s = LockstepScheduler(T, 3 * T, 1000, thresholds=th)
    s.published(0)
    s.check_timeout(1000)                     # before any command: not counted
    assert s.n_timeouts == 1 and s.health.late_fraction == 0.0
    s.published(1000)
    assert s.command(0.1, 1500) is None       # the late answer to sample 0: stale
    assert s.command(0.1, 1600).k == 1        # the answer to sample 1
    now = 2000
    for _ in range(50):                       # then the controller dies
        s.published(now)
        now += 1000
        s.check_timeout(now)
    # silence (k - 1) T_s + waited reaches 3 ms at sample 4, which trips and counts: the
    # late samples are 2, 3, 4; the 47 timeouts after it are not late
    assert s.n_timeouts == 51 and s.n_watchdog == 1
    assert s.health.late_fraction == pytest.approx(0.03)


def test_lockstep_a_dropped_answer_leaves_every_later_answer_stale_as_documented():
    s = lockstep(command_timeout=10 ** 12, timeout=1000)
    now, late = 0, []
    for k in range(20):
        s.published(now)
        tick = None if k == 5 else s.command(0.1 * k, now + 1)
        if tick is None:
            now += 1000
            tick = s.check_timeout(now)
        late.append(tick.late)
        now += 10
    assert late == [False] * 5 + [True] * 15
    assert s.n_stale == 14 and s.n_timeouts == 15
