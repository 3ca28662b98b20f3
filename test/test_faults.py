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
Fault tests (issue 6 item 2): garbage inputs, a killed controller, a restarted identifier, DDS.

Garbage goes in-process (the ``ros`` fixture) into each node alone, through the probes of the
node tests; the faults that are processes (kill -9, restart, two runs on two domains) run the
nodes as ``python -m servo_ident.nodes.<name>`` on their own ``ROS_DOMAIN_ID`` (40..99, one
per test) with ``LOCALHOST`` discovery, watched by a probe on that domain.
"""

from collections import deque
from collections.abc import Mapping
import math
import pickle
import struct

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from numpy.testing import assert_array_equal
import pytest
from sensor_msgs.msg import JointState

from servo_ident.nodes import common
from servo_ident.plant import dac_output
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension
from test_node_identifier import arx_record, joint, messages, oracle, T, T0
from test_node_identifier import Rig as IdentifierRig
from test_node_miac import cylinder_theta, Probe as MiacProbe
from test_node_plant import Rig as PlantRig

BIG = 1e300


def plain(obj, depth=0):
    """Return ``obj`` as nested builtins (arrays as bytes) to compare states bit-exactly."""
    if depth > 8:
        return repr(obj)
    if isinstance(obj, np.ndarray):
        return ('array', obj.dtype.str, obj.shape, obj.tobytes())
    if isinstance(obj, float):
        return ('float', struct.pack('<d', obj))
    if isinstance(obj, (str, int, bool, bytes, type(None))):
        return obj
    if isinstance(obj, Mapping):
        return {k: plain(v, depth + 1) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, deque)):
        return [plain(v, depth + 1) for v in obj]
    fields = getattr(obj, '__dict__', None)
    if fields is None and hasattr(obj, '__slots__'):
        fields = {k: getattr(obj, k) for k in obj.__slots__ if hasattr(obj, k)}
    if fields is None:
        return repr(obj)
    return (type(obj).__name__, plain(fields, depth + 1))


def snapshot(*objects) -> bytes:
    """Return the objects' state as bytes: equal bytes = bit-identical state."""
    return pickle.dumps(plain(list(objects)))


def joint_msg(stamp_ns, name, position=(), velocity=(), effort=()):
    msg = JointState(name=list(name), position=[float(v) for v in position],
                     velocity=[float(v) for v in velocity], effort=[float(v) for v in effort])
    msg.header.stamp = common.ns_to_stamp(stamp_ns)
    return msg


# ------------------------------------------------------------------------- garbage
def test_plant_drops_and_counts_garbage_commands_without_advancing(ros):
    rig = PlantRig(ros, mode='lockstep', lockstep_timeout=60.0, command_timeout=60.0)
    assert ros.wait_for_subscribers(rig.pub)
    rig.spin_until_samples(0)
    assert ros.spin_until(lambda: len(rig.joint) >= 1)
    plant = rig.node
    before = snapshot(plant.stand.state, plant.stand.k)
    for u in (math.nan, math.inf, -math.inf, -math.nan):
        rig.send(u)
    assert ros.spin_until(lambda: plant.n_nonfinite >= 4)
    ros.spin_for(0.1)
    assert plant.n_nonfinite == 4 and plant.n_commands == 0
    assert snapshot(plant.stand.state, plant.stand.k) == before, 'a dropped command moved it'
    assert len(rig.applied) == 0
    # a huge finite command is a valid command the D/A saturates (counted, applied as +-1)
    rig.send(BIG)
    rig.spin_until_samples(1)
    rig.send(-BIG)
    rig.spin_until_samples(2)
    bits = plant.stand.params.dac_bits
    assert [m.position[0] for m in rig.applied[:2]] == [dac_output(1.0, bits),
                                                        dac_output(-1.0, bits)]
    assert plant.n_saturated == 2 and plant.n_nonfinite == 4
    assert np.all(np.isfinite(plant.stand.state))


def test_identifier_drops_and_counts_garbage_on_both_inputs_state_untouched(ros):
    rig = IdentifierRig(ros)
    u, y = arx_record(300, seed=11)
    rig.feed(messages(u[:200], y[:200]))
    rig.settle(197)
    node = rig.node
    est = node.estimator
    before = snapshot(est.state_dict())
    past = T0 + 150 * T                   # a stamp already processed: backwards in time
    nxt = T0 + 200 * T                    # the next sample's stamp
    garbage = {
        'u': [joint_msg(nxt, ['valve'], [math.nan]), joint_msg(nxt, ['valve'], [math.inf]),
              joint_msg(nxt, ['valve'], []), joint_msg(nxt, [], []),
              joint_msg(nxt, ['rod'], [0.5]), joint_msg(nxt, ['piston', 'valve'], [0.1]),
              joint_msg(past, ['valve'], [0.3]), joint_msg(past - 100 * T, ['valve'], [0.2])],
        'y': [joint_msg(nxt, ['piston'], [-math.inf]), joint_msg(nxt, ['piston'], []),
              joint_msg(nxt, ['valve'], [0.1]), joint_msg(nxt, [], [0.1]),
              joint_msg(past, ['piston'], [BIG]), joint_msg(past - 100 * T, ['piston'], [0.2])],
    }
    n0 = node.n_received
    for msg in garbage['u']:
        rig.pub_u.publish(msg)
    for msg in garbage['y']:
        rig.pub_y.publish(msg)
    n = len(garbage['u']) + len(garbage['y'])
    assert ros.spin_until(lambda: node.n_received >= n0 + n)
    ros.spin_for(0.1)
    assert snapshot(est.state_dict()) == before, 'garbage changed the estimate'
    assert node.n_malformed == 7
    pairer = node.pairer
    assert pairer.n_out_of_order + pairer.n_late + pairer.n_duplicate >= 4
    # the next sample (u NaN and y -inf were paired at `nxt`): dropped as non-finite
    rig.pub_u.publish(joint(nxt + T, 'valve', u[201]))
    rig.pub_y.publish(joint(nxt + T, 'piston', y[201]))
    rig.sent = node.n_received + 2
    rig.feed(messages(u[202:], y[202:], first=202))
    ros.spin_for(0.1)
    assert node.n_nonfinite >= 1
    assert np.all(np.isfinite(est.theta)) and np.isfinite(est.trace)
    # the same as the offline estimator on the valid samples, history restarted at the hole
    keep = np.r_[0:200, 201:300]
    assert_array_equal(est.theta, oracle('awrls', u[keep], y[keep], restarts=[200]).theta)


@pytest.mark.filterwarnings('ignore::RuntimeWarning')  # the overflow the estimator guards
def test_identifier_rejects_a_huge_finite_sample_without_blowing_up(ros):
    rig = IdentifierRig(ros)
    u, y = arx_record(300, seed=12)
    rig.feed(messages(u[:200], y[:200]))
    rig.settle(197)
    est = rig.node.estimator
    rig.feed([('u', T0 + 200 * T, BIG), ('y', T0 + 200 * T, y[200])])
    rig.feed(messages(u[201:], y[201:], first=201))
    ros.spin_for(0.1)
    assert est.n_rejected >= 1, 'the estimator took a 1e300 sample'
    assert np.all(np.isfinite(est.theta)) and np.isfinite(est.trace), (
        f'theta {est.theta}, trace(P) {est.trace}')


def _miac_garbage(probe):
    """Publish garbage on each of the MIAC's four inputs; return how many went out."""
    k = probe.k * 1_000_000
    joints = [joint_msg(k, ['piston'], [math.nan]), joint_msg(k, ['piston'], [-math.inf]),
              joint_msg(k, ['piston'], []), joint_msg(k, [], []),
              joint_msg(k, ['rod'], [0.1]), joint_msg(k, ['valve', 'piston'], [0.1])]
    for msg in joints:
        probe.pub_joint.publish(msg)
    label = [MultiArrayDimension(label='a1,a2,a3,b1,b2,b3', size=6, stride=6)]
    good = cylinder_theta()
    thetas = [Float64MultiArray(data=[]), Float64MultiArray(data=good[:5]),
              Float64MultiArray(data=good + [0.0]),
              Float64MultiArray(data=[math.nan] + good[1:]),
              Float64MultiArray(data=good[:5] + [math.inf])]
    for msg in thetas:
        msg.layout.dim = label
        probe.pub_theta.publish(msg)
    wrong = Float64MultiArray(data=good)
    wrong.layout.dim = [MultiArrayDimension(label='b1,b2,b3,a1,a2,a3', size=6, stride=6)]
    probe.pub_theta.publish(wrong)
    pub_error = probe.node.create_publisher(Float64, '/servo/ident/error', common.MONITOR_QOS)
    return joints, thetas + [wrong], pub_error


def test_miac_drops_and_counts_garbage_on_every_input_state_untouched(ros):
    probe = MiacProbe(ros)
    for i in range(20):
        probe.cycle(0.1 - 0.001 * i, theta=cylinder_theta() if i == 5 else None)
    node = probe.node
    ros.spin_for(0.05)
    before = snapshot(node._pid, node._supervisor, node._theta, node.design)
    cycles, n_commands = node.n_cycles, len(probe.commands)
    joints, thetas, pub_error = _miac_garbage(probe)
    assert ros.wait_for_subscribers(pub_error)
    for e in (math.nan, math.inf, -math.inf):
        pub_error.publish(Float64(data=e))
    garbage_status = DiagnosticArray(status=[DiagnosticStatus(
        name='some other node', values=[KeyValue(key='trace_P', value='nan')])])
    probe.pub_diag.publish(garbage_status)
    assert ros.spin_until(lambda: node.n_joint_malformed + node.n_joint_nonfinite >= 6
                          and node.n_theta_malformed + node.n_theta_nonfinite >= 6
                          and node.n_error_nonfinite >= 3)
    ros.spin_for(0.1)
    assert (node.n_joint_nonfinite, node.n_joint_malformed) == (2, 4)
    assert (node.n_theta_nonfinite, node.n_theta_malformed) == (2, 4)
    assert node.n_error_nonfinite == 3
    assert node.n_cycles == cycles and len(probe.commands) == n_commands
    assert snapshot(node._pid, node._supervisor, node._theta, node.design) == before
    # still controlling, with finite commands within the limits
    for i in range(5):
        u = probe.cycle(0.09)
        assert math.isfinite(u) and -1.0 <= u <= 1.0


def test_miac_survives_huge_positions_and_thetas(ros):
    probe = MiacProbe(ros)
    for i in range(10):
        probe.cycle(0.1, theta=cylinder_theta() if i == 3 else None)
    node = probe.node
    gains = node.design.gains
    probe.theta([BIG] * 6)
    probe.theta([-BIG, BIG, -BIG, 1e-300, -1e-300, BIG])
    for y in (BIG, -BIG, 0.1, 0.1):
        u = probe.cycle(y)
        assert math.isfinite(u) and -1.0 <= u <= 1.0
    assert node.design.gains == gains, 'a wild theta changed the gains'
    assert np.all(np.isfinite(node.design.gains))
