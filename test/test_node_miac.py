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
publishes joint states and stamped estimates on ``/servo/ident/model`` and reads the
command, the gains and ``/diagnostics``. Every wait is for a count the node keeps (the
timeouts only bound a failure). The oracles are hand-computed control laws, python-control's
closed loop of the identified model and the pure signal generators.
"""

import dataclasses
import math
from pathlib import Path

import control
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rosutil import assert_one_line_error, start_with_params_file
from sensor_msgs.msg import JointState

from servo_ident.loop.estimate import from_fields, ModelEstimate, to_fields
from servo_ident.loop.miac import MiacCore
from servo_ident.nodes import common
from servo_ident.nodes.miac import Miac, SPECS, STATE_LABELS
from servo_ident.signals import Prbs, Sine
# (flake8-import-order sorts servo_ident alphabetically among the third-party packages)
from std_msgs.msg import Float64, Float64MultiArray
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / 'config' / 'miac.yaml')
T0 = 1e-3
MS = 1_000_000
W_H = 2 * math.pi * 59.0


def cylinder_theta(k=0.36, zeta=0.05, w=W_H):
    """Return the ARX(3) theta of k w^2 / (s (s^2 + 2 zeta w s + w^2)) at 1 ms (ZOH)."""
    gd = control.c2d(control.tf([k * w * w], [1.0, 2.0 * zeta * w, w * w, 0.0]), T0, 'zoh')
    num = np.array(gd.num[0][0], dtype=float)
    den = np.array(gd.den[0][0], dtype=float)
    return (np.r_[den[1:], num] / den[0]).tolist()


def model_message(stamp_ns, theta, na=3, nb=3, delay=0, **health):
    """Return the /servo/ident/model message of a (healthy unless told) estimate."""
    fields = {'trace_p': 10.0, 'excitation': 1.0, 'white_fraction': 1.0, 'error_trend': 1.0}
    fields.update(health)
    est = ModelEstimate(stamp_ns, na, nb, delay, np.asarray(theta, dtype=float), **fields)
    names, values = to_fields(est)
    msg = JointState(name=names, position=values)
    msg.header.stamp = common.ns_to_stamp(stamp_ns)
    return msg


class Probe:
    """Plays plant and identifier: one joint state per cycle, waits for the command."""

    def __init__(self, ros, **overrides):
        self.ros = ros
        overrides.setdefault('dither', 'none')
        overrides.setdefault('sample_time', 0.001)   # the stand's 1 kHz (the file: 62.5 Hz)
        self.node = ros.add(Miac, cli_args=['--ros-args', '--params-file', CONFIG],
                            parameter_overrides=[Parameter(k, value=v)
                                                 for k, v in overrides.items()])
        self.core = self.node.core
        p = ros.probe()
        self.pub_joint = p.create_publisher(JointState, '/servo/joint_states',
                                            common.SAMPLE_QOS)
        self.pub_model = p.create_publisher(JointState, '/servo/ident/model',
                                            common.SAMPLE_QOS)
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
        for pub in (self.pub_joint, self.pub_model):
            assert ros.wait_for_subscribers(pub)

    def _on_diag(self, msg):
        for s in msg.status:
            if s.name == 'miac: controller':
                self.statuses.append({kv.key: kv.value for kv in s.values} | {
                    '_message': s.message})

    def _models_seen(self):
        c = self.core
        return c.n_models + c.n_model_nonfinite + c.n_model_malformed

    def model(self, theta, stamp_ns=None, **kw):
        """Publish an estimate (stamped with the previous sample) and wait until it is in."""
        n = self._models_seen()
        stamp = (self.k - 1) * MS if stamp_ns is None else stamp_ns
        msg = theta if isinstance(theta, JointState) else model_message(stamp, theta, **kw)
        self.pub_model.publish(msg)
        assert self.ros.spin_until(lambda: self._models_seen() > n, 5.0)

    def joint(self, y, name='piston', expect_command=True):
        msg = JointState(name=[name], position=[float(y)], velocity=[0.0], effort=[0.0])
        msg.header.stamp = common.ns_to_stamp(self.k * MS)
        node = self.node
        outputs = (self.commands, self.references, self.gains, self.states)
        counts = [len(out) for out in outputs]
        dropped = node.n_joint_malformed + node.n_joint_nonfinite
        held = node.counters['samples_waiting_for_model']
        self.pub_joint.publish(msg)
        if expect_command:
            def arrived():
                return all(len(out) > c for out, c in zip(outputs, counts))
            assert self.ros.spin_until(arrived, 5.0)
            self.k += 1
            return self.commands[-1]
        # dropped or held: wait for the node's count of it, not for a time
        assert self.ros.spin_until(
            lambda: node.n_joint_malformed + node.n_joint_nonfinite > dropped
            or node.counters['samples_waiting_for_model'] > held, 5.0)
        return None

    def cycle(self, y, theta=None):
        if theta is not None:
            self.model(theta)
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
        if isinstance(shipped[spec.name], list):
            value = list(value)
        assert value == shipped[spec.name], spec.name
    # the empty array keeps its type: ros2 param get / dump / load work, and a list of
    # integers is taken as doubles (ros2 param set /miac model_theta "[1, 2]")
    param = node.get_parameter('model_theta')
    assert param.type_ == Parameter.Type.DOUBLE_ARRAY and list(param.value) == []
    assert node.describe_parameter('model_theta').type == ParameterType.PARAMETER_DOUBLE_ARRAY
    res = node.set_parameters([Parameter('model_theta', value=[1, 2])])[0]
    assert res.successful, res.reason
    param = node.get_parameter('model_theta')
    assert param.type_ == Parameter.Type.DOUBLE_ARRAY and list(param.value) == [1.0, 2.0]


def test_empty_array_parameters_survive_get_dump_and_load_over_the_services(ros, tmp_path):
    # what `ros2 param get / dump / load` do: the parameter services of the running node
    node = ros.add(Miac, cli_args=['--ros-args', '--params-file', CONFIG])
    client = AsyncParameterClient(ros.probe('param_client'), 'miac')
    assert ros.spin_until(lambda: client.services_are_ready(), 10.0)

    def call(future):
        assert ros.spin_until(future.done, 10.0)
        return future.result()

    got = call(client.get_parameters(['model_theta', 'reference_frequencies'])).values
    assert [v.type for v in got] == [ParameterType.PARAMETER_DOUBLE_ARRAY] * 2
    assert list(got[0].double_array_value) == [] and list(got[1].double_array_value) == [
        0.2, 0.5, 1.0]
    dumped = tmp_path / 'miac.yaml'              # a dump of the two, loaded back
    dumped.write_text('miac:\n  ros__parameters:\n    model_theta: []\n'
                      '    reference_frequencies: [0.25, 0.5]\n')
    results = call(client.load_parameter_file(str(dumped))).results
    assert [r.successful for r in results] == [True, True], [r.reason for r in results]
    assert list(node.get_parameter('reference_frequencies').value) == [0.25, 0.5]
    assert node.get_parameter('model_theta').type_ == Parameter.Type.DOUBLE_ARRAY
    # `ros2 param set /miac model_theta "[]"` (an untyped empty list) keeps the type too
    res = call(client.set_parameters([Parameter('model_theta', value=[])])).results[0]
    assert res.successful and node.get_parameter('model_theta').type_ == \
        Parameter.Type.DOUBLE_ARRAY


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
    assert probe.core.n_saturated == (dither(T0) > 0) + (dither(2 * T0) < 0)


def test_malformed_and_non_finite_joint_states_are_dropped_untouched(ros):
    probe = Probe(ros)
    probe.joint(0.099)
    pid_u, design, cycles = probe.core.pid.u, probe.node.design, probe.node.n_cycles
    probe.joint(math.nan, expect_command=False)
    probe.joint(math.inf, expect_command=False)
    probe.joint(0.1, name='rod', expect_command=False)
    assert probe.node.n_joint_nonfinite == 2
    assert probe.node.n_joint_malformed == 1
    after = (probe.core.pid.u, probe.node.design, probe.node.n_cycles)
    assert after == (pid_u, design, cycles)
    n = len(probe.commands)
    probe.joint(0.1)                       # the next good sample: exactly one command
    assert len(probe.commands) == n + 1 and probe.node.n_cycles == cycles + 1
    status = probe.status()
    assert status['joint_nonfinite'] == '2' and status['joint_malformed'] == '1'


def test_adaptive_gains_place_the_closed_loop_poles_of_the_identified_model(ros):
    theta = cylinder_theta()
    probe = Probe(ros, trust_cycles=3, max_rel_change=0.0, gain_filter_tau=0.0)
    for _ in range(2):
        probe.cycle(0.1, theta)
    assert probe.node.design.rule == 'safe'
    probe.cycle(0.1, theta)
    d = probe.node.design
    assert d.rule == 'pole_placement' and probe.core.n_accepted == 1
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
    ('names', 'malformed model'),
])
def test_wild_models_are_rejected_with_their_reason_and_the_gains_stay(ros, wild, words):
    theta = cylinder_theta()
    probe = Probe(ros, trust_cycles=2, max_rel_change=0.0, gain_filter_tau=0.0)
    for _ in range(3):
        probe.cycle(0.1, theta)
    good = probe.node.design
    assert good.rule == 'pole_placement'
    if wild == 'flip':
        wild = theta[:3] + [-v for v in theta[3:]]
    elif wild == 'unstable':
        # the resonance pair of the identified model, and a real pole at 1.05, not at 1
        roots = np.roots(np.r_[1.0, theta[:3]])
        poles = np.r_[1.05, roots[np.argsort(-np.abs(roots.imag))[:2]]]
        wild = np.real(np.poly(poles))[1:].tolist() + theta[3:]
    if wild == 'names':
        msg = model_message((probe.k - 1) * MS, theta)
        msg.name = ['b1'] + list(msg.name[1:])
        probe.model(msg)
    else:
        probe.model(wild)
    probe.joint(0.1)
    assert probe.node.design.q == good.q and probe.node.design.r == good.r
    assert words in probe.core.last_rejection
    status = probe.status()
    assert words in status['last_rejection']
    # a dropped message leaves the last good model in use; a rejected model holds the gains
    dropped = words in ('non-finite theta', 'malformed model')
    assert status['source'] == ('adapted' if dropped else 'held')
    assert probe.core.n_unstable_applied == 0


def test_silent_identifier_holds_the_last_good_gains(ros):
    theta = cylinder_theta()
    probe = Probe(ros, trust_cycles=2, max_rel_change=0.0, gain_filter_tau=0.0, theta_timeout=0.01)
    for _ in range(3):
        probe.cycle(0.1, theta)
    good = probe.node.design
    for _ in range(15):                    # no estimate for 15 samples > theta_timeout
        probe.cycle(0.1)
    assert probe.node.design.q == good.q and probe.node.design.r == good.r
    assert 'identifier silent' in probe.core.last_reason
    status = probe.status()
    assert status['source'] == 'held' and 'identifier silent' in status['_message']


def test_a_queued_joint_state_gets_its_command_but_no_redesign(ros):
    probe = Probe(ros, trust_cycles=1, max_rel_change=0.0, gain_filter_tau=0.0, theta_timeout=10.0)
    node = probe.node
    # the test of the arrival spacing against the stamp spacing, on given numbers
    assert not node._overrun(0, 0)                      # the first sample
    assert node._overrun(1_000, 1_000_000)              # handled 1 us after, stamped 1 ms
    assert not node._overrun(2_000_000, 2_000_000)      # on time again
    node._last_arrival = None
    probe.model(cylinder_theta(), stamp_ns=0)
    cycles = node.n_cycles
    node._last_arrival = (10**18, -MS)   # the previous sample 'came' later than this one
    probe.joint(0.1)
    assert node.n_cycles == cycles + 1 and probe.core.n_retune_skipped == 1
    assert probe.core.n_accepted == 0
    assert int(probe.status()['retunes_skipped_overrun']) == 1


def test_diagnostics_go_out_on_sample_time(ros):
    probe = Probe(ros, diagnostics_period=0.005)
    stamps = []
    probe.ros.probe('stamps').create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: stamps.append(common.stamp_to_ns(m.header.stamp)), common.DIAGNOSTICS_QOS)
    # both the probe's and this subscription matched before the first sample
    assert ros.spin_until(lambda: probe.node._pub_diag.get_subscription_count() >= 2)
    for _ in range(16):
        probe.joint(0.1)
    assert ros.spin_until(lambda: len(stamps) >= 3 and len(probe.statuses) >= 3, 5.0)
    assert stamps[:3] == [5 * MS, 10 * MS, 15 * MS]     # every 5 samples, sample-stamped
    assert [int(s['cycles']) for s in probe.statuses[:3]] == [6, 11, 16]


def test_rule_and_gains_change_at_run_time_and_invalid_values_are_refused(ros):
    theta = cylinder_theta()
    probe = Probe(ros, trust_cycles=1, max_rel_change=0.0, gain_filter_tau=0.0)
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
                               ('white_min', 2.0, 'out of range'),
                               ('reference_frequencies', [0.5, -1.0], 'positive frequencies'),
                               ('tuning', 'model', 'needs model_theta')):
        res = node.set_parameters([Parameter(name, value=value)])[0]
        assert not res.successful and words in res.reason, (name, res.reason)
    assert node.get_parameter('tuning').value == 'manual'
    # model_theta (typed) set at run time, then the frozen design from it
    res = node.set_parameters([Parameter('model_theta', value=theta),
                               Parameter('tuning', value='model')])
    assert all(r.successful for r in res), [r.reason for r in res]
    assert node.design.rule == 'simc' and 'frozen' in node.design.note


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


def test_lockstep_holds_a_sample_until_the_estimate_of_two_samples_before(ros):
    theta = cylinder_theta()
    probe = Probe(ros, use_sim_time=True, trust_cycles=1, max_rel_change=0.0, gain_filter_tau=0.0)
    core = probe.core
    assert core.lockstep and core.first_model_sample == 3
    for _ in range(5):                       # samples 0..4: the first estimate is due at 3
        probe.joint(0.1)
    assert probe.gains[-1] == pytest.approx([10.0, 0.0, 0.0])
    probe.model(theta, stamp_ns=2 * MS)      # early (before it is due): not used
    assert probe.joint(0.1, expect_command=False) is None   # sample 5 waits for estimate 3
    assert probe.node.counters['samples_waiting_for_model'] == 1
    outputs = (probe.commands, probe.gains, probe.states)
    counts = [len(out) for out in outputs]
    probe.model(theta, stamp_ns=3 * MS)
    assert ros.spin_until(lambda: all(len(o) > c for o, c in zip(outputs, counts)), 5.0)
    probe.k += 1
    state = dict(zip(STATE_LABELS, probe.states[-1]))
    assert state['time'] == pytest.approx(5 * T0) and state['source'] == 1.0   # adapted
    assert core.model_estimate.stamp_ns == 3 * MS
    assert probe.gains[-1] == pytest.approx(list(core.design.gains))
    assert core.n_model_missing == 0
    status = probe.status()
    assert status['sync'] == 'lockstep' and status['samples_waiting_for_model'] == '0'


def test_lockstep_commands_do_not_depend_on_when_the_estimates_arrive(ros):
    # the node gets the estimate of sample k - 2 just before or just after sample k (seeded
    # coin), on another topic; the oracle is a bare core on the same plant, offered each
    # estimate only when its sample waits for it
    theta = np.array(cylinder_theta())
    probe = Probe(ros, use_sim_time=True, trust_cycles=3, max_rel_change=0.2,
                  dither='prbs', dither_amplitude=0.02, dither_clock=0.003)
    oracle = MiacCore(probe.core.config)
    a, b = theta[:3], theta[3:]

    def estimate_of(k):
        return model_message(k * MS, theta * (1 + 1e-3 * math.sin(k)))

    def plant(ys, us):
        return float(-a @ np.array(ys[:-4:-1]) + b @ np.array(us[:-4:-1]))

    rng = np.random.default_rng(5)
    ys, us = [0.1] * 3, [0.0] * 3
    for k in range(60):
        joint = JointState(name=['piston'], position=[ys[-1]], header=probe_header(k))
        n = len(probe.commands)
        first = [joint] if rng.random() < 0.5 else []      # the sample before its estimate
        for msg in first + ([estimate_of(k - 2)] if k >= 5 else []) + [joint][len(first):]:
            (probe.pub_joint if msg is joint else probe.pub_model).publish(msg)
        assert ros.spin_until(lambda: len(probe.commands) > n, 5.0)
        us.append(probe.commands[-1])
        ys.append(plant(ys, us))
    oys, ous, pending = [0.1] * 3, [0.0] * 3, 3
    for k in range(60):
        while oracle.waiting_for_model(k * MS):
            msg = estimate_of(pending)
            est, _ = from_fields(k, msg.name, msg.position)
            oracle.offer_model(dataclasses.replace(est, stamp_ns=pending * MS))
            pending += 1
        ous.append(oracle.step(k * MS, oys[-1]).command)
        oys.append(plant(oys, ous))
    assert us == ous                               # bit for bit
    counts = probe.core.counters()
    assert counts['accepted_cycles'] > 20 and counts['redesigns_without_their_model'] == 0
    assert probe.node.counters['model_wait_timeouts'] == 0


@pytest.mark.slow
def test_lockstep_runs_without_a_vanished_identifier_after_model_wait_timeout(ros):
    # the one wall-time path: a fault fallback, so the loop never deadlocks
    probe = Probe(ros, use_sim_time=True, model_wait_timeout=0.05)
    node = probe.node
    for _ in range(5):
        probe.joint(0.1)
    n = len(probe.commands)
    probe.pub_joint.publish(JointState(name=['piston'], position=[0.1],
                                       header=probe_header(probe.k)))
    assert ros.spin_until(lambda: len(probe.commands) > n, 30.0)   # released by the timer
    probe.k += 1
    assert node.counters['model_wait_timeouts'] == 1
    assert probe.core.n_model_missing == 1
    probe.joint(0.1)                         # no wait while the identifier stays away
    probe.model(cylinder_theta(), stamp_ns=5 * MS)   # back: sample 7 waits for estimate 5
    assert probe.joint(0.1) is not None
    assert probe.joint(0.1, expect_command=False) is None      # sample 8 waits for 6
    assert node.counters['model_wait_timeouts'] == 1


def probe_header(k):
    """Return the header of sample ``k``."""
    msg = JointState()
    msg.header.stamp = common.ns_to_stamp(k * MS)
    return msg.header


def test_a_structure_change_of_the_identifier_is_followed(ros):
    theta = cylinder_theta()
    probe = Probe(ros, trust_cycles=1, max_rel_change=0.0, gain_filter_tau=0.0)
    for _ in range(3):
        probe.cycle(0.1, theta)
    before = probe.node.design
    probe.model(theta, delay=1)
    probe.joint(0.1)
    assert probe.core.n_structure_changes == 1
    assert (probe.node.supervisor.structure.na, probe.node.supervisor.structure.d) == (3, 1)
    assert probe.node.design.rule == 'pole_placement' and probe.node.design != before
    status = probe.status()
    assert 'ARX(3,3,0) -> ARX(3,3,1)' in status['last_structure_change']


@pytest.mark.parametrize('text, words', [
    ('miac:\n  ros__parameters:\n    radius: 1.5\n', 'out of range'),
    ('miac:\n  ros__parameters:\n    rule: magic\n', 'rule must be one of'),
    ('miac:\n  ros__parameters:\n    tuning: model\n', 'needs model_theta'),
    ('miac:\n  ros__parameters:\n    model_theta: [1, 2]\n', 'model_theta'),
    ('miac:\n  ros__parameters:\n    radius: [1, 2\n', "Couldn't parse params file"),
])
def test_bad_start_up_yaml_is_one_line_and_a_non_zero_exit(tmp_path, text, words):
    proc = start_with_params_file('miac', text, tmp_path)
    assert_one_line_error(proc, 'miac', [words])
