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
Speed of the simulated stand: physics alone, the sampled interface, and the plant node.

Run: ``.venv/bin/python bench/bench_plant.py [--seconds S] [--no-node]``.

1. Physics alone at the default 1 ms sample with 10 RK4 substeps (40 right-hand-side
   evaluations per sample), in simulated seconds per wall second (the issue's target:
   at least 10): the numba kernel over a whole command record, the numba sample step
   called from Python once per sample, the full ``TestStand.step`` (D/A, transducers,
   noise), and the same source run as plain Python. Median of three runs, CPU time of this
   process (``time.process_time``), which other load on a shared machine disturbs less.
2. Start-up cost of the compiled kernels: a fresh interpreter compiling them into an empty
   cache, then loading them from that cache.
3. The node, in-process with one single-threaded executor and a probe that answers every
   joint state with a command: the rate ``realtime`` mode keeps up at sample times of
   1, 0.5 and 0.25 ms (samples delivered per wall second, late commands, samples skipped
   to resynchronise), and the rate ``lockstep`` reaches, with and without the pressure
   topics. Wall time here.
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from servo_ident.plant import (initial_state, PlantParams, rk4_run_fast, rk4_sample,
                               rk4_sample_fast, TestStand)


def _median_rate(func, simulated: float, repeats: int = 3) -> float:
    """Return the median simulated seconds per CPU second of ``func()`` over repeats."""
    rates = []
    for _ in range(repeats):
        start = time.process_time()
        func()
        rates.append(simulated / max(time.process_time() - start, 1e-9))
    return statistics.median(rates)


def physics_table(seconds: float) -> list:
    """Return rows (implementation, simulated s per wall s, us per sample) of the physics."""
    p = PlantParams()
    packed = p.packed()
    n = int(seconds / p.sample_time)
    commands = np.random.default_rng(1).uniform(-1.0, 1.0, n)
    out = np.empty((n + 1, p.n_states))
    rk4_run_fast(initial_state(p), commands[:10], packed, p.substep, p.substeps, out[:11])
    rows = []

    def whole_run():
        rk4_run_fast(initial_state(p), commands, packed, p.substep, p.substeps, out)

    def per_sample(step, count):
        def run():
            x = initial_state(p)
            for u in commands[:count]:
                step(x, float(u), packed, p.substep, p.substeps)
        return run

    def stand_run(fast, count):
        def run():
            stand = TestStand(p, fast=fast)
            for u in commands[:count]:
                stand.step(float(u))
        return run

    n_step = min(n, 20000)
    n_plain = min(n, 300)
    cases = [
        ('numba kernel, whole record (rk4_run_fast)', whole_run, n),
        ('numba sample step from Python (rk4_sample_fast)',
         per_sample(rk4_sample_fast, n_step), n_step),
        ('TestStand.step (numba + D/A + sensors + noise)', stand_run(True, n_step), n_step),
        ('plain Python sample step (rk4_sample)', per_sample(rk4_sample, n_plain), n_plain),
        ('TestStand.step, plain Python', stand_run(False, n_plain), n_plain),
    ]
    for name, func, count in cases:
        rate = _median_rate(func, count * p.sample_time)
        rows.append((name, rate, p.sample_time / rate * 1e6))
    return rows


_STARTUP = (
    'import time; t = time.perf_counter(); '
    'from servo_ident.plant import TestStand; i = time.perf_counter() - t; '
    't = time.perf_counter(); TestStand().step(0.0); print(i, time.perf_counter() - t)')


def startup_table() -> list:
    """Return rows (case, import s, first step s) of a cold compile and a cache load."""
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for case in ('compile into an empty cache', 'load from the cache'):
            res = subprocess.run([sys.executable, '-c', _STARTUP], env=env, check=True,
                                 capture_output=True, text=True)
            imp, first = map(float, res.stdout.split())
            rows.append((case, imp, first))
    return rows


def _node_rate(mode: str, seconds: float, **overrides) -> dict:
    """Run the plant node with an answering probe; return the rates and counters."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from servo_ident.nodes import common
    from servo_ident.nodes.plant import Plant

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'OFF'
    ctx = Context()
    rclpy.init(context=ctx, domain_id=(os.getpid() % 100) + 100)
    executor = SingleThreadedExecutor(context=ctx)
    params = [Parameter('mode', value=mode)] + [Parameter(k, value=v)
                                                for k, v in overrides.items()]
    plant = Plant(context=ctx, parameter_overrides=params)
    probe = Node('bench_probe', context=ctx)
    pub = probe.create_publisher(Float64, '/servo/command', common.SAMPLE_QOS)
    command = Float64(data=0.05)
    received = [0]

    def answer(msg):
        received[0] += 1
        pub.publish(command)

    probe.create_subscription(JointState, '/servo/joint_states', answer, common.SAMPLE_QOS)
    executor.add_node(plant)
    executor.add_node(probe)
    try:
        end = time.monotonic() + 5.0
        while received[0] < 20 and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        k0, r0, late0 = plant.stand.k, received[0], plant.n_late
        start = time.monotonic()
        while time.monotonic() - start < seconds:
            executor.spin_once(timeout_sec=0.01)
        wall = time.monotonic() - start
        return {'samples_per_s': (plant.stand.k - k0) / wall,
                'received_per_s': (received[0] - r0) / wall,
                'late': (plant.n_late - late0) / max(plant.stand.k - k0, 1),
                'resynced': plant.n_resync, 'timeouts': plant.n_timeouts}
    finally:
        executor.shutdown()
        plant.destroy_node()
        probe.destroy_node()
        ctx.try_shutdown()


def node_table(seconds: float) -> list:
    """Return rows (case, target rate, achieved samples/s, notes) of the node."""
    rows = []
    for ts in (1e-3, 5e-4, 2.5e-4):
        r = _node_rate('realtime', seconds, sample_time=ts)
        rows.append((f'realtime, T_s = {ts * 1e3:g} ms', 1.0 / ts, r['samples_per_s'],
                     f'late {r["late"] * 100:.0f} %, resynced {r["resynced"]} samples'))
    for pressures in (True, False):
        r = _node_rate('lockstep', seconds, publish_pressures=pressures)
        rows.append((f'lockstep, pressures {"on" if pressures else "off"}', float('nan'),
                     r['samples_per_s'], f'{r["samples_per_s"] * 1e-3:.2f}x real time, '
                     f'timeouts {r["timeouts"]}'))
    return rows


def main() -> None:
    """Print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--seconds', type=float, default=20.0,
                        help='simulated seconds of the physics runs (default 20)')
    parser.add_argument('--node-seconds', type=float, default=3.0,
                        help='wall seconds per node run (default 3)')
    parser.add_argument('--no-node', action='store_true', help='skip the node runs')
    args = parser.parse_args()

    print('Physics alone, T_s = 1 ms, 10 RK4 substeps (median of 3, CPU time)')
    print(f'{"implementation":52s} {"sim s / s":>10s} {"us/sample":>10s}')
    for name, rate, us in physics_table(args.seconds):
        print(f'{name:52s} {rate:10.1f} {us:10.1f}')

    print('\nStart-up of the compiled kernels (fresh interpreter)')
    print(f'{"case":32s} {"import s":>9s} {"first step s":>13s}')
    for case, imp, first in startup_table():
        print(f'{case:32s} {imp:9.2f} {first:13.2f}')

    if not args.no_node:
        print(f'\nPlant node in-process, answering probe, {args.node_seconds:g} s wall each')
        print(f'{"case":32s} {"target/s":>9s} {"samples/s":>10s}  notes')
        for case, target, rate, notes in node_table(args.node_seconds):
            target_text = f'{target:9.0f}' if np.isfinite(target) else f'{"max":>9s}'
            print(f'{case:32s} {target_text} {rate:10.0f}  {notes}')


if __name__ == '__main__':
    main()
