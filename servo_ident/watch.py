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
``servo-ident watch``: a live terminal view of a running servo_ident system.

    servo-ident watch [--rate HZ] [--once] [--duration S] [--domain-id N] [--light]
                      [--window S] [--stale S] [--width COLS] [--ascii] [--<role>-topic NAME]

The :class:`Watcher` node subscribes to the topic contract (docs/design.md) with the publishers'
QoS (reliable for the sample and monitoring streams and /diagnostics, sensor-data QoS for the
pressures), converts each message at the boundary and hands plain numbers to a
:class:`~servo_ident.watch_view.WatchState`; :func:`run` spins it on its own Context and
redraws :func:`~servo_ident.watch_view.render` in place (ANSI cursor home + clear to the end
of each line) on a terminal, or prints one snapshot per refresh when the output is a pipe or
a file. Ctrl-C ends it quietly with status 0.

The watcher is a reader only: it publishes nothing and changes no parameter. It is not free,
though: with all nine per-sample streams at ~500 Hz (lockstep demo) it takes about 30 % of a
core here (~65 us per message: DDS, EventsExecutor, deserialisation, the model), which a
CPU-bound loop on this 2-core machine feels. ``--light`` subscribes to /diagnostics only and
shows what the nodes report there (theta, lambda, the error RMS, gains, plant state) at
about 2 Hz, for about 1 % of a core.
"""

import contextlib
import itertools
import os
import re
import shutil
import signal
import sys
import threading
import time
from typing import Callable, Optional, TextIO

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.context import Context
from rclpy.exceptions import NameValidationException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, JointState

from servo_ident.nodes import common
from servo_ident.watch_view import fmt, LIGHT, render, Status, topics_of, WatchState
# (flake8-import-order sorts servo_ident alphabetically among the third-party packages)
from std_msgs.msg import Float64, Float64MultiArray

#: Seconds ``--once`` waits at most for a settled snapshot when --duration is not given.
ONCE_CAP = 10.0
#: Seconds between two checks of ``--once``'s end condition.
SETTLE_CHECK = 0.05
_instances = itertools.count()
_COLOURS = {'WARN': '33', 'ERROR': '31', 'STALE': '31', 'TRIPPED': '31', 'never': '2'}
_COLOUR_RE = re.compile(r'\[(WARN|ERROR|STALE)\]|\b(STALE|TRIPPED|never)\b')


def _labels(msg: Float64MultiArray) -> tuple:
    """Return the element labels of a Float64MultiArray (its first dimension's label)."""
    dims = msg.layout.dim
    return tuple(dims[0].label.split(',')) if dims and dims[0].label else ()


class Watcher(Node):
    """
    Subscribe to every servo_ident topic and keep a :class:`WatchState` up to date.

    Parameters
    ----------
    state
        The model the callbacks feed (``state.topics`` names the topics, only the roles in
        ``state.subscribed`` are subscribed to).
    clock
        Receive clock in seconds (default ``time.monotonic``).
    joint
        Joint of the piston in ``/servo/joint_states`` (the first entry when absent).
    **kwargs
        Passed to ``Node`` (``context``, ``cli_args``, ...).

    """

    def __init__(self, state: WatchState, clock: Callable[[], float] = time.monotonic,
                 joint: str = 'piston', **kwargs) -> None:
        n = next(_instances)
        super().__init__(f'servo_ident_watch_{os.getpid()}' + (f'_{n}' if n else ''), **kwargs)
        self.state = state
        self._now = clock
        self._joint = joint
        self._joint_idx = 0
        self._labels: dict = {}  # role -> (layout label text, split labels)
        topics = state.topics
        monitor = common.MONITOR_QOS
        subs = (
            (Float64MultiArray, 'theta', self._on_theta, monitor),
            (Float64, 'lambda', self._on_lambda, monitor),
            (Float64, 'error', self._on_error, monitor),
            (Float64MultiArray, 'gains', self._on_gains, monitor),
            (Float64, 'reference', self._on_reference, monitor),
            (JointState, 'joint_states', self._on_joint_state, common.SAMPLE_QOS),
            (Float64MultiArray, 'miac_state', self._on_miac_state, monitor),
            (FluidPressure, 'pressure_a', self._on_pressure_a, common.SENSOR_QOS),
            (FluidPressure, 'pressure_b', self._on_pressure_b, common.SENSOR_QOS),
            (DiagnosticArray, 'diagnostics', self._on_diagnostics, common.DIAGNOSTICS_QOS),
        )
        self.subscriptions_by_role = {
            role: self.create_subscription(msg_type, topics[role], callback, qos)
            for msg_type, role, callback, qos in subs if role in state.subscribed}

    def _cached_labels(self, role: str, msg: Float64MultiArray) -> tuple:
        dims = msg.layout.dim
        text = dims[0].label if dims else ''
        cached = self._labels.get(role)
        if cached is None or cached[0] != text:
            cached = self._labels[role] = (text, _labels(msg))
        return cached[1]

    # -- callbacks: convert at the boundary, hand plain numbers to the model ------------

    def _on_theta(self, msg: Float64MultiArray) -> None:
        self.state.on_theta(self._now(), msg.data, self._cached_labels('theta', msg))

    def _on_lambda(self, msg: Float64) -> None:
        self.state.on_lambda(self._now(), msg.data)

    def _on_error(self, msg: Float64) -> None:
        self.state.on_error(self._now(), msg.data)

    def _on_gains(self, msg: Float64MultiArray) -> None:
        self.state.on_gains(self._now(), msg.data, self._cached_labels('gains', msg))

    def _on_reference(self, msg: Float64) -> None:
        self.state.on_reference(self._now(), msg.data)

    def _on_joint_state(self, msg: JointState) -> None:
        idx = self._joint_idx
        names = msg.name
        if idx >= len(names) or names[idx] != self._joint:
            idx = self._joint_idx = names.index(self._joint) if self._joint in names else 0

        def pick(values):
            return values[idx] if idx < len(values) else float('nan')

        self.state.on_joint_state(self._now(), pick(msg.position), pick(msg.velocity),
                                  pick(msg.effort))

    def _on_miac_state(self, msg: Float64MultiArray) -> None:
        self.state.on_miac_state(self._now(), msg.data, self._cached_labels('miac_state', msg))

    def _on_pressure_a(self, msg: FluidPressure) -> None:
        self.state.on_pressure(self._now(), 'a', msg.fluid_pressure)

    def _on_pressure_b(self, msg: FluidPressure) -> None:
        self.state.on_pressure(self._now(), 'b', msg.fluid_pressure)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = self._now()
        self.state.on_diagnostics(now, [
            Status(s.name, s.level[0] if isinstance(s.level, bytes) else int(s.level),
                   s.message, {kv.key: kv.value for kv in s.values}, now)
            for s in msg.status])


# ------------------------------------------------------------------------ the terminal
class Screen:
    """
    Where the frames go: redrawn in place on a terminal, appended otherwise.

    On a terminal each frame moves the cursor home, writes its lines with clear-to-end-of-line
    and clears what is below (no flicker, no scrolling); the cursor is hidden meanwhile and
    restored by :meth:`close`. Warnings are coloured unless ``NO_COLOR`` is set.
    """

    def __init__(self, stream: TextIO, tty: Optional[bool] = None) -> None:
        self.stream = stream
        self.tty = stream.isatty() if tty is None else tty
        self.colour = self.tty and not os.environ.get('NO_COLOR')
        self._drawn = False

    def width(self) -> int:
        """Return the columns of the terminal; 100 when not a terminal."""
        return shutil.get_terminal_size((100, 40)).columns if self.tty else 100

    def height(self) -> int:
        """Return the terminal height in lines (unbounded when not a terminal)."""
        return shutil.get_terminal_size((100, 40)).lines if self.tty else 1 << 30

    def show(self, text: str) -> None:
        """Write one frame."""
        if not self.tty:
            if self._drawn:
                self.stream.write('\n')
            self.stream.write(text)
            self.stream.flush()
            self._drawn = True
            return
        lines = text.rstrip('\n').split('\n')[:max(self.height() - 1, 1)]
        if self.colour:
            lines = [_COLOUR_RE.sub(_paint, line) for line in lines]
        head = '\x1b[?25l\x1b[2J' if not self._drawn else ''
        self.stream.write(head + '\x1b[H' + '\x1b[K\n'.join(lines) + '\x1b[K\n\x1b[J')
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        """Show the cursor again (the last frame stays on the screen)."""
        if self.tty and self._drawn and self.stream is not None:
            self.stream.write('\x1b[?25h')
            self.stream.flush()

    def gone(self) -> None:
        """Stop writing: the reading end of the pipe has closed."""
        self.stream = None
        try:  # so that the interpreter's last flush of stdout does not complain either
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass


def _paint(match: re.Match) -> str:
    text = match.group(0)
    word = match.group(1) or match.group(2)
    return f'\x1b[{_COLOURS[word]}m{text}\x1b[0m'


@contextlib.contextmanager
def _sigint_held():
    """
    Hold SIGINT back while rclpy and the executor start; a Ctrl-C then comes out after.

    The Jazzy wheels' EventsExecutor aborts the process at exit (SIGABRT) in about half the
    runs when SIGINT arrives within milliseconds of its creation; later it is harmless. The
    DDS threads started meanwhile inherit the mask, so SIGINT always reaches the main thread.
    """
    block = getattr(signal, 'pthread_sigmask', None)
    if block is None or threading.current_thread() is not threading.main_thread():
        yield
        return
    block(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        block(signal.SIG_UNBLOCK, {signal.SIGINT})


@contextlib.contextmanager
def _sigint_flag():
    """
    Yield a flag that a Ctrl-C sets, instead of raising KeyboardInterrupt.

    The view's own Context installs no rclpy signal handler, so SIGINT is Python's
    KeyboardInterrupt; raised while the main thread is inside the EventsExecutor's
    spin_once, the C++ side can swallow it (the view then ran on after Ctrl-C, seen once in
    a few full test runs). A handler that only sets a flag loses nothing; the loop reads it.
    """
    flag = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    previous = signal.signal(signal.SIGINT, lambda signum, frame: flag.set())
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


def _executor(context: Context):
    """Return the fastest executor available on ``context`` (the C++ EventsExecutor)."""
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def watch(state: WatchState, screen: Screen, rate: float, duration: Optional[float] = None,
          once: bool = False, width: Optional[int] = None, ascii_only: bool = False,
          domain_id: Optional[int] = None) -> int:
    """
    Spin a Watcher on a Context of its own and draw the state until the end.

    Live (default): a frame every ``1 / rate`` seconds until ``duration`` has passed (then a
    last one) or Ctrl-C. ``once``: one frame when :meth:`WatchState.settled` (every topic
    heard has been heard for a full window: DDS discovery takes from 0 to about 3 s here,
    per pair of processes) or after ``duration`` (default :data:`ONCE_CAP`) at the latest.
    Return 0 (also after Ctrl-C), or with ``once`` 1 when no message came and 130 when
    interrupted before the snapshot. An invalid topic name raises ValueError.
    """
    context = Context()
    node = executor = None
    period = 1.0 / rate
    if once and duration is None:
        duration = ONCE_CAP
    inf = float('inf')
    try:
        with _sigint_flag() as interrupted:
            with _sigint_held():
                rclpy.init(context=context, domain_id=domain_id)  # None: ROS_DOMAIN_ID
                try:
                    node = Watcher(state, context=context)
                except NameValidationException as exc:
                    raise ValueError(common.one_line(exc)) from None
                executor = _executor(context)
                executor.add_node(node)
                executor.spin_once(timeout_sec=0.0)
            start = time.monotonic()
            state.started = start
            end = start + duration if duration is not None else inf
            next_frame = inf if once else start
            next_check = start if once else inf
            while not interrupted.is_set() and context.ok():
                now = time.monotonic()
                if now >= next_check:
                    next_check = now + SETTLE_CHECK
                    if state.settled(now):
                        break
                if now >= end:
                    break
                if now >= next_frame:
                    screen.show(render(state, width or screen.width(), now=now,
                                       ascii_only=ascii_only, hint='Ctrl-C quits'))
                    while next_frame <= now:
                        next_frame += period
                executor.spin_once(
                    timeout_sec=max(min(next_frame, end, next_check) - now, 0.0))
            if interrupted.is_set() or not context.ok():
                raise KeyboardInterrupt
            if once or duration is not None:
                screen.show(render(state, width or screen.width(), now=time.monotonic(),
                                   ascii_only=ascii_only))
    except (KeyboardInterrupt, ExternalShutdownException):
        if once:  # no snapshot: say so the shell way
            return 130
    except BrokenPipeError:  # piped into head & co.: the reader has gone, so have we
        screen.gone()
    finally:
        screen.close()
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        context.try_shutdown()
    if once and not any(st.count for st in state.stats.values()):
        print(f'servo-ident watch: no message on any topic within {duration:g} s (domain '
              f'{fmt(state.domain_id, "d")}: is the system running there?)', file=sys.stderr)
        return 1
    return 0


def run(args) -> int:
    """Run ``servo-ident watch`` from its parsed options (watch_view.add_arguments)."""
    screen = Screen(sys.stdout)
    if args.once:
        screen.tty = screen.colour = False  # a snapshot is plain text, for scripts
    rate = args.rate or (4.0 if screen.tty else 1.0)
    domain = args.domain_id
    if domain is None:  # what rcl will use: ROS_DOMAIN_ID, else 0
        text = os.environ.get('ROS_DOMAIN_ID', '').strip() or '0'
        domain = int(text) if text.isdigit() else None
    state = WatchState(topics=topics_of(args), window=args.window, stale_after=args.stale,
                       domain_id=domain, subscribed=LIGHT if args.light else None,
                       trend_period=1.0 if args.light else 0.5)  # (diagnostics: ~2 Hz)
    ascii_only = args.ascii or not _encodes(sys.stdout, '\u2588')
    try:
        return watch(state, screen, rate, duration=args.duration, once=args.once,
                     width=args.width, ascii_only=ascii_only, domain_id=args.domain_id)
    except ValueError as exc:
        print(f'servo-ident watch: error: {exc}', file=sys.stderr)
        return 2


def _encodes(stream: TextIO, text: str) -> bool:
    try:
        text.encode(getattr(stream, 'encoding', None) or 'ascii')
    except (UnicodeEncodeError, LookupError):
        return False
    return True
