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
What ``servo-ident watch`` shows, without ROS: the :class:`WatchState` model and :func:`render`.

:class:`~servo_ident.watch.Watcher` converts every message at the boundary and calls one
``on_*`` method of :class:`WatchState` with plain numbers and the receive time (a monotonic
clock in seconds). The state keeps the latest values, windows of the last ``window`` seconds
(a-priori error, tracking error, per-topic arrival times for the rates) and coarse trends
(one point every ``trend_period`` seconds) for the sparklines. :func:`render` turns a state
into the text of one screen, each line at most ``width`` characters, as a pure function of
the state and ``now``: what the unit tests check is exactly what the terminal shows.

The command-line options of the verb live here too (:func:`add_arguments`), so that
``servo-ident --help`` works where rclpy is not installed.
"""

import argparse
from collections import deque
from dataclasses import dataclass, field
import math
import textwrap
from typing import Deque, Dict, List, Mapping, Optional, Sequence, Tuple

#: Role -> (default topic, what it carries). Every name can be overridden on the command line.
TOPICS: Dict[str, Tuple[str, str]] = {
    'theta': ('/servo/ident/theta', 'identified [a1..a_na, b1..b_nb]'),
    'lambda': ('/servo/ident/lambda', 'forgetting factor'),
    'error': ('/servo/ident/error', 'a-priori prediction error'),
    'gains': ('/servo/miac/gains', 'MIAC [kp, ki, kd]'),
    'reference': ('/servo/reference', 'position reference'),
    'joint_states': ('/servo/joint_states', 'plant position, velocity, force'),
    'miac_state': ('/servo/miac/state', 'MIAC per-cycle record (exact tracking error)'),
    'pressure_a': ('/servo/pressure_a', 'chamber A pressure'),
    'pressure_b': ('/servo/pressure_b', 'chamber B pressure'),
    'diagnostics': ('/diagnostics', 'health of every node'),
}
LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
SPARK = '\u2581\u2582\u2583\u2584\u2585\u2586\u2587\u2588'
SPARK_ASCII = '_.-~=+*#'
#: Arrival times kept per topic for its rate (bounds memory at high rates).
RATE_CAP = 4096
#: Samples kept in a statistics window at most (a 2 s window at 1 kHz holds 2000).
WINDOW_CAP = 20000


# ------------------------------------------------------------------------ model pieces
class TopicStats:
    """Arrivals on one topic: count, last receive time and the rate over a window."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.count = 0
        self.first: Optional[float] = None
        self.last: Optional[float] = None
        self._times: Deque[float] = deque(maxlen=RATE_CAP)

    def note(self, now: float) -> None:
        """Count one message received at ``now``."""
        self.count += 1
        if self.first is None:
            self.first = now
        self.last = now
        self._times.append(now)

    def age(self, now: float) -> float:
        """Return the seconds since the last message; inf when none came."""
        return math.inf if self.last is None else max(now - self.last, 0.0)

    def rate(self, now: float, window: float) -> float:
        """
        Return the message rate [Hz] over the last ``window`` seconds before ``now``.

        A topic that started less than ``window`` ago is rated as (n - 1) intervals since
        its first message (nan after one message); when more than :data:`RATE_CAP` messages
        fall in the window the rate is taken over the span of the kept arrivals.
        """
        times = self._times
        while times and times[0] < now - window:
            times.popleft()
        n = len(times)
        if n == 0:
            return 0.0
        if n == times.maxlen:
            span = times[-1] - times[0]
            return (n - 1) / span if span > 0.0 else math.inf
        if self.first >= now - window:
            return (n - 1) / (now - self.first) if n > 1 and now > self.first else math.nan
        return n / window


class Window:
    """Values received during the last ``seconds``: RMS and largest magnitude."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self._items: Deque[Tuple[float, float]] = deque(maxlen=WINDOW_CAP)

    def push(self, now: float, value: float) -> None:
        """Add ``value`` received at ``now``; forget what is older than the window."""
        items = self._items
        items.append((now, value))
        limit = now - self.seconds
        while items[0][0] < limit:
            items.popleft()

    def values(self, now: float) -> List[float]:
        """Return the values of the window that ends at ``now``."""
        limit = now - self.seconds
        return [v for t, v in self._items if t >= limit]

    def rms(self, now: float) -> float:
        """Return the root mean square of the window's values (nan when empty)."""
        vs = self.values(now)
        return math.sqrt(math.fsum(v * v for v in vs) / len(vs)) if vs else math.nan

    def peak(self, now: float) -> float:
        """Return the largest magnitude of the window's values (nan when empty)."""
        vs = self.values(now)
        return max(abs(v) for v in vs) if vs else math.nan


class Trend:
    """
    A coarse history for a sparkline: one point per ``period`` seconds, ``points`` kept.

    A point is the mean of the values pushed during its period, or their RMS with
    ``rms=True``; periods without a value are nan (a gap in the line).
    """

    def __init__(self, period: float, points: int, rms: bool = False) -> None:
        if not period > 0.0:
            raise ValueError(f'trend period must be > 0 s, got {period}')
        if points < 1:
            raise ValueError(f'trend points must be >= 1, got {points}')
        self.period = period
        self.rms = rms
        self._closed: Deque[float] = deque(maxlen=points)
        self._bucket: Optional[int] = None
        self._sum = 0.0
        self._n = 0

    def push(self, now: float, value: float) -> None:
        """Add a value received at ``now``."""
        bucket = math.floor(now / self.period)
        if bucket != self._bucket:
            self._roll(bucket)
        self._sum += value * value if self.rms else value
        self._n += 1

    def _roll(self, bucket: int) -> None:
        if self._bucket is not None:
            self._closed.append(self._point())
            missing = min(bucket - self._bucket - 1, self._closed.maxlen)
            self._closed.extend([math.nan] * max(missing, 0))
        self._bucket, self._sum, self._n = bucket, 0.0, 0

    def _point(self) -> float:
        if not self._n:
            return math.nan
        mean = self._sum / self._n
        return math.sqrt(mean) if self.rms else mean

    def series(self, now: Optional[float] = None) -> List[float]:
        """Return the points, oldest first, the period in progress last."""
        if self._bucket is None:
            return []
        out = list(self._closed) + [self._point()]
        if now is not None:  # periods that passed without a value since the last push
            silent = math.floor(now / self.period) - self._bucket
            out.extend([math.nan] * min(max(silent, 0), self._closed.maxlen))
        return out[-self._closed.maxlen:]


@dataclass
class Status:
    """One DiagnosticStatus as received: level, message, key/values and when."""

    name: str
    level: int
    message: str
    values: Dict[str, str]
    received: float


@dataclass
class WatchState:
    """
    Everything the live view shows, fed by the Watcher's callbacks (or by a test).

    Parameters
    ----------
    topics
        Role -> topic name (:data:`TOPICS` roles); the defaults when empty.
    window
        Seconds of the recent statistics (error RMS and max, message rates).
    stale_after
        A topic with no message for longer than this is marked stale [s].
    trend_period, trend_points
        Sparkline resolution: one point per period, this many points.
    started
        Receive-clock time the watch started (for the uptime in the header).
    domain_id
        ROS domain shown in the header.
    subscribed
        The roles the watcher subscribes to (None: all). Quantities of a role not
        subscribed (or never heard) are taken from /diagnostics where a node reports them.

    """

    topics: Mapping[str, str] = field(default_factory=dict)
    window: float = 2.0
    stale_after: float = 2.0
    trend_period: float = 0.5
    trend_points: int = 60
    started: float = 0.0
    domain_id: Optional[int] = None
    subscribed: Optional[Sequence[str]] = None

    def __post_init__(self) -> None:
        for name, value in (('window', self.window), ('stale_after', self.stale_after)):
            if not value > 0.0:
                raise ValueError(f'{name} must be > 0 s, got {value}')
        unknown = sorted((set(self.topics) | set(self.subscribed or ())) - set(TOPICS))
        if unknown:
            raise ValueError(f'unknown topic roles {unknown} (known: {", ".join(TOPICS)})')
        self.topics = {role: self.topics.get(role, default)
                       for role, (default, _) in TOPICS.items()}
        self.stats = {role: TopicStats(name) for role, name in self.topics.items()}
        self.theta: Optional[Tuple[float, ...]] = None
        self.theta_labels: Tuple[str, ...] = ()
        self.theta_trends: List[Trend] = []
        self.lam = math.nan
        self.errors = Window(self.window)
        self.gains: Optional[Tuple[float, ...]] = None
        self.gain_labels: Tuple[str, ...] = ('kp', 'ki', 'kd')
        self.reference = math.nan
        self.position = math.nan
        self.velocity = math.nan
        self.force = math.nan
        self.pressure_a = math.nan
        self.pressure_b = math.nan
        self.command = math.nan
        self.tracking = Window(self.window)
        self.tracking_trend = Trend(self.trend_period, self.trend_points, rms=True)
        self.tracking_source = ''
        self.statuses: Dict[str, Status] = {}
        self.subscribed = tuple(TOPICS if self.subscribed is None else self.subscribed)
        #: Roles whose values last came from /diagnostics instead of their topic.
        self.from_diagnostics: set = set()
        self.error_rms_reported = math.nan   # the identifier's, over its whiteness window
        self.error_samples_reported = ''

    # -- inputs (one per topic role) ---------------------------------------------------

    def on_theta(self, now: float, values: Sequence[float],
                 labels: Sequence[str] = ()) -> None:
        """Take an estimate; ``labels`` name its elements (layout label split at commas)."""
        self._heard('theta', now)
        self._set_theta(now, values, labels)

    def _set_theta(self, now: float, values: Sequence[float], labels: Sequence[str]) -> None:
        theta = tuple(values)
        if len(labels) != len(theta):
            labels = self._diagnosed_labels(len(theta))
        if len(theta) != len(self.theta_trends) or tuple(labels) != self.theta_labels:
            self.theta_trends = [Trend(self.trend_period, self.trend_points) for _ in theta]
        self.theta = theta
        self.theta_labels = tuple(labels)
        for trend, v in zip(self.theta_trends, theta):
            trend.push(now, v)

    def _diagnosed_labels(self, n: int) -> Tuple[str, ...]:
        status = self.status('identifier')
        labels = tuple(status.values.get('labels', '').split(',')) if status else ()
        return labels if len(labels) == n else tuple(f'theta[{i}]' for i in range(n))

    def on_lambda(self, now: float, value: float) -> None:
        """Take the forgetting factor of the latest update."""
        self._heard('lambda', now)
        self.lam = value

    def on_error(self, now: float, value: float) -> None:
        """Take one a-priori prediction error."""
        self._heard('error', now)
        if math.isfinite(value):
            self.errors.push(now, value)

    def on_gains(self, now: float, values: Sequence[float],
                 labels: Sequence[str] = ()) -> None:
        """Take the MIAC gains in use."""
        self._heard('gains', now)
        self.gains = tuple(values)
        if len(labels) == len(self.gains):
            self.gain_labels = tuple(labels)

    def on_reference(self, now: float, value: float) -> None:
        """Take the position reference; without the MIAC record, e = r - latest position."""
        self._heard('reference', now)
        self.reference = value
        if not self._miac_state_fresh(now) and math.isfinite(self.position):
            self._track(now, value - self.position, 'r - y')

    def on_joint_state(self, now: float, position: float, velocity: float = math.nan,
                       force: float = math.nan) -> None:
        """Take the plant's measured position, velocity and load force."""
        self._heard('joint_states', now)
        self.position, self.velocity, self.force = position, velocity, force

    def on_miac_state(self, now: float, values: Sequence[float],
                      labels: Sequence[str]) -> None:
        """Take the MIAC's per-cycle record: its error is the exact tracking error."""
        self._heard('miac_state', now)
        record = dict(zip(labels, values))
        if 'command' in record:
            self.command = record['command']
        if 'error' in record:
            self._track(now, record['error'], 'miac')

    def on_pressure(self, now: float, chamber: str, value: float) -> None:
        """Take a chamber pressure [Pa]; ``chamber`` is ``'a'`` or ``'b'``."""
        if chamber not in ('a', 'b'):
            raise ValueError(f"chamber must be 'a' or 'b', got {chamber!r}")
        self._heard('pressure_' + chamber, now)
        setattr(self, 'pressure_' + chamber, value)

    def on_diagnostics(self, now: float, statuses: Sequence[Status]) -> None:
        """Take a DiagnosticArray's statuses (each replaces the one of its name)."""
        self._heard('diagnostics', now)
        for status in statuses:
            self.statuses[status.name] = status
            self._fill_from(status, now)

    def _heard(self, role: str, now: float) -> None:
        self.stats[role].note(now)
        self.from_diagnostics.discard(role)

    def _silent(self, role: str) -> bool:
        """Return True when ``role``'s own topic has never been heard."""
        return self.stats[role].count == 0

    def _fill_from(self, status: Status, now: float) -> None:
        """Take what a node reports on /diagnostics for the roles whose topics are silent."""
        v, filled = status.values, self.from_diagnostics
        if status.name.startswith('identifier') and 'theta' in v:
            if self._silent('theta'):
                theta = [_number(x) for x in v['theta'].split(',')]
                self._set_theta(now, theta, v.get('labels', '').split(','))
                filled.add('theta')
            if self._silent('lambda') and 'lambda' in v:
                self.lam = _number(v['lambda'])
                filled.add('lambda')
            self.error_rms_reported = _number(v.get('error_rms'))
            self.error_samples_reported = v.get('whiteness_samples', '')
        elif status.name.startswith('miac') and 'kp' in v and self._silent('gains'):
            self.gains = tuple(_number(v.get(k)) for k in ('kp', 'ki', 'kd'))
            filled.add('gains')
        elif status.name.startswith('plant') and 'position' in v:
            if self._silent('joint_states'):
                self.position = _number(v['position'])
                self.velocity = _number(v.get('velocity'))
                filled.add('joint_states')
            for chamber in ('a', 'b'):
                if self._silent('pressure_' + chamber):
                    setattr(self, 'pressure_' + chamber, _number(v.get('pressure_' + chamber)))
                    filled.add('pressure_' + chamber)
            if self._silent('miac_state'):
                self.command = _number(v.get('applied_command'))
                filled.add('miac_state')

    def _miac_state_fresh(self, now: float) -> bool:
        return self.stats['miac_state'].age(now) <= self.stale_after

    def _track(self, now: float, error: float, source: str) -> None:
        if math.isfinite(error):
            self.tracking.push(now, error)
            self.tracking_trend.push(now, error)
            self.tracking_source = source

    # -- queries ------------------------------------------------------------------------

    def status(self, prefix: str) -> Optional[Status]:
        """Return the newest status whose name starts with ``prefix`` (e.g. ``'miac'``)."""
        found = [s for name, s in self.statuses.items() if name.startswith(prefix)]
        return max(found, key=lambda s: s.received) if found else None

    def settled(self, now: float) -> bool:
        """
        Return True when a topic has been heard and every one heard for a full ``window``.

        The end condition of ``--once``: the snapshot's rates and RMS values then cover a
        whole window on every topic that is flowing.
        """
        firsts = [st.first for st in self.stats.values() if st.first is not None]
        return bool(firsts) and now - max(firsts) >= self.window

    def stale(self, role: str, now: float) -> bool:
        """Return True when the topic of ``role`` has been silent beyond ``stale_after``."""
        return self.stats[role].age(now) > self.stale_after


# ------------------------------------------------------------------------ rendering
def sparkline(values: Sequence[float], width: int, ascii_only: bool = False) -> str:
    """
    Return the last ``width`` values as a line of block characters, scaled min..max.

    nan draws a blank; a constant series draws the middle level.
    """
    chars = SPARK_ASCII if ascii_only else SPARK
    values = list(values)[-width:] if width > 0 else []
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return ' ' * len(values)
    low, high = min(finite), max(finite)
    top = len(chars) - 1
    out = []
    for v in values:
        if not math.isfinite(v):
            out.append(' ')
        elif high > low:
            out.append(chars[int(round((v - low) / (high - low) * top))])
        else:
            out.append(chars[top // 2])
    return ''.join(out)


def fmt(value: Optional[float], spec: str = '.5g', unit: str = '') -> str:
    """Return a number formatted with ``spec`` (and a unit), '-' when missing or nan."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return '-'
    text = format(value, spec)
    return f'{text} {unit}' if unit else text


def _number(text: Optional[str]) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _age(seconds: float) -> str:
    if math.isinf(seconds):
        return 'never'
    return f'{seconds:.1f} s ago' if seconds >= 0.95 else f'{seconds * 1e3:.0f} ms ago'


class _Lines:
    """The lines of a screen, cut to the width."""

    def __init__(self, width: int) -> None:
        self.width = width
        self.lines: List[str] = []

    def add(self, text: str = '') -> None:
        self.lines.append(text.rstrip()[:self.width])

    def wrap(self, head: str, text: str, max_lines: int = 2) -> None:
        """Add ``head + text``, wrapped under the head on at most ``max_lines`` lines."""
        room = max(self.width - len(head), 10)
        parts = textwrap.wrap(text, room) or ['']
        if len(parts) > max_lines:
            parts = parts[:max_lines - 1] + [textwrap.shorten(
                ' '.join(parts[max_lines - 1:]), room, placeholder=' ...')]
        for i, part in enumerate(parts):
            self.add((head if i == 0 else ' ' * len(head)) + part)

    def rule(self, title: str, note: str = '') -> None:
        head = f'{title} '
        tail = f' {note}' if note else ''
        self.add(head + '-' * max(self.width - len(head) - len(tail), 3) + tail)

    def text(self) -> str:
        return '\n'.join(self.lines) + '\n'


def _section_note(state: WatchState, roles: Sequence[str], now: float, room: int,
                  reported: Sequence[str] = ()) -> str:
    """
    Return the rule's note of a section: stale or silent topics, values from /diagnostics.

    'STALE <topic> 3.2 s' / 'waiting for <topic>' per subscribed role; when they do not fit
    in ``room`` characters, the counts only ('STALE: 2 topics').
    """
    roles = [r for r in roles if r in state.subscribed]
    waiting = [state.stats[r].name for r in roles if state.stats[r].last is None]
    stale = [(state.stats[r].name, state.stats[r].age(now)) for r in roles
             if state.stats[r].last is not None and state.stale(r, now)]
    via = ['values from /diagnostics'] if state.from_diagnostics & set(reported) else []
    notes = [f'STALE {name} {age:.1f} s' for name, age in stale]
    notes += [f'waiting for {name}' for name in waiting]
    text = '; '.join(notes + via)
    if len(text) <= room:
        return text
    short = [f'STALE: {len(stale)} topic{"s" * (len(stale) > 1)}'] if stale else []
    short += [f'waiting for {len(waiting)} topic{"s" * (len(waiting) > 1)}'] if waiting else []
    return '; '.join(short + via)


def _identifier_section(out: _Lines, state: WatchState, now: float, ascii_only: bool) -> None:
    st = state.status('identifier: estimator') or state.status('identifier')
    v = st.values if st else {}
    out.rule('identifier', _section_note(state, ('theta', 'lambda', 'error'), now,
                                         out.width - 20, ('theta', 'lambda')))
    if v:
        model = (f'{v.get("method", "?")} ARX({v.get("na", "?")},{v.get("nb", "?")},'
                 f'{v.get("delay", "?")}) '
                 f'{"frozen" if v.get("frozen") == "True" else "adapting"}, '
                 f'{v.get("n_updates", "?")} updates')
    else:
        model = 'no identifier status on /diagnostics yet'
    bank = state.status('identifier: order bank')
    if bank:
        model += f', best order {bank.values.get("best_order", "?")}'
    out.add(f'  theta   {model}')
    if state.theta is not None:
        name_w = max(len(lab) for lab in state.theta_labels) if state.theta_labels else 5
        spark_w = max(out.width - (4 + name_w + 2 + 13 + 2), 0)
        for label, value, trend in zip(state.theta_labels, state.theta, state.theta_trends):
            line = f'    {label:<{name_w}}  {fmt(value, "13.6g"):>13}'
            if spark_w >= 8:
                line += '  ' + sparkline(trend.series(now), spark_w, ascii_only)
            out.add(line)
    if state.stats['error'].count or not math.isfinite(state.error_rms_reported):
        error = (f'{fmt(state.errors.rms(now), ".3e")}  max {fmt(state.errors.peak(now), ".3e")}'
                 f'  ({state.window:g} s)')
    else:
        error = (f'{fmt(state.error_rms_reported, ".3e")}  (reported, last '
                 f'{state.error_samples_reported or "?"} samples)')
    out.add(f'  lambda  {fmt(state.lam, ".6f")}   a-priori error RMS {error}')
    if v:
        outside = _number(v.get('whiteness_fraction_outside'))
        white = v.get('whiteness', '?')
        if math.isfinite(outside):
            white += f' ({100 * outside:.0f} % of lags out)'
        excited = v.get('excited', 'n/a')
        out.add(f'  health  {white}   excitation '
                f'{fmt(_number(v.get("excitation_min_eig")), ".3g")}'
                + ('' if excited == 'n/a' else f' (excited {excited})')
                + f'   trace(P) {fmt(_number(v.get("trace_P")), ".3g")}')
        always = [('rejected', _sum_fields(v, 'rejected_nonfinite', 'rejected_estimator')),
                  ('malformed', v.get('malformed'))]
        if_any = [('unmatched', v.get('unmatched')), ('gaps', v.get('gaps')),
                  ('late', v.get('late')), ('out of order', v.get('out_of_order')),
                  ('reinit', v.get('reinitialised'))]
        counts = [(k, c) for k, c in always if c is not None]
        counts += [(k, c) for k, c in if_any if c not in (None, '0')]
        out.add('  counts  ' + '  '.join(f'{k} {c}' for k, c in counts)
                + ('  (others 0)' if len(counts) < len(always) + len(if_any) else ''))


def _sum_fields(values: Mapping[str, str], *keys: str) -> Optional[str]:
    numbers = [_number(values[k]) for k in keys if k in values]
    if not numbers:
        return None
    total = sum(numbers)
    return f'{total:.0f}' if math.isfinite(total) else '?'


def _miac_section(out: _Lines, state: WatchState, now: float, ascii_only: bool) -> None:
    st = state.status('miac')
    v = st.values if st else {}
    out.rule('MIAC', _section_note(state, ('gains', 'reference'), now, out.width - 20,
                                   ('gains',)))
    gains = '  '.join(f'{lab} {fmt(g, ".5g")}'
                      for lab, g in zip(state.gain_labels, state.gains or ()))
    out.add(f'  gains   {gains or "-"}')
    if v:
        out.add(f'  source  {v.get("source", "?")}   trusted {v.get("trusted", "?")}   '
                f'predicted radius {fmt(_number(v.get("predicted_radius")), ".4f")}   cost '
                f'{fmt(_number(v.get("cost_median_us")), ".0f")} us')
        out.wrap('  decision  ', v.get('last_decision', '-'))
        if v.get('last_rejection'):
            out.wrap('  last rejection  ', f'{v["last_rejection"]} (t = '
                     f'{fmt(_number(v.get("last_rejection_time")), ".2f")} s)')
        out.add(f'  cycles  {v.get("cycles", "?")}   accepted {v.get("accepted_cycles", "?")}'
                f'   rejected {v.get("rejected_cycles", "?")}   saturated '
                f'{v.get("saturated_cycles", "?")}')
    source = {'miac': 'error from /servo/miac/state', 'r - y': 'error = r - latest y'}.get(
        state.tracking_source, '')
    out.add(f'  tracking  ref {fmt(state.reference, ".5f", "m")}   pos '
            f'{fmt(state.position, ".5f", "m")}' + (f'   ({source})' if source else ''))
    out.add(f'  error     RMS {fmt(state.tracking.rms(now), ".3e", "m")}   max '
            f'{fmt(state.tracking.peak(now), ".3e", "m")}   ({state.window:g} s)')
    series = state.tracking_trend.series(now)
    finite = [x for x in series if math.isfinite(x)]
    if finite:
        scale = f'  [{min(finite):.2e} .. {max(finite):.2e}]'
        spark_w = max(out.width - 16 - len(scale), 0)
        out.add(f'  |e| RMS trend {sparkline(series, spark_w, ascii_only)}{scale}')


def _plant_section(out: _Lines, state: WatchState, now: float) -> None:
    st = state.status('plant')
    v = st.values if st else {}
    out.rule('plant', _section_note(state, ('joint_states',), now, out.width - 20,
                                    ('joint_states', 'pressure_a', 'pressure_b')))
    out.add(f'  position {fmt(state.position, ".5f", "m")}   velocity '
            f'{fmt(state.velocity, ".4f", "m/s")}   force {fmt(state.force, ".1f", "N")}'
            f'   command {fmt(state.command, ".4f")}')
    supply = _number(v.get('supply_pressure')) if v else math.nan
    line = (f'  pressure A {fmt(state.pressure_a / 1e5, ".2f", "bar")}   B '
            f'{fmt(state.pressure_b / 1e5, ".2f", "bar")}   supply '
            f'{fmt(supply / 1e5, ".2f", "bar")}')
    if v:
        line += f'   t {fmt(_number(v.get("time")), ".2f", "s")} {v.get("mode", "")}'
    out.add(line)
    if v:
        watchdog = 'TRIPPED' if v.get('watchdog_active') == 'True' else 'ok'
        out.add(f'  watchdog {watchdog} ({v.get("watchdog_trips", "?")} trips)   late '
                f'commands {v.get("late_commands", "?")}   lockstep timeouts '
                f'{v.get("lockstep_timeouts", "?")}   dropped {v.get("nonfinite_dropped", "?")}')


def _diagnostics_section(out: _Lines, state: WatchState, now: float) -> None:
    out.rule('diagnostics', _section_note(state, ('diagnostics',), now, out.width - 20))
    if not state.statuses:
        out.add('  (none yet)')
    name_w = min(max((len(n) for n in state.statuses), default=0), 32)
    for name in sorted(state.statuses):
        s = state.statuses[name]
        level = f'[{LEVELS.get(s.level, str(s.level))}]'
        out.add(f'  {level:<7} {name:<{name_w}}  {_age(now - s.received):>10}  {s.message}')


def _topics_section(out: _Lines, state: WatchState, now: float) -> None:
    out.rule('topics', f'rates over {state.window:g} s')
    name_w = max(len(st.name) for st in state.stats.values())
    for role, st in state.stats.items():
        if role not in state.subscribed:
            mark, rate = 'off', '-'
        elif st.last is None:
            mark, rate = 'never', '-'
        else:
            mark = 'STALE' if state.stale(role, now) else 'ok'
            rate = fmt(st.rate(now, state.window), '.1f', 'Hz')
        out.add(f'  {st.name:<{name_w}}  {rate:>10}  {mark:<5}  {_age(st.age(now)):>10}  '
                f'{st.count:>9} msgs')


def render(state: WatchState, width: int = 80, *, now: Optional[float] = None,
           ascii_only: bool = False, hint: str = '') -> str:
    """
    Return the text of one screen of the live view, every line at most ``width`` long.

    ``now`` is the receive-clock time of the snapshot (default: the newest message received,
    so that a state fed by a test renders the same every time); ``ascii_only`` draws the
    sparklines without block characters; ``hint`` goes to the right end of the first line
    (the live view's 'Ctrl-C quits').
    """
    width = max(int(width), 40)
    if now is None:
        seen = [st.last for st in state.stats.values() if st.last is not None]
        now = max(seen, default=state.started)
    out = _Lines(width)
    up = max(now - state.started, 0.0)
    head = (f'servo-ident watch   domain {fmt(state.domain_id, "d")}   up {up:.1f} s   window '
            f'{state.window:g} s   trend {state.trend_period:g} s/point')
    out.add(head + ' ' * max(width - len(head) - len(hint), 1) + hint)
    _identifier_section(out, state, now, ascii_only)
    _miac_section(out, state, now, ascii_only)
    _plant_section(out, state, now)
    _diagnostics_section(out, state, now)
    _topics_section(out, state, now)
    return out.text()


# ------------------------------------------------------------------------ command line
def _bounded(kind: type, low: float, high: float = math.inf, above: bool = False):
    """Return an argparse type for a finite ``kind`` in [low, high] ((low, high] if above)."""
    what = 'an integer' if kind is int else 'a number'
    if high < math.inf:
        rule = f'in {low:g}..{high:g}'
    else:
        rule = f'{">" if above else ">="} {low:g}'

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'expected {what}, got {text!r}') from None
        if not (math.isfinite(value) and (value > low if above else value >= low)
                and value <= high):
            raise argparse.ArgumentTypeError(f'must be {rule}, got {text!r}')
        return value
    return parse


_positive = _bounded(float, 0.0, above=True)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``servo-ident watch`` to ``parser``."""
    parser.add_argument('--rate', type=_positive, metavar='HZ',
                        help='screen refreshes per second (default 4 on a terminal, 1 when '
                             'the output is not one)')
    parser.add_argument('--once', action='store_true',
                        help='print one plain snapshot and exit, as soon as every topic heard '
                             'has been heard for a full --window (at most --duration, default '
                             '10 s); exit status 1 when no message came (for scripts)')
    parser.add_argument('--duration', type=_positive, metavar='S',
                        help='exit after S seconds (default: run until Ctrl-C)')
    parser.add_argument('--domain-id', type=_bounded(int, 0, 232), metavar='N',
                        help='ROS domain to watch (default: ROS_DOMAIN_ID, else 0)')
    parser.add_argument('--window', type=_positive, default=2.0, metavar='S',
                        help='seconds of the recent statistics: error RMS / max and the '
                             'message rates (default 2)')
    parser.add_argument('--stale', type=_positive, default=2.0, metavar='S',
                        help='mark a topic stale after S seconds without a message '
                             '(default 2)')
    parser.add_argument('--width', type=_bounded(int, 40), metavar='COLS',
                        help='line width (default: the terminal width, 100 when not a '
                             'terminal)')
    parser.add_argument('--ascii', action='store_true',
                        help='draw the sparklines with ASCII characters only')
    parser.add_argument('--light', action='store_true',
                        help='subscribe to /diagnostics only, not to the per-sample streams: '
                             "the values come from the nodes' status (about 2 Hz), without "
                             'rates, tracking error or force; for a loop that must not share '
                             'its CPU with the viewer')
    g = parser.add_argument_group('topic names')
    for role, (default, what) in TOPICS.items():
        g.add_argument(f'--{role.replace("_", "-")}-topic', dest=f'topic_{role}',
                       default=default, metavar='NAME', help=f'{what} (default {default})')


#: The roles ``--light`` subscribes to.
LIGHT = ('diagnostics',)


def topics_of(args: argparse.Namespace) -> Dict[str, str]:
    """Return role -> topic name from parsed ``add_arguments`` options."""
    return {role: getattr(args, f'topic_{role}') for role in TOPICS}
