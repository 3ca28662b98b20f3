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
``servo-ident watch``: the model and its rendering, the Watcher, the CLI.

Three layers: the ROS-free :class:`WatchState` and :func:`render` on synthetic data against
numpy oracles; the Watcher in one context with probe publishers of every message type; the
command as a subprocess (``--once`` on a private domain, SIGINT, rclpy missing).
"""

import io
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from rosutil import interrupt_when_ready

from servo_ident import cli
from servo_ident.watch_view import (LIGHT, render, SPARK, sparkline, Status, TopicStats,
                                    Trend, WatchState, Window)

MIAC_LABELS = ('time', 'reference', 'position', 'error', 'command', 'dither')
IDENT_FIELDS = {
    'method': 'awrls', 'na': '2', 'nb': '1', 'delay': '0', 'frozen': 'False',
    'n_updates': '4321', 'labels': 'a1,a2,b1', 'whiteness': 'white',
    'whiteness_fraction_outside': '0.04', 'excitation_min_eig': '1.5e-06', 'excited': 'n/a',
    'trace_P': '123.4', 'rejected_nonfinite': '2', 'rejected_estimator': '1',
    'malformed': '0', 'unmatched': '5', 'gaps': '3', 'late': '0', 'out_of_order': '0',
    'reinitialised': '0',
}
MIAC_FIELDS = {
    'source': 'adapted', 'trusted': 'True', 'predicted_radius': '0.8765',
    'last_decision': 'accepted: rate-limited to 50 % of the step',
    'last_rejection': 'rejected: poor excitation', 'last_rejection_time': '1.25',
    'cycles': '4000', 'accepted_cycles': '3900', 'rejected_cycles': '100',
    'saturated_cycles': '7', 'cost_median_us': '321',
}
PLANT_FIELDS = {'watchdog_active': 'True', 'watchdog_trips': '2', 'late_commands': '4',
                'lockstep_timeouts': '0', 'nonfinite_dropped': '0', 'time': '12.5',
                'mode': 'lockstep', 'supply_pressure': '10000000.0'}


def synthetic_state():
    """
    Return a state fed over 3 s (t = 100 .. 103) and the oracle numbers for its window.

    theta: a1 rises linearly, a2 and b1 are constant; a-priori and tracking errors are seeded
    noise; the pressures stop at t = 100.5 (stale at t = 103), the reference never comes.
    """
    rng = np.random.default_rng(6)
    state = WatchState(started=100.0, domain_id=42, window=2.0, stale_after=2.0,
                       trend_period=0.5, trend_points=20)
    t = 100.0 + np.arange(300) * 0.01
    e = rng.normal(0.0, 1e-3, t.size)
    track = rng.normal(0.0, 2e-4, t.size)
    for k, tk in enumerate(t):
        state.on_theta(tk, [-1.0 + 0.1 * (tk - 100.0), 0.5, 0.0123456], ['a1', 'a2', 'b1'])
        state.on_lambda(tk, 0.98)
        state.on_error(tk, e[k])
        state.on_gains(tk, [12.5, 3.25, 0.0625], ['kp', 'ki', 'kd'])
        state.on_joint_state(tk, 0.1 + track[k], 0.02, 321.5)
        state.on_miac_state(tk, [tk - 100.0, 0.1, 0.1 + track[k], track[k], 0.25, 0.0],
                            MIAC_LABELS)
        if tk <= 100.5:
            state.on_pressure(tk, 'a', 5.5e6)
            state.on_pressure(tk, 'b', 4.25e6)
    state.on_diagnostics(t[-1], [
        Status('identifier: estimator', 0, 'identifying', IDENT_FIELDS, t[-1]),
        Status('miac: controller', 1, 'held gains: rejected', MIAC_FIELDS, t[-1]),
        Status('plant: test stand', 1, 'watchdog: no command', PLANT_FIELDS, t[-1])])
    now = t[-1] + 0.005  # between two samples: no ties at the window's edge
    recent = t >= now - 2.0
    oracle = {'error_rms': float(np.sqrt(np.mean(e[recent] ** 2))),
              'error_max': float(np.max(np.abs(e[recent]))),
              'track_rms': float(np.sqrt(np.mean(track[recent] ** 2))),
              'track_max': float(np.max(np.abs(track[recent])))}
    return state, now, oracle


# ------------------------------------------------------------------------ model and view
def test_render_shows_every_quantity_of_a_synthetic_state():
    state, now, oracle = synthetic_state()
    text = render(state, 100, now=now)
    lines = text.splitlines()
    assert lines[0].startswith('servo-ident watch   domain 42   up 3.0 s   window 2 s')
    # theta with the layout's labels, the estimator line from /diagnostics
    assert 'awrls ARX(2,1,0) adapting, 4321 updates' in text
    row = {line.split()[0]: line for line in lines if line.startswith('    ')}
    assert row['a1'].split()[1] == format(-1.0 + 0.1 * 2.99, '.6g')
    assert row['a2'].split()[1] == '0.5' and row['b1'].split()[1] == '0.0123456'
    # the rising a1 draws a rising sparkline, the constant a2 a flat one
    spark_a1, spark_a2 = row['a1'].split()[2], row['a2'].split()[2]
    assert spark_a1[0] == SPARK[0] and spark_a1[-1] == SPARK[-1]
    assert list(spark_a1) == sorted(spark_a1)
    assert set(spark_a2) == {SPARK[3]}
    assert (f'a-priori error RMS {oracle["error_rms"]:.3e}  max {oracle["error_max"]:.3e}'
            in text)
    assert 'lambda  0.980000' in text
    assert 'health  white (4 % of lags out)   excitation 1.5e-06   trace(P) 123' in text
    assert 'counts  rejected 3  malformed 0  unmatched 5  gaps 3  (others 0)' in text
    # MIAC
    assert 'gains   kp 12.5  ki 3.25  kd 0.0625' in text
    assert 'source  adapted   trusted True   predicted radius 0.8765   cost 321 us' in text
    assert 'decision  accepted: rate-limited to 50 % of the step' in text
    assert 'last rejection  rejected: poor excitation (t = 1.25 s)' in text
    assert 'pos 0.09980 m   (error from /servo/miac/state)' in text
    assert f'RMS {oracle["track_rms"]:.3e} m   max {oracle["track_max"]:.3e} m   (2 s)' in text
    assert '|e| RMS trend ' in text
    # plant, with the stale pressures still shown and marked in the topic table
    assert 'force 321.5 N   command 0.2500' in text
    assert 'pressure A 55.00 bar   B 42.50 bar   supply 100.00 bar   t 12.50 s lockstep' \
        in text
    assert 'watchdog TRIPPED (2 trips)   late commands 4' in text
    topic = {line.split()[0]: line for line in lines if line.startswith('  /')}
    assert topic['/servo/pressure_a'].split()[3] == 'STALE'
    assert topic['/servo/reference'].split()[2] == 'never'
    assert topic['/servo/ident/theta'].split()[1:4] == ['100.0', 'Hz', 'ok']
    assert '[WARN]  miac: controller' in text and '[OK]    identifier: estimator' in text
    miac = next(line for line in lines if line.startswith('MIAC '))
    assert miac.startswith('MIAC ---') and miac.endswith(' waiting for /servo/reference')
    assert topic['/diagnostics'].split()[1] == '-'   # one message: no rate yet


@pytest.mark.parametrize('width', [40, 80, 132])
def test_render_keeps_every_line_within_the_width(width):
    state, now, _ = synthetic_state()
    lines = render(state, width, now=now).splitlines()
    assert max(len(line) for line in lines) <= width
    assert len(lines) > 25


def test_render_marks_stale_sections_and_waits_for_silent_topics():
    state, now, _ = synthetic_state()
    later = now + 5.0
    text = render(state, 200, now=later)
    assert ' STALE /servo/ident/theta 5.0 s; STALE /servo/ident/lambda 5.0 s' in text
    assert 'STALE: 3 topics' in render(state, 80, now=later)  # shortened to fit
    empty = render(WatchState(), 100, now=0.0)
    assert 'no identifier status on /diagnostics yet' in empty
    assert 'waiting for 3 topics' in empty and '(none yet)' in empty


def test_light_mode_takes_the_values_from_diagnostics_and_marks_them():
    state = WatchState(subscribed=LIGHT, started=0.0)
    ident = dict(IDENT_FIELDS, theta='-1.5,0.5,0.0123', labels='a1,a2,b1', error_rms='2.5e-05',
                 whiteness_samples='500', **{'lambda': '0.97'})
    plant = dict(PLANT_FIELDS, position='0.105', velocity='0.0125', pressure_a='5.5e6',
                 pressure_b='4.25e6', applied_command='0.375')
    miac = dict(MIAC_FIELDS, kp='12.5', ki='3.25', kd='0.0625')
    state.on_diagnostics(1.0, [Status('identifier: estimator', 0, 'identifying', ident, 1.0),
                               Status('miac: controller', 0, 'adapted gains', miac, 1.0),
                               Status('plant: test stand', 0, 'running', plant, 1.0)])
    assert state.theta == (-1.5, 0.5, 0.0123) and state.theta_labels == ('a1', 'a2', 'b1')
    assert state.from_diagnostics == {'theta', 'lambda', 'gains', 'joint_states',
                                      'pressure_a', 'pressure_b', 'miac_state'}
    text = render(state, 120, now=1.0)
    lines = text.splitlines()
    for title in ('identifier', 'MIAC', 'plant'):
        rule = next(line for line in lines if line.startswith(title + ' -'))
        assert rule.endswith('- values from /diagnostics')
    assert 'lambda  0.970000   a-priori error RMS 2.500e-05  (reported, last 500 samples)' \
        in text
    assert 'gains   kp 12.5  ki 3.25  kd 0.0625' in text
    assert 'position 0.10500 m   velocity 0.0125 m/s   force -   command 0.3750' in text
    assert 'pressure A 55.00 bar   B 42.50 bar' in text
    assert [line.split()[2] for line in lines if line.startswith('  /servo/')] == ['off'] * 9
    assert 'waiting for' not in text   # no subscription, no waiting
    state.on_lambda(2.0, 0.5)   # a topic heard wins over the report
    state.on_diagnostics(2.0, [Status('identifier: estimator', 0, 'identifying', ident, 2.0)])
    assert state.lam == 0.5 and 'lambda' not in state.from_diagnostics


def test_long_reasons_wrap_under_their_heading():
    state, now, _ = synthetic_state()
    reason = 'rejected: ' + ' '.join(f'word{i}' for i in range(40))
    state.statuses['miac: controller'].values['last_decision'] = reason
    lines = render(state, 60, now=now).splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith('  decision  '))
    assert lines[at + 1].startswith(' ' * 12 + 'word') and lines[at + 1].endswith(' ...')
    assert not lines[at + 2].startswith(' ' * 12)   # two lines at most


def test_theta_labels_come_from_diagnostics_when_the_layout_has_none():
    state = WatchState()
    state.on_diagnostics(0.0, [Status('identifier: estimator', 0, '', {'labels': 'a1,b1'},
                                      0.0)])
    state.on_theta(0.1, [1.0, 2.0])
    assert state.theta_labels == ('a1', 'b1')
    state.on_theta(0.2, [1.0, 2.0, 3.0])
    assert state.theta_labels == ('theta[0]', 'theta[1]', 'theta[2]')


def test_the_ascii_sparkline_has_no_block_characters():
    state, now, _ = synthetic_state()
    text = render(state, 100, now=now, ascii_only=True)
    assert not set(SPARK) & set(text)


def test_topic_rate_counts_the_window_and_the_start():
    st = TopicStats('/x')
    for k in range(300):
        st.note(k * 0.01)
    assert st.rate(2.9955, 2.0) == pytest.approx(200 / 2.0)   # k = 100..299 in the window
    st2 = TopicStats('/y')
    for k in range(50):
        st2.note(10.0 + k * 0.01)
    assert st2.rate(10.5, 2.0) == pytest.approx(49 / 0.5)   # 49 intervals in 0.5 s
    assert st2.rate(20.0, 2.0) == 0.0 and st2.age(20.0) == pytest.approx(9.51)
    assert TopicStats('/z').age(1.0) == math.inf


def test_window_rms_and_peak_against_numpy():
    rng = np.random.default_rng(61)
    x = rng.normal(size=500)
    w = Window(1.0)
    for k, v in enumerate(x):
        w.push(k * 0.01, v)
    now = 499 * 0.01
    inside = x[np.arange(500) * 0.01 >= now - 1.0]
    assert w.rms(now) == pytest.approx(np.sqrt(np.mean(inside ** 2)), rel=1e-12)
    assert w.peak(now) == np.max(np.abs(inside))
    assert math.isnan(Window(1.0).rms(0.0))


def test_trend_means_per_period_with_gaps_as_nan():
    tr = Trend(1.0, 4)
    for t, v in [(0.1, 1.0), (0.9, 3.0), (1.5, 5.0), (3.2, 7.0)]:
        tr.push(t, v)
    s = tr.series()
    assert s[:2] == [2.0, 5.0] and math.isnan(s[2]) and s[3] == 7.0
    assert math.isnan(tr.series(now=4.5)[-1])  # a period without values since
    rms = Trend(1.0, 3, rms=True)
    rms.push(0.0, 3.0)
    rms.push(0.5, -4.0)
    assert rms.series() == [pytest.approx(math.sqrt(12.5))]
    with pytest.raises(ValueError, match='period'):
        Trend(0.0, 3)


def test_sparkline_scales_min_to_max():
    assert sparkline([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0], 8) == SPARK
    assert sparkline([1.0, math.nan, 1.0], 3) == SPARK[3] + ' ' + SPARK[3]
    assert sparkline(range(100), 5) == sparkline(range(95, 100), 5)
    assert sparkline([math.nan], 1) == ' '


def test_settled_once_every_topic_heard_has_filled_a_window():
    state = WatchState(window=1.0)
    assert not state.settled(100.0)
    state.on_lambda(10.0, 0.99)
    state.on_error(10.5, 0.0)
    assert not state.settled(11.4) and state.settled(11.5)


def test_state_refuses_unknown_roles_and_chambers():
    with pytest.raises(ValueError, match='unknown topic roles'):
        WatchState(topics={'thetas': '/x'})
    with pytest.raises(ValueError, match='chamber'):
        WatchState().on_pressure(0.0, 'c', 1.0)


def test_tracking_falls_back_to_reference_minus_position_without_the_miac_record():
    state = WatchState()
    state.on_joint_state(1.0, 0.25)
    state.on_reference(1.0, 0.5)
    assert state.tracking.rms(1.0) == 0.25 and state.tracking_source == 'r - y'
    state.on_miac_state(1.1, [0.125], ['error'])
    state.on_reference(1.2, 10.0)  # ignored for the error while the record flows
    assert state.tracking.values(1.2) == [0.25, 0.125]


def test_screen_redraws_in_place_on_a_terminal_and_appends_otherwise():
    from servo_ident.watch import Screen
    out = io.StringIO()
    screen = Screen(out, tty=True)
    screen.colour = False
    screen.show('a\nb\n')
    screen.show('c\n')
    screen.close()
    text = out.getvalue()
    assert text.startswith('\x1b[?25l\x1b[2J\x1b[Ha\x1b[K\nb\x1b[K\n\x1b[J')
    assert text.endswith('\x1b[Hc\x1b[K\n\x1b[J\x1b[?25h')
    plain = io.StringIO()
    screen = Screen(plain, tty=False)
    screen.show('a\n')
    screen.show('b\n')
    screen.close()
    assert plain.getvalue() == 'a\n\nb\n'


# ------------------------------------------------------------------------ the Watcher
def test_watcher_receives_every_message_type(ros):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

    from servo_ident.nodes import common
    from servo_ident.watch import Watcher

    state = WatchState()
    watcher = ros.add(Watcher, state=state)
    probe = ros.probe()

    def array(values, label):
        msg = Float64MultiArray(data=list(values))
        msg.layout.dim = [MultiArrayDimension(label=label, size=len(values),
                                              stride=len(values))]
        return msg

    monitor, sensor = common.MONITOR_QOS, common.SENSOR_QOS
    status = DiagnosticStatus(level=DiagnosticStatus.WARN, name='plant: test stand',
                              message='watchdog', values=[KeyValue(key='mode', value='x')])
    messages = {
        'theta': (Float64MultiArray, array([-1.5, 0.625, 0.03125], 'a1,a2,b1'), monitor),
        'lambda': (Float64, Float64(data=0.975), monitor),
        'error': (Float64, Float64(data=-0.0625), monitor),
        'gains': (Float64MultiArray, array([4.0, 2.0, 0.5], 'kp,ki,kd'), monitor),
        'reference': (Float64, Float64(data=0.125), monitor),
        'joint_states': (JointState, JointState(name=['rod', 'piston'], position=[9.0, 0.11],
                                                velocity=[9.0, 0.02], effort=[9.0, 150.0]),
                         common.SAMPLE_QOS),
        'miac_state': (Float64MultiArray, array([0.5, 0.125, 0.11, 0.015, 0.3125],
                                                'time,reference,position,error,command'),
                       monitor),
        'pressure_a': (FluidPressure, FluidPressure(fluid_pressure=6.0e6), sensor),
        'pressure_b': (FluidPressure, FluidPressure(fluid_pressure=3.0e6), sensor),
        'diagnostics': (DiagnosticArray, DiagnosticArray(status=[status]),
                        common.DIAGNOSTICS_QOS),
    }
    # joint state before the MIAC record, so that the record (not r - y) sets the error
    for role, (msg_type, msg, qos) in messages.items():
        pub = probe.create_publisher(msg_type, state.topics[role], qos)
        assert ros.wait_for_subscribers(pub), role
        pub.publish(msg)
        assert ros.spin_until(lambda: state.stats[role].count >= 1, 5.0), role
    assert watcher.subscriptions_by_role.keys() == state.stats.keys()
    assert state.theta == (-1.5, 0.625, 0.03125)
    assert state.theta_labels == ('a1', 'a2', 'b1')
    assert state.lam == 0.975 and state.errors.values(time.monotonic()) == [-0.0625]
    assert state.gains == (4.0, 2.0, 0.5) and state.reference == 0.125
    assert (state.position, state.velocity, state.force) == (0.11, 0.02, 150.0)
    assert state.command == 0.3125 and state.tracking_source == 'miac'
    assert state.tracking.values(time.monotonic())[-1] == 0.015
    assert (state.pressure_a, state.pressure_b) == (6.0e6, 3.0e6)
    got = state.statuses['plant: test stand']
    assert (got.level, got.message, got.values) == (1, 'watchdog', {'mode': 'x'})
    text = render(state, 100)
    assert '0.03125' in text and 'pressure A 60.00 bar   B 30.00 bar' in text
    light = ros.add(Watcher, state=WatchState(subscribed=LIGHT))
    assert list(light.subscriptions_by_role) == ['diagnostics']


# ------------------------------------------------------------------------ the command
def _domain() -> int:
    """
    Return a domain for the subprocess tests: 60..98, away from the demo's 101..200.

    The in-process tests' domains (1..200) have discovery OFF, so they cannot cross-talk;
    domains above about 215 do not discover over LOCALHOST here (ports beyond the range).
    """
    return 60 + (os.getpid() * 13) % 39


def _cli_env(domain: int, discovery: str) -> dict:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE=discovery,
                PYTHONUNBUFFERED='1')


def test_once_prints_a_snapshot_of_the_published_theta(monkeypatch):
    """A probe publishes theta at 50 Hz in this process; the command on the same domain."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from servo_ident.nodes import common

    domain = _domain()
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    executor = SingleThreadedExecutor(context=context)
    node = Node('watch_probe', context=context)
    executor.add_node(node)
    pub = node.create_publisher(Float64MultiArray, '/servo/ident/theta', common.MONITOR_QOS)
    msg = Float64MultiArray(data=[-2.71828, 1.41421, 0.000314159])
    msg.layout.dim = [MultiArrayDimension(label='a1,a2,b1', size=3, stride=3)]
    node.create_timer(0.02, lambda: pub.publish(msg))
    proc = subprocess.Popen([sys.executable, '-m', 'servo_ident.cli', 'watch', '--once',
                             '--window', '0.5', '--domain-id', str(domain)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_cli_env(domain + 1, 'LOCALHOST'))  # --domain-id must win
    try:
        deadline = time.monotonic() + 30.0
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
    assert proc.returncode == 0, err
    assert 'Traceback' not in err and '\x1b' not in out
    rows = {line.split()[0]: line.split()[1] for line in out.splitlines()
            if line.startswith('    ')}
    assert rows == {'a1': '-2.71828', 'a2': '1.41421', 'b1': '0.000314159'}
    theta = next(line for line in out.splitlines() if line.startswith('  /servo/ident/theta'))
    assert theta.split()[3] == 'ok'
    assert 20.0 < float(theta.split()[1]) < 80.0   # 50 Hz, as sent
    assert f'domain {domain}' in out.splitlines()[0]


def test_sigint_ends_the_live_view_quietly():
    proc = subprocess.Popen([sys.executable, '-m', 'servo_ident.cli', 'watch', '--rate', '20'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_cli_env(_domain(), 'OFF'))
    out, err = interrupt_when_ready(proc, proc.stdout,
                                    lambda line: line.startswith('servo-ident watch'))
    assert proc.returncode == 0, err
    assert 'Traceback' not in err + out and err == ''


def test_ctrl_c_sets_the_views_flag_and_the_handler_is_restored():
    from servo_ident.watch import _sigint_flag
    previous = signal.getsignal(signal.SIGINT)
    with _sigint_flag() as interrupted:
        assert not interrupted.is_set()
        os.kill(os.getpid(), signal.SIGINT)   # no KeyboardInterrupt: only the flag
        deadline = time.monotonic() + 5.0
        while not interrupted.is_set() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert interrupted.is_set()
    assert signal.getsignal(signal.SIGINT) is previous


def test_without_rclpy_the_command_is_one_line_and_status_1(monkeypatch, capsys):
    import servo_ident
    monkeypatch.setitem(sys.modules, 'rclpy', None)   # import rclpy raises ImportError
    monkeypatch.delitem(sys.modules, 'servo_ident.watch', raising=False)
    monkeypatch.delattr(servo_ident, 'watch', raising=False)
    assert cli.main(['watch', '--once']) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith('servo-ident: error: watch needs rclpy')


def test_bad_options_are_usage_errors(capsys):
    assert cli.main(['watch', '--rate', '0']) == 2
    assert cli.main(['watch', '--domain-id', '300']) == 2
    assert 'must be in 0..232' in capsys.readouterr().err
