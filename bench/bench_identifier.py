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
Throughput and per-update latency of the identifier node (``docs/design.md``).

Run: ``.venv/bin/python bench/bench_identifier.py [--samples N] [--method awrls] [--order 3]
[--orders 1,2,3,4] [--no-process]``.

Modes (u/y pairs of an ARX(3) system with white input, stamped 1 ms apart):

- ``callback``: the node's two subscription callbacks called directly with prebuilt
  messages (extraction, pairing, estimator update, health, the three publishes to a matched
  subscriber); latency = both callbacks of one pair. The node's own cost.
- ``estimator``: ``est.update`` alone, for reference.
- ``1 proc lockstep``: one process, one executor; a probe publishes u_k and y_k and waits
  for theta_k before sending the next pair (the lockstep flow); latency = publish of u_k to
  receipt of theta_k. Includes the executor's scheduling of every callback.
- ``1 proc burst``: same process, the probe publishes 20 pairs, then spins until the node
  has taken them: the rate the node sustains when samples queue up.
- ``2 proc lockstep`` / ``2 proc burst``: the node runs as ``python -m
  servo_ident.nodes.identifier --executor ...`` in its own process (the deployment); the
  bench process (EventsExecutor) publishes and waits for theta: the real round trip.

Each mode runs with rclpy's SingleThreadedExecutor (``single``) and its EventsExecutor
(``events``, the node's default). The machine's load shows in the tails: run it idle.
"""

import argparse
import os
import subprocess
import sys
import time

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from scipy.signal import lfilter
from sensor_msgs.msg import JointState

from servo_ident.demo.runners import stop_processes
from servo_ident.estimation import ArxStructure, make_estimator
from servo_ident.nodes import common
from servo_ident.nodes.identifier import Identifier
from std_msgs.msg import Float64MultiArray

T = 1_000_000
T0 = 1_000_000_000_000
THETA = np.array([-2.55, 2.2, -0.64, 0.02, 0.015, 0.01])
DEEP = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)


def record(n: int, seed: int = 0):
    """Return u, y of the benchmark's ARX(3) system."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    a = np.concatenate(([1.0], THETA[:3]))
    b = np.concatenate(([0.0], THETA[3:]))
    return u, lfilter(b, a, u) + lfilter([1.0], a, 0.001 * rng.standard_normal(n))


def joint(stamp: int, name: str, value: float) -> JointState:
    """Return a one-joint JointState sample."""
    msg = JointState()
    msg.header.stamp = common.ns_to_stamp(stamp)
    msg.name = [name]
    msg.position = [float(value)]
    return msg


def stats(latencies_ns, pairs: int, seconds: float) -> dict:
    """Return throughput and latency percentiles (us)."""
    lat = np.asarray(latencies_ns, dtype=float) / 1e3
    p50, p90, p99 = np.percentile(lat, [50, 90, 99])
    return {'rate': pairs / seconds, 'p50': p50, 'p90': p90, 'p99': p99, 'max': lat.max()}


class InProcess:
    """A context with the node under test, a probe and one executor."""

    def __init__(self, overrides: dict, executor: str = 'single', theta_qos=DEEP) -> None:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'OFF'
        self.context = Context()
        rclpy.init(context=self.context, domain_id=os.getpid() % 100 + 100)
        self.node = Identifier(context=self.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()])
        self.probe = Node('bench_probe', context=self.context)
        if executor == 'events':
            self.executor = EventsExecutor(context=self.context)
        else:
            self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        self.pub_u = self.probe.create_publisher(JointState, '/servo/applied_command',
                                                 common.SAMPLE_QOS)
        self.pub_y = self.probe.create_publisher(JointState, '/servo/joint_states',
                                                 common.SAMPLE_QOS)
        self.n_theta = 0
        self.probe.create_subscription(Float64MultiArray, '/servo/ident/theta', self._theta,
                                       theta_qos)
        self.spin_until(lambda: self.pub_u.get_subscription_count() >= 1
                        and self.pub_y.get_subscription_count() >= 1
                        and self.node._pub_theta.get_subscription_count() >= 1)

    def _theta(self, msg) -> None:
        self.n_theta += 1

    def spin_until(self, predicate, timeout: float = 10.0) -> None:
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                raise RuntimeError('timed out')
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.close()
        self.node.destroy_node()
        self.probe.destroy_node()
        self.context.try_shutdown()


def bench_callback(n: int, overrides: dict) -> dict:
    """Time the node's callback path with prebuilt messages (no executor)."""
    u, y = record(n)
    msgs = [(joint(T0 + k * T, 'valve', u[k]), joint(T0 + k * T, 'piston', y[k]))
            for k in range(n)]
    # a subscriber like the MIAC's (depth 10), never spun here: its queue stays short
    rig = InProcess(overrides, theta_qos=common.MONITOR_QOS)
    try:
        on_u, on_y = rig.node._on_u, rig.node._on_y
        lat = np.empty(n, dtype=np.int64)
        clock = time.perf_counter_ns
        start = clock()
        for k, (mu, my) in enumerate(msgs):
            t0 = clock()
            on_u(mu)
            on_y(my)
            lat[k] = clock() - t0
        total = (clock() - start) / 1e9
        assert rig.node.estimator.n_updates == n - 3
    finally:
        rig.close()
    return stats(lat[3:], n, total)


def bench_estimator(n: int, method: str, order: int) -> dict:
    """Time est.update alone."""
    u, y = record(n)
    est = make_estimator(method, ArxStructure(order, order, 0))
    lat = np.empty(n, dtype=np.int64)
    clock = time.perf_counter_ns
    start = clock()
    for k, (ui, yi) in enumerate(zip(u.tolist(), y.tolist())):
        t0 = clock()
        est.update(ui, yi)
        lat[k] = clock() - t0
    return stats(lat[3:], n, (clock() - start) / 1e9)


def bench_dds_lockstep(n: int, overrides: dict, executor: str) -> dict:
    """Publish u_k, y_k and wait for theta_k before the next pair, in one process."""
    u, y = record(n)
    rig = InProcess(overrides, executor)
    try:
        node = rig.node
        lat = []
        clock = time.perf_counter_ns
        start = clock()
        for k in range(n):
            t0 = clock()
            rig.pub_u.publish(joint(T0 + k * T, 'valve', u[k]))
            rig.pub_y.publish(joint(T0 + k * T, 'piston', y[k]))
            if k < 3:
                rig.spin_until(lambda: node.pairer.n_pairs > k)
            else:
                rig.spin_until(lambda: rig.n_theta >= k - 2)
                lat.append(clock() - t0)
        total = (clock() - start) / 1e9
    finally:
        rig.close()
    return stats(lat, n, total)


def bench_dds_burst(n: int, overrides: dict, executor: str, chunk: int = 20) -> dict:
    """Publish chunks of pairs and spin until the node has taken them, in one process."""
    u, y = record(n)
    rig = InProcess(overrides, executor)
    try:
        node = rig.node
        lat = []
        clock = time.perf_counter_ns
        start = clock()
        for i in range(0, n, chunk):
            t0 = clock()
            for k in range(i, min(i + chunk, n)):
                rig.pub_u.publish(joint(T0 + k * T, 'valve', u[k]))
                rig.pub_y.publish(joint(T0 + k * T, 'piston', y[k]))
            done = min(i + chunk, n)
            rig.spin_until(lambda: node.pairer.n_pairs >= done)
            lat.append((clock() - t0) / (done - i))
        total = (clock() - start) / 1e9
        assert node.estimator.n_updates == n - 3
    finally:
        rig.close()
    return stats(lat, n, total)


def bench_two_processes(n: int, overrides: dict, executor: str, chunk: int = 1) -> dict:
    """
    Round trip to the node running in its own process (``--executor executor``).

    ``chunk = 1`` is lockstep (wait for theta_k before sending pair k + 1); a larger chunk
    sends that many pairs before waiting (latency = wall time per pair of a chunk).
    """
    u, y = record(n)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(os.getpid() % 50 + 150))
    args = [sys.executable, '-m', 'servo_ident.nodes.identifier', '--executor', executor,
            '--ros-args']
    for k, v in overrides.items():
        args += ['-p', f'{k}:={v}']
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                      ROS_DOMAIN_ID=env['ROS_DOMAIN_ID'])
    context = Context()
    rclpy.init(context=context, domain_id=int(env['ROS_DOMAIN_ID']))
    probe = Node('bench_probe', context=context)
    executor = EventsExecutor(context=context)  # the bench side costs as little as it can
    executor.add_node(probe)
    got = [0]
    probe.create_subscription(Float64MultiArray, '/servo/ident/theta',
                              lambda m: got.__setitem__(0, got[0] + 1), DEEP)
    pub_u = probe.create_publisher(JointState, '/servo/applied_command', common.SAMPLE_QOS)
    pub_y = probe.create_publisher(JointState, '/servo/joint_states', common.SAMPLE_QOS)

    def spin_until(predicate, timeout=20.0):
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                raise RuntimeError('timed out waiting for the identifier process')
            executor.spin_once(timeout_sec=0.01)

    try:
        spin_until(lambda: pub_u.get_subscription_count() >= 1
                   and pub_y.get_subscription_count() >= 1
                   and probe.count_publishers('/servo/ident/theta') >= 1)
        # warm-up: the first pairs fill the history (no theta), then discovery of the
        # theta topic completes; start timing once theta flows
        for k in range(50):
            pub_u.publish(joint(T0 + k * T, 'valve', u[k]))
            pub_y.publish(joint(T0 + k * T, 'piston', y[k]))
        spin_until(lambda: got[0] >= 47)
        lat = []
        clock = time.perf_counter_ns
        start = clock()
        for i in range(50, n, chunk):
            t0 = clock()
            last = min(i + chunk, n)
            for k in range(i, last):
                pub_u.publish(joint(T0 + k * T, 'valve', u[k]))
                pub_y.publish(joint(T0 + k * T, 'piston', y[k]))
            spin_until(lambda: got[0] >= last - 3)
            lat.append((clock() - t0) / (last - i))
        total = (clock() - start) / 1e9
    finally:
        executor.shutdown()
        probe.destroy_node()
        context.try_shutdown()
        stop_processes([proc], timeout=10.0)
    return stats(lat, n - 50, total)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--samples', type=int, default=5000)
    parser.add_argument('--method', default='awrls')
    parser.add_argument('--order', type=int, default=3)
    parser.add_argument('--orders', default='', help='order bank, e.g. 1,2,3,4 (default off)')
    parser.add_argument('--no-process', action='store_true',
                        help='skip the two-process modes')
    parser.add_argument('--only-process', action='store_true',
                        help='run the two-process modes only')
    a = parser.parse_args(argv)
    overrides = {'method': a.method, 'order': a.order}
    if a.orders:
        overrides['orders'] = [int(v) for v in a.orders.split(',')]
    rows = []
    for executor in () if a.only_process else ('single', 'events'):
        rows.append((f'1 proc lockstep {executor}',
                     bench_dds_lockstep(a.samples, overrides, executor)))
        rows.append((f'1 proc burst {executor}',
                     bench_dds_burst(a.samples, overrides, executor)))
    if not a.only_process:
        rows[:0] = [('callback', bench_callback(a.samples, overrides)),
                    ('estimator', bench_estimator(a.samples, a.method, a.order))]
    if not a.no_process:
        proc_overrides = dict(overrides)
        if 'orders' in proc_overrides:
            proc_overrides['orders'] = '[' + a.orders + ']'
        for executor in ('single', 'events'):
            rows.append((f'2 proc lockstep {executor}',
                         bench_two_processes(a.samples, proc_overrides, executor)))
            rows.append((f'2 proc burst {executor}',
                         bench_two_processes(a.samples, proc_overrides, executor, 20)))
    bank = f', order bank {a.orders}' if a.orders else ''
    print(f'identifier node, {a.method} ARX({a.order}){bank}, {a.samples} u/y pairs')
    print(f'{"mode":<24} {"pairs/s":>10} {"p50 us":>9} {"p90 us":>9} {"p99 us":>9} '
          f'{"max us":>9}')
    for name, r in rows:
        print(f'{name:<24} {r["rate"]:>10.0f} {r["p50"]:>9.1f} {r["p90"]:>9.1f} '
              f'{r["p99"]:>9.1f} {r["max"]:>9.1f}')
    print('burst latency = wall time per pair of a 20-pair burst; single/events = rclpy '
          'SingleThreadedExecutor / EventsExecutor')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
