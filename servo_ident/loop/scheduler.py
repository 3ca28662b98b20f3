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
When the plant samples: the scheduler core of both time modes (docs/design.md, "Time").

No ROS and no clock of its own: every call takes the time ``now_ns`` from the caller (the
node passes the steady clock, tests a fake one), and the schedulers answer with the
:class:`Tick` s to run. Running a tick is the caller's part: ``rig.read()``, publish,
``rig.write(tick.command)`` (:mod:`servo_ident.loop.rig`).

Samples and stamps
    Sample ``k`` is the instant ``t_k = start + k T_s``; its stamp is exactly that, always
    (``origin + k T_s`` when the stamps are on another clock than the deadlines).
    The command *for* sample ``k`` is the one the D/A holds over ``[t_k, t_k + T_s)``.

Realtime (:class:`RealtimeScheduler`)
    Absolute deadlines: sample ``k`` is due at ``t_k``; :meth:`~RealtimeScheduler.due` returns
    every sample due by ``now`` (a caller that wakes late runs the overdue ones at once).
    Zero-order hold: sample ``k`` applies the latest command that arrived at or before ``t_k``
    (arrival times are the ``now_ns`` given to :meth:`~RealtimeScheduler.command`), so a late
    wake-up does not change what each sample applies. The command for sample ``k`` is *late*
    when none arrived in ``(t_{k-1}, t_k]``: the sample holds the previous one and counts.
    Not counted: before the first command ever, and while the watchdog holds the valve.
    Skipped samples: when more than ``max_catch_up`` samples are due at once the loop has
    fallen behind; the oldest are skipped (counted, never run) and the newest
    ``max_catch_up`` run. A skipped sample's instant is not reused: the count ``k`` advances
    over the skipped samples, so stamps stay ``start + k T_s`` and track the wall clock, and
    the stream shows a gap of the skipped samples (which the identifier's pairing counts).
    On the simulated rig the physics does not run over the skipped interval.

Lockstep (:class:`LockstepScheduler`)
    Stamps start at 0. Sample ``k`` is published (:meth:`~LockstepScheduler.published`), then
    the scheduler waits: the first valid command after that is the command for sample ``k``
    and advances (one :class:`Tick`); if none came ``timeout_ns`` after publishing,
    :meth:`~LockstepScheduler.check_timeout` advances holding the previous command and
    counts a timeout. The controller answers every sample in order, so the scheduler counts
    the answers it is owed: the late answer to a timed-out sample is *stale*, counted and
    not applied (it only becomes the value held on the next timeout). The command carries
    no sample index (std_msgs/Float64), so a controller that drops an answer altogether
    (rather than sending it late) leaves every later answer counted stale: each sample then
    times out, and the health level shows it as 100 % late.

Watchdog (both modes)
    Silence is ``(k - k_c) T_s`` for sample ``k`` and the sample ``k_c`` the latest valid
    command was for, plus, in lockstep, the time waited out in timeouts since that command
    (so a dead controller is noticed within ``command_timeout + lockstep_timeout``, not
    after ``command_timeout / T_s`` timeouts). Once silence reaches ``command_timeout`` the
    safe command 0 (valve centred: no flow to the chambers but the leakage) is applied
    until a command arrives; the trip is counted and reported once (``Tick.tripped``).

Health (:class:`HealthMonitor`)
    Over a sliding window of the last ``window`` samples, the fraction of samples whose
    command was late (realtime) or timed out (lockstep), and the fraction of skipped
    samples. The level is ERROR when either reaches ``error_fraction``, else WARN when either
    reaches ``warn_fraction``, else OK. Before the window has filled, the samples not yet
    run count as on time (a single early late sample is not 100 %). As with the realtime
    late count, no sample counts before the first command or while the watchdog holds the
    valve (the controller is absent, which the watchdog reports); ``n_timeouts`` counts
    every timeout. While the watchdog holds, the level judges the skipped samples only:
    the late samples that led to the trip are that same absence (100 ms of silence is 10 %
    of a 1000-sample window), reported as the watchdog's WARN.
"""

from collections import deque
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Tuple

OK, WARN, ERROR = 0, 1, 2
"""Health levels, the values of diagnostic_msgs/DiagnosticStatus."""

LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR'}
#: A realtime wake-up runs at most this many overdue samples; older ones are skipped.
MAX_CATCH_UP = 100
SAFE_COMMAND = 0.0
"""The watchdog's command: valve centred."""

_ON_TIME, _LATE, _SKIPPED = 0, 1, 2


@dataclass(frozen=True)
class HealthThresholds:
    """Where the health level changes (module docstring, "Health")."""

    window: int = 1000
    warn_fraction: float = 0.01
    error_fraction: float = 0.10

    def __post_init__(self) -> None:
        """Refuse a window below 1 or fractions outside ``0 < warn <= error <= 1``."""
        if int(self.window) != self.window or self.window < 1:
            raise ValueError(f'window must be a positive whole number of samples, got '
                             f'{self.window}')
        if not 0.0 < self.warn_fraction <= self.error_fraction <= 1.0:
            raise ValueError(f'need 0 < warn_fraction ({self.warn_fraction:g}) <= '
                             f'error_fraction ({self.error_fraction:g}) <= 1')


class HealthMonitor:
    """Late and skipped fractions over the last ``window`` samples, and the level."""

    def __init__(self, thresholds: HealthThresholds = HealthThresholds()) -> None:
        self._thresholds = thresholds
        self._samples: deque = deque(maxlen=thresholds.window)
        self._counts = [0, 0, 0]

    @property
    def thresholds(self) -> HealthThresholds:
        """Return the thresholds in force."""
        return self._thresholds

    def set_thresholds(self, thresholds: HealthThresholds) -> None:
        """Change the thresholds; a new window keeps the most recent samples."""
        self._thresholds = thresholds
        self._samples = deque(self._samples, maxlen=thresholds.window)
        self._counts = [0, 0, 0]
        for code in self._samples:
            self._counts[code] += 1

    def record(self, late: bool) -> None:
        """Record one sample that ran, late or on time."""
        self._push(_LATE if late else _ON_TIME)

    def record_skipped(self, n: int) -> None:
        """Record ``n`` skipped samples (only the last ``window`` of them matter)."""
        for _ in range(min(n, self._thresholds.window)):
            self._push(_SKIPPED)

    def _push(self, code: int) -> None:
        if len(self._samples) == self._samples.maxlen:
            self._counts[self._samples[0]] -= 1
        self._samples.append(code)
        self._counts[code] += 1

    @property
    def late_fraction(self) -> float:
        """Return the late samples over the window length."""
        return self._counts[_LATE] / self._thresholds.window

    @property
    def skipped_fraction(self) -> float:
        """Return the skipped samples over the window length."""
        return self._counts[_SKIPPED] / self._thresholds.window

    def level(self, count_late: bool = True) -> Tuple[int, str]:
        """
        Return ``(OK | WARN | ERROR, reason)``; the reason is '' at OK.

        ``count_late`` False judges the skipped samples only (while the watchdog holds the
        valve, the late samples that led to it are the controller's absence, which the
        watchdog reports).
        """
        th = self._thresholds
        worst = max(self.late_fraction if count_late else 0.0, self.skipped_fraction)
        level = ERROR if worst >= th.error_fraction else WARN if worst >= th.warn_fraction else OK
        if level == OK:
            return OK, ''
        limit = th.error_fraction if level == ERROR else th.warn_fraction
        return level, (f'late {100 * self.late_fraction:.1f} %, skipped '
                       f'{100 * self.skipped_fraction:.1f} % of the last {th.window} samples '
                       f'(>= {100 * limit:g} %)')


@dataclass(frozen=True)
class Tick:
    """
    One sample to run: read the rig, publish with ``stamp_ns``, write ``command``.

    ``late`` says the sample's command did not come in time (realtime: none arrived in the
    sample period; lockstep: the wait timed out); ``tripped`` that the watchdog tripped at
    this sample (report it once), after ``silence_ns`` without a valid command;
    ``released`` that a command ended the watchdog's hold since the previous tick.
    """

    k: int
    stamp_ns: int
    command: float
    late: bool = False
    tripped: bool = False
    silence_ns: int = 0
    released: bool = False


class _Scheduler:
    """What both modes share: the held command, the watchdog, counters, health."""

    def __init__(self, sample_time_ns: int, start_ns: int, command_timeout_ns: int,
                 thresholds: HealthThresholds, stamp_origin_ns: Optional[int] = None) -> None:
        if sample_time_ns <= 0 or command_timeout_ns <= 0:
            raise ValueError('sample_time_ns and command_timeout_ns must be positive')
        self.sample_time_ns = int(sample_time_ns)
        self.start_ns = int(start_ns)
        self.stamp_origin_ns = self.start_ns if stamp_origin_ns is None else int(stamp_origin_ns)
        self.command_timeout_ns = int(command_timeout_ns)
        self.health = HealthMonitor(thresholds)
        self.k = 0                   # the next sample to run (lockstep: the one awaited)
        self.held = 0.0              # the latest valid command
        self.last_command_k = 0      # the sample the latest valid command was for
        self.watchdog_active = False
        self.n_commands = 0          # valid commands received
        self.n_late = 0              # samples whose command was late (realtime)
        self.n_skipped = 0           # samples skipped, never run (realtime)
        self.n_timeouts = 0          # samples advanced after the timeout (lockstep)
        self.n_stale = 0             # late answers to timed-out samples, not applied
        self.n_watchdog = 0          # watchdog trips
        self._waited_ns = 0          # lockstep: time waited out in timeouts since a command
        self._released = False       # a command ended the watchdog's hold (not yet ticked)

    def deadline_ns(self, k: int) -> int:
        """Return the instant of sample ``k`` on the caller's clock: ``start + k T_s``."""
        return self.start_ns + k * self.sample_time_ns

    def stamp_ns(self, k: int) -> int:
        """Return the stamp of sample ``k``: ``origin + k T_s`` (module docstring)."""
        return self.stamp_origin_ns + k * self.sample_time_ns

    def _accept(self, command: float, k: int) -> None:
        self.n_commands += 1
        self.held = float(command)
        self.last_command_k = k
        self._waited_ns = 0
        self._released = self._released or self.watchdog_active
        self.watchdog_active = False

    def _tick(self, k: int, late: bool) -> Tick:
        """Return sample ``k``'s tick: the held command or, after the silence limit, 0."""
        silence = (k - self.last_command_k) * self.sample_time_ns + self._waited_ns
        released, self._released = self._released, False
        if silence < self.command_timeout_ns:
            return Tick(k, self.stamp_ns(k), self.held, late, False, silence, released)
        tripped = not self.watchdog_active
        if tripped:
            self.watchdog_active = True
            self.n_watchdog += 1
        return Tick(k, self.stamp_ns(k), SAFE_COMMAND, late, tripped, silence, released)

    def counters(self) -> Dict[str, Any]:
        """Return the counters and the health, by their /diagnostics names."""
        level, _ = self.health.level()
        return {'sample': self.k, 'health': LEVEL_NAMES[level],
                'watchdog_active': self.watchdog_active, 'watchdog_trips': self.n_watchdog,
                'commands': self.n_commands, 'late_commands': self.n_late,
                'skipped_samples': self.n_skipped, 'lockstep_timeouts': self.n_timeouts,
                'stale_commands': self.n_stale, 'late_fraction': self.health.late_fraction,
                'skipped_fraction': self.health.skipped_fraction}

    @property
    def silence_ns(self) -> int:
        """Return the watchdog's silence at the next sample [ns]."""
        return (self.k - self.last_command_k) * self.sample_time_ns + self._waited_ns


class RealtimeScheduler(_Scheduler):
    """
    Absolute deadlines ``start + k T_s`` and zero-order hold (module docstring, "Realtime").

    Parameters
    ----------
    sample_time_ns, start_ns : int
        ``T_s`` and the instant of sample 0, on the caller's clock [ns].
    command_timeout_ns : int
        The watchdog's silence limit [ns].
    thresholds : HealthThresholds
        The health window and levels.
    max_catch_up : int
        Most overdue samples run by one :meth:`due`; older ones are skipped.
    stamp_origin_ns : int, optional
        The stamp of sample 0 when the stamps are on another clock than the deadlines (the
        node: deadlines on the steady clock, stamps in ROS time); default ``start_ns``.

    """

    def __init__(self, sample_time_ns: int, start_ns: int, command_timeout_ns: int,
                 thresholds: HealthThresholds = HealthThresholds(),
                 max_catch_up: int = MAX_CATCH_UP,
                 stamp_origin_ns: Optional[int] = None) -> None:
        super().__init__(sample_time_ns, start_ns, command_timeout_ns, thresholds,
                         stamp_origin_ns)
        if max_catch_up < 1:
            raise ValueError(f'max_catch_up must be at least 1, got {max_catch_up}')
        self.max_catch_up = int(max_catch_up)
        self._pending: deque = deque()   # (arrival_ns, command) not yet taken by a sample

    def start_at(self, start_ns: int, stamp_origin_ns: Optional[int] = None) -> None:
        """
        Move sample 0 to ``start_ns`` (and its stamp to ``stamp_origin_ns``) before it runs.

        For a caller whose loop begins later than it built the scheduler (a node is built,
        then spun): the time in between is not a stretch of skipped samples.
        """
        if self.k != 0:
            raise RuntimeError('start_at: the loop has already run')
        self.start_ns = int(start_ns)
        self.stamp_origin_ns = self.start_ns if stamp_origin_ns is None else int(stamp_origin_ns)

    def command(self, command: float, now_ns: int) -> None:
        """Take a valid command that arrived at ``now_ns``; samples due after it apply it."""
        self._pending.append((int(now_ns), float(command)))

    def next_deadline_ns(self) -> int:
        """Return the instant of the next sample to run, on the caller's clock."""
        return self.deadline_ns(self.k)

    def due(self, now_ns: int) -> List[Tick]:
        """Return the samples due by ``now_ns`` (oldest first), skipping beyond the cap."""
        last_due = (int(now_ns) - self.start_ns) // self.sample_time_ns
        backlog = last_due - self.k + 1
        if backlog <= 0:
            return []
        if backlog > self.max_catch_up:
            skipped = backlog - self.max_catch_up
            self._take_until(self.k + skipped - 1)
            self.k += skipped
            self.n_skipped += skipped
            self.health.record_skipped(skipped)
        ticks = []
        while self.k <= last_due:
            ticks.append(self._run(self.k))
            self.k += 1
        return ticks

    def _take_until(self, k: int) -> bool:
        """Take the commands that arrived by ``t_k`` (the latest is held); True if any."""
        deadline, fresh = self.deadline_ns(k), False
        while self._pending and self._pending[0][0] <= deadline:
            arrival, u = self._pending.popleft()
            # the sample it is for: the first whose instant is at or after its arrival (k
            # itself unless it was taken over skipped samples)
            self._accept(u, max(-(-(arrival - self.start_ns) // self.sample_time_ns), 0))
            fresh = True
        return fresh

    def _run(self, k: int) -> Tick:
        had_commands = self.n_commands > 0
        fresh = self._take_until(k)
        late = had_commands and not fresh and not self.watchdog_active
        if late:
            self.n_late += 1
        self.health.record(late)
        return self._tick(k, late)


class LockstepScheduler(_Scheduler):
    """
    Advance on the command for the current sample, or a timeout (module docstring).

    Parameters
    ----------
    sample_time_ns : int
        ``T_s`` [ns]; stamps are ``k T_s`` (``start_ns`` 0).
    command_timeout_ns : int
        The watchdog's silence limit [ns].
    timeout_ns : int
        How long to wait for a sample's command after publishing it [ns, caller's clock].
    thresholds : HealthThresholds
        The health window and levels (timeouts count as late samples).

    """

    def __init__(self, sample_time_ns: int, command_timeout_ns: int, timeout_ns: int,
                 thresholds: HealthThresholds = HealthThresholds()) -> None:
        super().__init__(sample_time_ns, 0, command_timeout_ns, thresholds)
        self.timeout_ns = int(timeout_ns)
        self.awaiting = False
        self._owed = 0
        self._published_ns: Optional[int] = None

    def published(self, now_ns: int) -> int:
        """Note that sample ``k`` went out at ``now_ns``; return its stamp."""
        self.awaiting = True
        self._owed += 1
        self._published_ns = int(now_ns)
        return self.stamp_ns(self.k)

    def command(self, command: float, now_ns: int) -> Optional[Tick]:
        """Take a valid command; return the tick it completes, or None (stale or early)."""
        self._accept(command, self.k)  # a sign of life for the watchdog, stale or not
        if self._owed > 1:
            # the late answer to a sample that timed out: applying it to the current sample
            # would shift every later command by one sample; it is only the value held on
            # the next timeout
            self._owed -= 1
            self.n_stale += 1
            return None
        self._owed = 0
        return self._advance(late=False) if self.awaiting else None

    def timeout_left_ns(self, now_ns: int) -> Optional[int]:
        """Return how long until the current wait times out (None when not waiting)."""
        if not self.awaiting:
            return None
        return max(self._published_ns + self.timeout_ns - int(now_ns), 0)

    def check_timeout(self, now_ns: int) -> Optional[Tick]:
        """Advance holding the previous command if the wait has timed out; else None."""
        if not self.awaiting:
            return None
        waited = int(now_ns) - self._published_ns
        if waited < self.timeout_ns:
            return None
        self.n_timeouts += 1
        self._waited_ns += waited
        return self._advance(late=True)

    def _advance(self, late: bool) -> Tick:
        self.awaiting = False
        counted = late and self.n_commands > 0 and not self.watchdog_active
        tick = self._tick(self.k, late)
        if self.watchdog_active:
            self._owed = 0  # the controller counts as absent: nothing it sent is owed
        self.health.record(counted)
        self.k += 1
        return tick
