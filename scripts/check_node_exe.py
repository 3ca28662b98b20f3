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
Start an installed node executable with its params file and check it comes up and stops.

Usage: ``check_node_exe.py EXE PARAMS_YAML``. The node runs in its own process on a private
domain (LOCALHOST discovery); a probe waits for its first /diagnostics message (every node
publishes one at least once a wall second once it is constructed and spinning), then the
node gets SIGINT and must exit cleanly (status 0) — what ``ros2 run`` and Ctrl-C do.
"""

import os
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor


def main(exe: str, params: str) -> int:
    """Run the check; return the process exit status to report."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(150 + os.getpid() % 60),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    os.environ.update(env)
    name = os.path.basename(exe)
    proc = subprocess.Popen([exe, '--ros-args', '--params-file', params], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(env['ROS_DOMAIN_ID']))
    probe = rclpy.create_node('layout_probe', context=ctx)
    heard = []
    probe.create_subscription(DiagnosticArray, '/diagnostics', heard.append, 10)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(probe)
    try:
        end = time.monotonic() + 60.0  # the first start may compile the plant's kernel
        while time.monotonic() < end and proc.poll() is None and not heard:
            executor.spin_once(timeout_sec=0.1)
        if not heard:
            proc.kill()
            out = proc.communicate()[0]
            print(f'ros2 layout: {name} never published /diagnostics:\n{out}', file=sys.stderr)
            return 1
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        try:
            out = proc.communicate(timeout=15.0)[0]
        except subprocess.TimeoutExpired:
            proc.kill()
            print(f'ros2 layout: {name} did not stop on SIGINT', file=sys.stderr)
            return 1
        if proc.returncode != 0 or 'Traceback' in out:
            print(f'ros2 layout: {name} exited {proc.returncode}:\n{out}', file=sys.stderr)
            return 1
        print(f'ros2 layout: {exe} --ros-args --params-file {os.path.basename(params)} ok')
        return 0
    finally:
        executor.shutdown()
        probe.destroy_node()
        ctx.try_shutdown()


if __name__ == '__main__':
    sys.exit(main(*sys.argv[1:3]))
