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
The plant node in-process (``docs/design.md``): modes, stamps, watchdog, parameters.

One Context per test (the ``ros`` fixture), the shipped YAML plus overrides, a probe node
that plays the controller, bounded spinning.
"""

from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from rosutil import assert_one_line_error, start_with_params_file
from sensor_msgs.msg import FluidPressure, JointState

from servo_ident.nodes import common
from servo_ident.nodes.plant import Plant
from servo_ident.nodes.plant_config import SPECS
from servo_ident.plant import dac_output, initial_state, PlantParams, TestStand
# (flake8-import-order sorts servo_ident alphabetically among the third-party packages)
from std_msgs.msg import Float64
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / 'config' / 'plant.yaml')
#: config/plant.yaml runs the processes layout at 62.5 Hz; the tests run the stand's 1 kHz
STAND_RATE = {'sample_time': 0.001, 'substeps': 10}
PROCESSES_RATE = {'sample_time': 0.016, 'substeps': 160}
TS_NS = 1_000_000
DEEP = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)


def stamp_ns(msg):
    return common.stamp_to_ns(msg.header.stamp)


class Rig:
    """The plant under test and a probe that answers every joint state with a command."""

    def __init__(self, ros, policy=None, **overrides):
        self.ros = ros
        overrides = {**STAND_RATE, **overrides}   # the stand's 1 kHz, not the file's 62.5 Hz
        self.node = ros.add(Plant, cli_args=['--ros-args', '--params-file', CONFIG],
                            parameter_overrides=[Parameter(k, value=v)
                                                 for k, v in overrides.items()])
        self.probe = ros.probe()
        self.joint, self.applied, self.diag, self.clock, self.pressure = [], [], [], [], []
        self.policy = policy          # k, msg -> command (float) or None (stay silent)
        self.pub = self.probe.create_publisher(Float64, '/servo/command', common.SAMPLE_QOS)
        self.probe.create_subscription(JointState, '/servo/joint_states', self._on_joint, DEEP)
        self.probe.create_subscription(JointState, '/servo/applied_command',
                                       self.applied.append, DEEP)
        self.probe.create_subscription(DiagnosticArray, '/diagnostics', self.diag.append, DEEP)
        self.probe.create_subscription(Clock, '/clock', self.clock.append, 10)
        self.probe.create_subscription(FluidPressure, '/servo/pressure_a', self.pressure.append,
                                       common.SENSOR_QOS)

    def _on_joint(self, msg):
        self.joint.append(msg)
        if self.policy is not None:
            u = self.policy(len(self.joint) - 1, msg)
            if u is not None:
                self.send(u)

    def send(self, u):
        self.pub.publish(Float64(data=float(u)))

    def spin_until_samples(self, n, timeout=20.0):
        assert self.ros.spin_until(lambda: len(self.applied) >= n, timeout=timeout), (
            f'{len(self.applied)} of {n} samples')

    def status(self):
        for arr in reversed(self.diag):
            for st in arr.status:
                if st.name == 'plant: test stand':
                    return st, {kv.key: kv.value for kv in st.values}
        return None, {}


def by_stamp(msgs):
    return {stamp_ns(m): m for m in msgs}


def check_stamps(rig, n):
    stamps = np.array([stamp_ns(m) for m in rig.applied[:n]])
    joint = by_stamp(rig.joint)
    assert np.all(np.diff(stamps) == TS_NS), 'stamps must step by exactly the sample time'
    assert all(s in joint for s in stamps), 'each applied command pairs with a joint state'
    return stamps


# ------------------------------------------------------------------------- lockstep
def test_lockstep_stamps_clock_commands_and_physics_equal_the_offline_stand(ros):
    commands = np.r_[np.full(150, 1.0), 0.3 * np.sin(np.arange(150) * 0.05)]
    # a generous lockstep_timeout: a scheduler stall must not turn into a held sample here
    rig = Rig(ros, policy=lambda k, msg: commands[k] if k < 300 else 0.0, mode='lockstep',
              initial_position=0.01, seed=3, lockstep_timeout=5.0)
    rig.spin_until_samples(300)
    stamps = check_stamps(rig, 300)
    assert stamps[0] == 0
    assert [m.position[0] for m in rig.applied[:300]] == list(dac_output(commands, 16))
    assert rig.node.n_timeouts == 0
    # /clock carries the sample instants, published before the sample
    clock = [common.stamp_to_ns(c.clock) for c in rig.clock]
    assert clock[:5] == [0, TS_NS, 2 * TS_NS, 3 * TS_NS, 4 * TS_NS]
    # the node is the offline stand with the same seed and commands, sample for sample
    params = PlantParams()
    stand = TestStand(params, seed=3, x0=initial_state(params, 0.01))
    offline = [stand.step(u) for u in commands]
    assert [m.position[0] for m in rig.joint[:300]] == [m.position for m in offline]
    assert [m.effort[0] for m in rig.joint[:300]] == [m.force for m in offline]
    assert [m.fluid_pressure for m in rig.pressure[:300]] == [m.pressure_a for m in offline]
    # a positive command extends the piston at the steady flow-balance speed (0.4091 m/s,
    # test_plant_physics): the slope of the measured position over samples 100..149
    pos = np.array([m.position[0] for m in rig.joint[100:150]])
    speed = np.polyfit(np.arange(50) * 1e-3, pos, 1)[0]
    assert speed == pytest.approx(0.4091, rel=0.005)


def test_lockstep_runs_fast_and_without_timeouts(ros):
    rig = Rig(ros, policy=lambda k, msg: 0.05, mode='lockstep', lockstep_timeout=5.0)
    rig.spin_until_samples(2000, timeout=30.0)
    check_stamps(rig, 2000)
    assert rig.node.n_timeouts == 0 and rig.node.n_late == 0


def test_lockstep_timeout_holds_the_previous_command_and_the_watchdog_centres(ros):
    # the controller answers 10 samples, then falls silent: each sample waits
    # lockstep_timeout (wall time, which the watchdog counts as silence too), holds the
    # command, and once command_timeout of silence has passed the valve is centred
    rig = Rig(ros, policy=lambda k, msg: 0.25 if k < 10 else None, mode='lockstep',
              lockstep_timeout=0.01, command_timeout=0.02)
    rig.spin_until_samples(40)
    applied = [m.position[0] for m in rig.applied[:40]]
    last = rig.node.last_command_sample
    first_zero = applied.index(0.0)
    # silence after j timed-out samples: j T_s + (>= j * 0.01 s waited) -> centred at j = 2
    # (j = 1 only if the first wait alone took >= 0.019 s), not after 20 samples of plant time
    assert first_zero - last in (1, 2)
    assert applied[:first_zero] == [dac_output(0.25, 16)] * first_zero
    assert applied[first_zero:] == [0.0] * (40 - first_zero)
    assert rig.node.n_timeouts >= 40 - first_zero and rig.node.watchdog_active
    assert rig.node.n_watchdog == 1
    assert ros.spin_until(lambda: rig.status()[0] is not None
                          and rig.status()[1]['watchdog_active'] == 'True')
    status, fields = rig.status()
    assert status.level == bytes([1]) and 'watchdog' in status.message
    assert 'valve centred' in status.message
    # commands come back: the watchdog releases
    rig.policy = lambda k, msg: 0.1
    rig.spin_until_samples(len(rig.applied) + 5)
    assert not rig.node.watchdog_active
    assert rig.applied[-1].position[0] == dac_output(0.1, 16)


def test_a_late_answer_after_a_lockstep_timeout_does_not_shift_later_commands(ros):
    # the controller misses sample 10 and sends its answer only after sample 11 came: that
    # stale answer must not be applied to sample 11 (nor shift every later command by one)
    def value(k):
        return 0.01 * (k % 40) - 0.2

    def policy(k, msg):
        if k == 10:
            return None
        if k == 11:
            rig.send(value(10))
        return value(k)

    # (a timeout long enough that only the missing answer times out on a loaded machine;
    # the scheduler core has the fake-clock version of this in test_scheduler)
    rig = Rig(ros, policy=policy, mode='lockstep', lockstep_timeout=0.5, command_timeout=1.0)
    rig.spin_until_samples(40)
    applied = [m.position[0] for m in rig.applied[:40]]
    expected = [dac_output(value(k), 16) for k in range(40)]
    expected[10] = expected[9]  # timed out: the previous command held
    assert applied == expected
    assert rig.node.n_timeouts == 1 and rig.node.n_stale == 1


def test_non_finite_commands_are_dropped_and_counted(ros):
    bad = {10: float('nan'), 11: float('inf'), 12: -float('inf')}

    def policy(k, msg):
        return bad.get(k, 0.2 if k < 10 else -0.2)

    # command_timeout well above the 3 x 0.05 s waited out, so the watchdog stays out of it;
    # lockstep diagnostics go out on sample time: every 10 samples here
    rig = Rig(ros, policy=policy, mode='lockstep', lockstep_timeout=0.05, command_timeout=1.0,
              diagnostics_period=0.01)
    rig.spin_until_samples(30)
    applied = [m.position[0] for m in rig.applied[:30]]
    # the non-finite answers are no command: those samples time out and hold 0.2
    assert all(np.isfinite(applied)) and all(np.isfinite(m.position[0]) for m in rig.joint)
    assert rig.node.n_nonfinite == 3 and rig.node.n_timeouts >= 3
    held = applied.index(dac_output(-0.2, 16))
    assert held >= 13 and applied[:held] == [dac_output(0.2, 16)] * held
    assert set(applied[held:]) == {dac_output(-0.2, 16)}
    ros.spin_until(lambda: rig.status()[1].get('nonfinite_dropped') == '3', timeout=3.0)
    assert rig.status()[1]['nonfinite_dropped'] == '3'


@pytest.mark.parametrize('error_fraction, level, name', [(0.5, 1, 'WARN'), (0.1, 2, 'ERROR')])
def test_timed_out_samples_raise_the_diagnostics_level(ros, error_fraction, level, name):
    # the controller answers every tenth sample too late (after the next one came): 10 % of
    # the window times out, counted as late; sample counts only (a loaded machine can only
    # add timeouts, never remove them)
    def policy(k, msg):
        if k % 10 == 5:
            return None
        if k % 10 == 6:
            rig.send(0.0)      # the late answer to sample k - 1: stale
        return 0.0

    rig = Rig(ros, policy=policy, mode='lockstep',
              lockstep_timeout=0.05, command_timeout=1.0, diagnostics_period=0.01,
              health_window=100, health_warn_fraction=0.05,
              health_error_fraction=error_fraction)
    rig.spin_until_samples(121)
    assert ros.spin_until(lambda: int(rig.status()[1].get('sample', 0)) >= 120, timeout=5.0)
    status, fields = rig.status()
    assert fields['health'] == name and status.level == bytes([level]), status
    assert float(fields['late_fraction']) >= 0.1 and 'late' in status.message
    assert int(fields['lockstep_timeouts']) >= 12 and fields['late_commands'] == '0'
    assert int(fields['stale_commands']) >= 12
    if level == 1:
        assert float(fields['late_fraction']) < 0.5, 'the machine missed 40 % by itself'


# ------------------------------------------------------------------------- realtime
def test_realtime_stamps_zoh_and_speed(ros):
    rig = Rig(ros, policy=lambda k, msg: 0.5, mode='realtime', initial_position=0.01,
              command_timeout=1.0)
    rig.spin_until_samples(400, timeout=20.0)
    stamps = check_stamps(rig, 400)
    # stamps are the node's start time plus k T_s
    assert stamps[0] % TS_NS == rig.node.stamp_origin_ns % TS_NS
    applied = np.array([m.position[0] for m in rig.applied[:400]])
    assert set(applied) <= {0.0, dac_output(0.5, 16)}
    first = int(np.argmax(applied > 0))
    assert np.all(applied[first:] == dac_output(0.5, 16))   # zero-order hold of the latest
    # late commands: a sample without a fresh command is counted, never more than samples
    assert 0 <= rig.node.n_late < rig.node.stand.k
    joint = by_stamp(rig.joint)
    pos = np.array([joint[s].position[0] for s in stamps[300:400]])
    speed = np.polyfit(np.arange(100) * 1e-3, pos, 1)[0]
    assert speed == pytest.approx(0.2064, rel=0.01)          # flow balance at s = 0.5


def test_realtime_watchdog_centres_the_valve(ros):
    rig = Rig(ros, mode='realtime', command_timeout=0.05)
    for _ in range(20):
        rig.send(0.4)
        ros.spin_for(0.005)
    assert ros.spin_until(lambda: rig.node.watchdog_active, timeout=5.0)
    ros.spin_for(0.05)
    rig.spin_until_samples(rig.node.stand.k)       # every published sample has arrived
    # by sample index k = (stamp - origin) / T_s: a loaded machine may skip samples
    applied = {(stamp_ns(m) - rig.node.stamp_origin_ns) // TS_NS: m.position[0]
               for m in rig.applied}
    last = rig.node.last_command_sample
    first_zero = min(k for k, u in applied.items() if k > last and u == 0.0)
    # held for command_timeout / T_s = 50 samples after the last command's sample
    assert first_zero - last == 50
    assert {u for k, u in applied.items() if last <= k < first_zero} == {dac_output(0.4, 16)}
    assert {u for k, u in applied.items() if k >= first_zero} == {0.0}
    assert rig.node.n_watchdog == 1
    assert ros.spin_until(lambda: 'watchdog' in (rig.status()[0].message
                                                 if rig.status()[0] else ''), timeout=3.0)


# ------------------------------------------------------------------------- parameters
def test_parameter_changes_take_effect_without_a_state_jump(ros):
    rig = Rig(ros, policy=lambda k, msg: 0.0, mode='lockstep', seed=1)
    rig.spin_until_samples(100)
    before = rig.node.stand.state
    res = rig.node.set_parameters([Parameter('load_force', value=1500.0),
                                   Parameter('mass', value=150.0),
                                   Parameter('supply_pressure', value=8e6)])
    assert all(r.successful for r in res)
    np.testing.assert_array_equal(rig.node.stand.state, before)   # no jump
    p = rig.node.stand.params
    assert (p.load_force, p.mass, p.supply_pressure) == (1500.0, 150.0, 8e6)
    n = len(rig.applied)
    rig.spin_until_samples(n + 400)
    # at rest the force transducer reads the load: 500 N before, 1500 N after
    force = np.array([m.effort[0] for m in rig.joint])
    assert np.mean(force[50:100]) == pytest.approx(500.0, abs=3.0)
    assert np.mean(force[-100:]) == pytest.approx(1500.0, abs=3.0)
    pos = np.array([m.position[0] for m in rig.joint])
    assert np.max(np.abs(np.diff(pos))) < 1e-4                      # continuous


@pytest.mark.parametrize('name, value, reason', [
    ('mass', -1.0, 'out of range'),
    ('friction_static', 100.0, 'friction_static (100 N) must be at least friction_coulomb'),
    ('supply_tau', 0.0005, 'supply_tau: must be 0 (constant supply) or >= 0.001 s'),
    ('command_timeout', float('nan'), 'command_timeout out of range'),
    ('sample_time', 0.002, 'read-only'),
    ('health_warn_fraction', 0.5, 'warn_fraction (0.5) <= error_fraction (0.1)'),
])
def test_invalid_parameter_is_refused_with_a_reason(ros, name, value, reason):
    rig = Rig(ros, mode='lockstep')
    res = rig.node.set_parameters([Parameter(name, value=value)])[0]
    assert not res.successful and reason in res.reason, res.reason
    assert rig.node.stand.params == PlantParams()


def test_refusal_reason_over_the_parameter_service(ros):
    rig = Rig(ros, mode='lockstep')
    client = rig.probe.create_client(SetParameters, '/plant/set_parameters')
    assert client.wait_for_service(timeout_sec=10.0)
    req = SetParameters.Request(parameters=[Parameter('rod', value=0.05).to_parameter_msg(),
                                            Parameter('mass', value=0.5).to_parameter_msg()])
    future = client.call_async(req)
    ros.executor.spin_until_future_complete(future, timeout_sec=10.0)
    results = future.result().results
    assert not results[0].successful and 'read-only' in results[0].reason
    assert not results[1].successful and 'mass' in results[1].reason


def test_every_parameter_is_described_with_a_range_and_in_the_yaml(ros):
    rig = Rig(ros, mode='lockstep')
    shipped = yaml.safe_load(open(CONFIG))['plant']['ros__parameters']
    assert set(shipped) == {s.name for s in SPECS}
    for spec in SPECS:
        desc = rig.node.describe_parameter(spec.name)
        assert desc.description, spec.name
        default = PROCESSES_RATE.get(spec.name, spec.default)
        assert shipped[spec.name] == pytest.approx(default) or shipped[spec.name] == (
            default), spec.name
        if isinstance(spec.default, float):
            assert desc.floating_point_range, spec.name
        elif isinstance(spec.default, int) and not isinstance(spec.default, bool):
            assert desc.integer_range, spec.name


# ------------------------------------------------------------------------- start-up
@pytest.mark.parametrize('yaml_text, words', [
    ('rod: 0.05', ['rod (50 mm) must be narrower than the bore (40 mm)']),
    ('mass: -5.0', ['mass', 'out of range']),
    ('mode: fast', ['mode must be one of']),
])
def test_invalid_yaml_is_one_line_and_a_non_zero_exit(tmp_path, yaml_text, words):
    proc = start_with_params_file(
        'plant', 'plant:\n  ros__parameters:\n    ' + yaml_text + '\n', tmp_path)
    assert_one_line_error(proc, 'plant', words)
