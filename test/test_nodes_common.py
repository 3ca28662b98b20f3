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

"""Tests of the shared node helpers and of the in-process harness itself."""

from rclpy.node import Node
from rclpy.parameter import Parameter
from servo_ident.nodes import common
from std_msgs.msg import Float64

SPECS = (
    common.ParamSpec('gain', 1.0, 'A gain.', low=0.0, high=10.0),
    common.ParamSpec('mode', 'a', 'A mode.', choices=('a', 'b')),
    common.ParamSpec('lam', 1.0, 'Forgetting.', low=0.0, high=1.0,
                     check=lambda v: None if v > 0.0 else 'must be in (0, 1]'),
)


class _Demo(Node):

    def __init__(self, **kwargs):
        super().__init__('demo', **kwargs)
        self.add_on_set_parameters_callback(common.on_set_validator(SPECS))
        common.declare(self, SPECS)


def test_param_specs_refuse_with_reason(ros):
    node = ros.add(_Demo)
    assert common.values(node, SPECS) == {'gain': 1.0, 'mode': 'a', 'lam': 1.0}
    res = node.set_parameters([Parameter('mode', value='c')])[0]
    assert not res.successful and 'mode must be one of a, b' in res.reason
    res = node.set_parameters([Parameter('lam', value=0.0)])[0]
    assert not res.successful and res.reason == 'lam: must be in (0, 1]'
    res = node.set_parameters([Parameter('gain', value=11.0)])[0]
    assert not res.successful and 'out of range' in res.reason
    res = node.set_parameters([Parameter('gain', value=float('nan'))])[0]
    assert not res.successful
    assert node.get_parameter('gain').value == 1.0
    assert node.set_parameters([Parameter('gain', value=2.5)])[0].successful
    assert node.describe_parameter('gain').floating_point_range[0].to_value == 10.0


def test_harness_delivers_messages(ros):
    probe = ros.probe()
    got = []
    pub = probe.create_publisher(Float64, 'x', common.SAMPLE_QOS)
    probe.create_subscription(Float64, 'x', lambda m: got.append(m.data), common.SAMPLE_QOS)
    assert ros.wait_for_subscribers(pub)
    for i in range(5):
        pub.publish(Float64(data=float(i)))
    assert ros.spin_until(lambda: len(got) == 5, timeout=5.0)
    assert got == [0.0, 1.0, 2.0, 3.0, 4.0]


def test_stamp_round_trip():
    for ns in (0, 1, 999_999_999, 1_000_000_000, 1_234_567_890_123):
        assert common.stamp_to_ns(common.ns_to_stamp(ns)) == ns
