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
The MIAC node with a probe in place of plant and identifier (``docs/tuning.md``).

One Context per test (the ``ros`` fixture), the shipped YAML plus overrides; the probe
publishes joint states, theta and the identifier's status one cycle at a time and reads the
command, the gains and ``/diagnostics``. The oracles are hand-computed control laws,
python-control's closed loop of the identified model and the pure signal generators.
"""

import math
from pathlib import Path
import time

import control
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rosutil import assert_one_line_error, start_with_params_file
from sensor_msgs.msg import JointState

from servo_ident.nodes import common
from servo_ident.nodes.miac import Miac, SPECS, STATE_LABELS
from servo_ident.signals import Prbs, Sine
# (flake8-import-order sorts servo_ident alphabetically among the third-party packages)
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / 'config' / 'miac.yaml')
T0 = 1e-3
W_H = 2 * math.pi * 59.0


def cylinder_theta(k=0.36, zeta=0.05, w=W_H):
    """Return the ARX(3) theta of k w^2 / (s (s^2 + 2 zeta w s + w^2)) at 1 ms (ZOH)."""
    gd = control.c2d(control.tf([k * w * w], [1.0, 2.0 * zeta * w, w * w, 0.0]), T0, 'zoh')
    num = np.array(gd.num[0][0], dtype=float)
    den = np.array(gd.den[0][0], dtype=float)
    return (np.r_[den[1:], num] / den[0]).tolist()


def identifier_status(excitation=1.0, trace=10.0):
    return DiagnosticArray(status=[DiagnosticStatus(
        name='identifier: estimator', level=DiagnosticStatus.OK,
        values=[KeyValue(key='excitation_min_eig', value=str(excitation)),
                KeyValue(key='trace_P', value=str(trace)),
                KeyValue(key='whiteness', value='white')])])


class Probe:
    """Plays plant and identifier: one joint state per cycle, waits for the command."""

    def __init__(self, ros, **overrides):
        self.ros = ros
        overrides.setdefault('dither', 'none')
        self.node = ros.add(Miac, cli_args=['--ros-args', '--params-file', CONFIG],
                            parameter_overrides=[Parameter(k, value=v)
                                                 for k, v in overrides.items()])
        p = ros.probe()
        self.pub_joint = p.create_publisher(JointState, '/servo/joint_states',
                                            common.SAMPLE_QOS)
        self.pub_theta = p.create_publisher(Float64MultiArray, '/servo/ident/theta',
                                            common.MONITOR_QOS)
        self.pub_diag = p.create_publisher(DiagnosticArray, '/diagnostics',
                                           common.DIAGNOSTICS_QOS)
        self.commands, self.references, self.gains, self.states = [], [], [], []
        self.statuses = []
        p.create_subscription(Float64, '/servo/command', lambda m: self.commands.append(m.data),
                              common.SAMPLE_QOS)
        p.create_subscription(Float64, '/servo/reference',
                              lambda m: self.references.append(m.data), common.MONITOR_QOS)
        p.create_subscription(Float64MultiArray, '/servo/miac/gains',
                              lambda m: self.gains.append(list(m.data)), common.MONITOR_QOS)
        p.create_subscription(Float64MultiArray, '/servo/miac/state',
                              lambda m: self.states.append(list(m.data)), common.MONITOR_QOS)
        p.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                              common.DIAGNOSTICS_QOS)
        self.k = 0
        for pub in (self.pub_joint, self.pub_theta, self.pub_diag):
            assert ros.wait_for_subscribers(pub)

    def _on_diag(self, msg):
        for s in msg.status:
            if s.name == 'miac: controller':
                self.statuses.append({kv.key: kv.value for kv in s.values} | {
                    '_message': s.message})

    def theta(self, theta, label='a1,a2,a3,b1,b2,b3'):
        n = self.node.n_theta + self.node.n_theta_nonfinite + self.node.n_theta_malformed
        msg = Float64MultiArray(data=[float(v) for v in theta])
        if label:
            msg.layout.dim = [MultiArrayDimension(label=label, size=len(theta),
                                                  stride=len(theta))]
        self.pub_theta.publish(msg)
        node = self.node
        assert self.ros.spin_until(lambda: node.n_theta + node.n_theta_nonfinite
                                   + node.n_theta_malformed > n, 5.0)

    def health(self, **kw):
        n = self.node.n_health
        self.pub_diag.publish(identifier_status(**kw))
        assert self.ros.spin_until(lambda: self.node.n_health > n, 5.0)

    def joint(self, y, name='piston', expect_command=True):
        msg = JointState(name=[name], position=[float(y)], velocity=[0.0], effort=[0.0])
        msg.header.stamp = common.ns_to_stamp(self.k * 1_000_000)
        n = len(self.commands)
        outputs = (self.commands, self.references, self.gains, self.states)
        counts = [len(out) for out in outputs]
        self.pub_joint.publish(msg)
        if expect_command:
            def arrived():
                return all(len(out) > c for out, c in zip(outputs, counts))
            assert self.ros.spin_until(arrived, 5.0)
            self.k += 1
            return self.commands[-1]
        self.ros.spin_for(0.05)
        assert len(self.commands) == n
        return None

    def cycle(self, y, theta=None, health=True):
        if theta is not None:
            self.theta(theta)
        if health:
            self.health()
        return self.joint(y)

    def status(self):
        n = len(self.statuses)
        self.node.publish_diagnostics()
        assert self.ros.spin_until(lambda: len(self.statuses) > n, 5.0)
        return self.statuses[-1]


def test_shipped_yaml_declares_every_parameter_with_a_description(ros):
    node = ros.add(Miac, cli_args=['--ros-args', '--params-file', CONFIG])
    shipped = yaml.safe_load(open(CONFIG))['miac']['ros__parameters']
    assert set(shipped) == {s.name for s in SPECS}
    for spec in SPECS:
        desc = node.describe_parameter(spec.name)
        assert len(desc.description) > 20, spec.name
        if isinstance(spec.default, (int, float)) and not isinstance(spec.default, bool) \
                and spec.low is not None:
            ranges = desc.floating_point_range or desc.integer_range
            assert ranges and ranges[0].from_value == spec.low, spec.name
        value = node.get_parameter(spec.name).value
        if shipped[spec.name] == []:
            value = value or []                # an empty array is an unset parameter
        assert value == shipped[spec.name], spec.name


def test_safe_gains_run_as_a_hand_computed_p_controller(ros):
    probe = Probe(ros, safe_kp=7.0)
    ref = Sine(amplitude=0.03, frequency=0.5, offset=0.1)
    ys = [0.1, 0.101, 0.1005, 0.099, 0.0995]
    for k, y in enumerate(ys):
        u = probe.joint(y)
        # velocity form of a P controller from u(-1) = 0, e(-1) = 0: u(k) = kp e(k)
        assert u == pytest.approx(7.0 * (ref(k * T0) - y), abs=1e-12)
        assert probe.references[-1] == pytest.approx(ref(k * T0), abs=1e-15)
    assert probe.gains[-1] == pytest.approx([7.0, 0.0, 0.0])
    state = dict(zip(STATE_LABELS, probe.states[-1]))
    assert state['time'] == pytest.approx(4 * T0)
    assert state['command'] == pytest.approx(probe.commands[-1])
    assert state['source'] == 0.0       # safe
    assert probe.node.n_cycles == 5


def test_command_is_clamped_and_dither_added(ros):
    probe = Probe(ros, safe_kp=1000.0, dither='prbs', dither_amplitude=0.05,
                  dither_clock=0.002, seed=3)
    dither = Prbs(amplitude=0.05, clock=0.002, order=15, seed=3)
    u = probe.joint(0.1)                  # e = r(0) - y = 0: the dither alone
    assert u == pytest.approx(dither(0.0), abs=1e-15)
    u = probe.joint(0.0)                  # e = 0.1 m: kp e = 100, clamped to the valve limit
    assert u == pytest.approx(min(1.0, 1.0 + dither(T0)), abs=1e-15)
    u = probe.joint(0.3)                  # PID output -1 (clamped), then the dither, clamped
    assert u == pytest.approx(max(-1.0, -1.0 + dither(2 * T0)), abs=1e-15)
    assert probe.node.n_saturated == (dither(T0) > 0) + (dither(2 * T0) < 0)


def test_malformed_and_non_finite_joint_states_are_dropped_untouched(ros):
    probe = Probe(ros)
    probe.joint(0.099)
    pid_u, design, cycles = probe.node._pid.u, probe.node.design, probe.node.n_cycles
    probe.joint(math.nan, expect_command=False)
    probe.joint(math.inf, expect_command=False)
    probe.joint(0.1, name='rod', expect_command=False)
    assert probe.node.n_joint_nonfinite == 2
    assert probe.node.n_joint_malformed == 1
    after = (probe.node._pid.u, probe.node.design, probe.node.n_cycles)
    assert after == (pid_u, design, cycles)
    status = probe.status()
    assert status['joint_nonfinite'] == '2' and status['joint_malformed'] == '1'


def test_adaptive_gains_place_the_closed_loop_poles_of_the_identified_model(ros):
    theta = cylinder_theta()
    probe = Probe(ros, trust_cycles=3, max_rel_change=0.0)
    for _ in range(2):
        probe.cycle(0.1, theta)
    assert probe.node.design.rule == 'safe'
    probe.cycle(0.1, theta)
    d = probe.node.design
    assert d.rule == 'pole_placement' and probe.node.n_accepted == 1
    # oracle: python-control's closed loop of the identified model and the controller
    plant = control.tf(np.r_[0.0, theta[3:]], np.r_[1.0, theta[:3]], T0)
    ctrl = control.tf(list(d.q), np.convolve([1.0, -1.0], d.r).tolist(), T0)
    loop = control.feedback(control.series(ctrl, plant), 1)
    poles = np.asarray(control.poles(loop))
    wanted = np.exp(T0 * 2 * math.pi * 5.0 * (-0.9 + 1j * math.sqrt(1 - 0.81)))
    assert np.min(np.abs(poles - wanted)) < 1e-6
    assert np.max(np.abs(poles)) < 0.999
    # the command of this cycle went out with the safe gains; the new design runs from the
    # next cycle (the redesign comes after the command)
    assert probe.gains[-1] == pytest.approx([10.0, 0.0, 0.0])
    probe.cycle(0.1, theta)
    assert probe.node.design.gains == pytest.approx(d.gains)
    assert probe.gains[-1] == pytest.approx(list(d.gains))
    status = probe.status()
    assert status['source'] == 'adapted' and status['last_decision'] == 'accepted'
    assert float(status['cost_median_us']) > 0.0


@pytest.mark.parametrize('wild, words', [
    ([math.nan, 0, 0, 0, 0, 0], 'non-finite theta'),
    ('flip', 'sign flip'),
    ('unstable', 'not integrating'),
    ([1.0, 2.0], 'malformed theta'),
])
def test_wild_theta_is_rejected_with_its_reason_and_the_gains_stay(ros, wild, words):
    theta = cylinder_theta()
    probe = Probe(ros, trust_cycles=2, max_rel_change=0.0)
    for _ in range(3):
        probe.cycle(0.1, theta)
    good = probe.node.design
    assert good.rule == 'pole_placement'
    if wild == 'flip':
        wild = theta[:3] + [-v for v in theta[3:]]
    elif wild == 'unstable':
        # the resonance pair of the identified model, and a real pole at 1.05, not at 1
        poles = np.r_[1.05, np.roots(np.r_[1.0, theta[:3]])[np.argsort(
            -np.abs(np.roots(np.r_[1.0, theta[:3]]).imag))[:2]]]
        wild = np.real(np.poly(poles))[1:].tolist() + theta[3:]
    if len(wild) == 6:
        probe.theta(wild)
    else:
        probe.theta(wild, label='a1,b1')
    probe.health()
    probe.joint(0.1)
    assert probe.node.design.q == good.q and probe.node.design.r == good.r
    assert words in probe.node.last_rejection
    status = probe.status()
    assert words in status['last_rejection']
    # a dropped message leaves the last good theta in use; a rejected model holds the gains
    dropped = words in ('non-finite theta', 'malformed theta')
    assert status['source'] == ('adapted' if dropped else 'held')
    assert probe.node.n_unstable_applied == 0


def test_silent_identifier_holds_the_last_good_gains(ros):
    theta = cylinder_theta()
    probe = Probe(ros, trust_cycles=2, max_rel_change=0.0, theta_timeout=0.01)
    for _ in range(3):
        probe.cycle(0.1, theta)
    good = probe.node.design
    for _ in range(15):                    # no theta for 15 samples > theta_timeout
        probe.cycle(0.1, health=False)
    assert probe.node.design.q == good.q and probe.node.design.r == good.r
    assert 'identifier silent' in probe.node.last_reason
    status = probe.status()
    assert status['source'] == 'held' and 'identifier silent' in status['_message']


@pytest.mark.parametrize('skip', [True, False])
def test_a_queued_joint_state_gets_its_command_but_no_redesign(ros, skip):
    probe = Probe(ros, trust_cycles=1, max_rel_change=0.0, overrun_skip=skip,
                  theta_timeout=10.0, health_timeout=10.0)
    probe.theta(cylinder_theta())
    probe.health()
    node = probe.node

    epoch = time.time_ns()   # stamps as a realtime plant sends them (the first is no overrun)

    def joint(stamp_ns):
        msg = JointState(name=['piston'], position=[0.1], velocity=[0.0], effort=[0.0])
        msg.header.stamp = common.ns_to_stamp(epoch + stamp_ns)
        probe.pub_joint.publish(msg)
    # two samples 1 s apart by stamp, handled back to back: the second one was queued
    joint(0)
    joint(1_000_000_000)
    assert ros.spin_until(lambda: len(probe.commands) == 2, 5.0)
    assert node.n_cycles == 2
    assert node.n_retune_skipped == (1 if skip else 0)
    assert node.n_accepted == (1 if skip else 2)
    # a sample that comes fresh (later than half its stamp spacing) is redesigned again
    ros.spin_for(0.05)
    joint(1_001_000_000)
    assert ros.spin_until(lambda: len(probe.commands) == 3, 5.0)
    assert node.n_retune_skipped == (1 if skip else 0)
    assert node.n_accepted == (2 if skip else 3)
    assert int(probe.status()['retunes_skipped_overrun']) == node.n_retune_skipped


def test_rule_and_gains_change_at_run_time_and_invalid_values_are_refused(ros):
    theta = cylinder_theta()
    probe = Probe(ros, trust_cycles=1, max_rel_change=0.0)
    probe.cycle(0.1, theta)
    assert probe.node.design.rule == 'pole_placement'
    node = probe.node
    assert node.set_parameters([Parameter('rule', value='simc')])[0].successful
    probe.cycle(0.1, theta)
    assert node.design.rule == 'simc' and node.design.kd == 0.0
    # manual gains: applied at once, but not when the identified model predicts them unstable
    ok = node.set_parameters([Parameter('tuning', value='manual'), Parameter('kp', value=50.0),
                              Parameter('ki', value=100.0)])
    assert all(r.successful for r in ok), [r.reason for r in ok]
    assert node.design.gains == pytest.approx((50.0, 100.0, 0.0))
    probe.cycle(0.1, theta)
    assert probe.gains[-1] == pytest.approx([50.0, 100.0, 0.0])
    res = node.set_parameters([Parameter('kp', value=5000.0)])[0]
    assert not res.successful and 'predicts closed-loop pole radius' in res.reason
    assert node.design.kp == 50.0
    for name, value, words in (('radius', 1.5, 'out of range'),
                               ('rule', 'magic', 'rule must be one of'),
                               ('error_slow', 10, 'must be longer than error_fast'),
                               ('reference_frequencies', [0.5, -1.0], 'positive frequencies'),
                               ('tuning', 'model', 'needs model_theta')):
        res = node.set_parameters([Parameter(name, value=value)])[0]
        assert not res.successful and words in res.reason, (name, res.reason)
    assert node.get_parameter('tuning').value == 'manual'


def test_model_tuning_designs_once_and_freezes(ros):
    theta = cylinder_theta()
    probe = Probe(ros, tuning='model', model_theta=theta)
    d = probe.node.design
    assert d.rule == 'pole_placement' and 'frozen' in d.note
    other = cylinder_theta(k=0.2)
    for _ in range(3):
        probe.cycle(0.1, other)
    assert probe.node.design is d


def test_open_loop_sends_the_excitation_to_the_valve(ros):
    probe = Probe(ros, mode='open_loop', open_loop_offset=0.05, open_loop_amplitude=0.2,
                  reference_shape='square', reference_frequency=100.0)
    got = [probe.joint(0.1) for _ in range(10)]
    want = [0.05 + 0.2 * (1.0 if (k * T0 * 100.0) % 1.0 < 0.5 - 1e-9 else -1.0)
            for k in range(10)]
    assert got == pytest.approx(want, abs=1e-12)


@pytest.mark.parametrize('text, words', [
    ('miac:\n  ros__parameters:\n    radius: 1.5\n', 'out of range'),
    ('miac:\n  ros__parameters:\n    rule: magic\n', 'rule must be one of'),
    ('miac:\n  ros__parameters:\n    tuning: model\n', 'needs model_theta'),
    ('miac:\n  ros__parameters:\n    radius: [1, 2\n', "Couldn't parse params file"),
])
def test_bad_start_up_yaml_is_one_line_and_a_non_zero_exit(tmp_path, text, words):
    proc = start_with_params_file('miac', text, tmp_path)
    assert_one_line_error(proc, 'miac', [words])
