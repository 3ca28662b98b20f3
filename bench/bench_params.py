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
Parameter-service round trips of every node while the loop runs, in the README's layouts.

Run: ``.venv/bin/python bench/bench_params.py [processes|composed] [--calls 30]``.

``processes`` starts plant, identifier and MIAC with ``config/<node>.yaml`` (62.5 Hz),
``composed`` the compiled 1 kHz layout with ``config/realtime.yaml``, on a fresh domain with
LOCALHOST discovery; once every parameter service is discovered and the loop has run 5 s,
it times ``get_parameters`` (what ``ros2 param get`` sends) on each node, one call every
0.1 s, and prints the median and the maximum. Then it stops the nodes with SIGINT.
"""

import argparse
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
NODES = ('plant', 'identifier', 'miac')


def start(layout: str, env: dict) -> list:
    """Start ``layout``'s processes as the README starts them."""
    py = [sys.executable, '-m']
    if layout == 'composed':
        return [subprocess.Popen(py + ['servo_ident.nodes.compose', *NODES, '--ros-args',
                                       '--params-file', str(ROOT / 'config/realtime.yaml')],
                                 env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    return [subprocess.Popen(py + [f'servo_ident.nodes.{n}', '--ros-args', '--params-file',
                                   str(ROOT / f'config/{n}.yaml')],
                             env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            for n in NODES]


def main() -> int:
    """Time the round trips; print one line per node."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('layout', nargs='?', default='processes',
                        choices=('processes', 'composed'))
    parser.add_argument('--calls', type=int, default=30)
    opts = parser.parse_args()
    domain = str(120 + os.getpid() % 60)
    os.environ.update(ROS_DOMAIN_ID=domain, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    import rclpy
    from rclpy.parameter_client import AsyncParameterClient
    procs = start(opts.layout, dict(os.environ))
    rclpy.init()
    node = rclpy.create_node('param_probe')
    try:
        clients = {n: AsyncParameterClient(node, n) for n in NODES}
        for name, client in clients.items():
            if not client.wait_for_services(timeout_sec=30.0):
                print(f'{name}: parameter services not found', file=sys.stderr)
                return 1
        time.sleep(5.0)
        for name, client in clients.items():
            times = []
            for _ in range(opts.calls):
                start_s = time.perf_counter()
                future = client.get_parameters(['use_sim_time'])
                rclpy.spin_until_future_complete(node, future, timeout_sec=5.0)
                times.append((time.perf_counter() - start_s) * 1e3 if future.done()
                             else float('inf'))
                time.sleep(0.1)
            print(f'{opts.layout} {name}: get_parameters round trip p50 '
                  f'{np.median(times):.1f} ms, max {max(times):.1f} ms over {len(times)}')
    finally:
        for proc in procs:
            proc.send_signal(signal.SIGINT)
        for proc in procs:
            proc.wait(timeout=10.0)
        node.destroy_node()
        rclpy.shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
