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
Per-cycle cost of the MIAC's control path and the closed-loop lockstep rate (docs/tuning.md).

Run: ``.venv/bin/python bench/bench_miac.py [--seconds 3] [--processes] [--cycles 20000]
[--json FILE] [--no-lockstep]``.

1. ``control path``: the thetas and positions of a short closed-loop run are replayed through
   a fresh ``miac`` node's callbacks, called directly (no executor): the node's own per-cycle
   measurement of retune + guard + PID (the ``cost_us`` of ``/servo/miac/state``), the
   supervisor step alone, the PID step alone, and the whole joint-state callback including
   the four publishes. Percentiles in microseconds against the 1000 us sample period.
2. ``supervisor step``: the per-cycle redesign alone (health, model checks, the rule, the
   closed-loop guard, the rate limit and its re-guard), ``Supervisor.step`` of a fresh
   supervisor with the node's configuration over ``--cycles`` cycles of the recorded run's
   thetas (held between identifier updates, replayed from the start when they run out),
   compiled (the default) and, on fewer cycles, the reference path; beside every step one
   ``numpy.linalg.eigvals`` of a 5x5 matrix is timed in the same loop, and the ratios
   ``p99(step) / p99(eigvals)`` and ``p99(step) / p50(eigvals)`` are printed (and written
   with ``--json``). The goal: the step's p99 within one such eigvals call.
3. ``lockstep``: plant + identifier + MIAC closed in lockstep for ``--seconds`` of simulated
   time: in one process with the EventsExecutor and with the SingleThreadedExecutor, and
   (``--processes``) as three processes over DDS. Control cycles per wall second.
"""

import argparse
import json
import math
import os
import re
import time

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from servo_ident import demo
from servo_ident.control.supervision import Health, Supervisor
from servo_ident.loop.estimate import ModelEstimate, to_fields
from servo_ident.nodes import common
from servo_ident.nodes.miac import Miac

PARAMS = demo.DEFAULT_PARAMS


def percentiles(values_us) -> dict:
    """Return p50, p90, p99 and max of a cost sample [us]."""
    v = np.asarray(values_us, dtype=float)
    p50, p90, p99 = np.percentile(v, [50, 90, 99])
    return {'p50': p50, 'p90': p90, 'p99': p99, 'max': float(v.max()), 'n': v.size}


def row(name: str, s: dict) -> str:
    """Return one table row."""
    return (f'{name:34s}{s["p50"]:9.1f}{s["p90"]:9.1f}{s["p99"]:9.1f}{s["max"]:10.1f}'
            f'{s["n"]:8d}')


def bench_control_path(seconds: float):
    """
    Replay a recorded closed-loop run through the node's callbacks; print the table.

    Return the recorded trace and the node's supervisor (for :func:`bench_supervisor`).
    """
    trace = demo.run_in_process('record', PARAMS, seconds, math.inf, {}, {})
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'OFF'
    context = Context()
    rclpy.init(context=context, domain_id=os.getpid() % 100 + 100)
    node = Miac(context=context, cli_args=['--ros-args', '--params-file', str(PARAMS)],
                parameter_overrides=[Parameter('publish_state', value=True)])
    try:
        times = trace.column('time')
        positions = trace.column('position')
        theta_at = {}
        for k, theta in zip(trace.theta_k, trace.theta):
            theta_at.setdefault(int(k), theta)
        joint = JointState(name=['piston'], position=[0.0], velocity=[0.0], effort=[0.0])
        callback_ns = []
        for k, (t, y) in enumerate(zip(times, positions)):
            if k in theta_at:
                node._on_model(_model_message(int(round(t * 1e9)), theta_at[k]))
            joint.header.stamp = common.ns_to_stamp(int(round(t * 1e9)))
            joint.position[0] = float(y)
            start = time.perf_counter_ns()
            node._on_joint(joint)
            callback_ns.append(time.perf_counter_ns() - start)
        core = node.core
        cost = core._costs[:min(core.n_cycles, core._costs.size)]
        # the pieces alone, on the last model
        sup, pid = node.supervisor, core.pid
        health = Health(excitation=1.0, trace_p=1.0)
        sup_ns, pid_ns = [], []
        theta = core.newest_estimate.theta
        for _ in range(2000):
            start = time.perf_counter_ns()
            sup.step(theta, health)
            sup_ns.append(time.perf_counter_ns() - start)
            start = time.perf_counter_ns()
            pid.step(0.1, 0.1)
            pid_ns.append(time.perf_counter_ns() - start)
    finally:
        node.destroy_node()
        context.try_shutdown()
    print(f'\nControl path of the miac node ({len(times)} recorded cycles, {seconds:g} s of '
          f'the demo loop replayed), microseconds; the sample period is 1000 us')
    print(f'{"":34s}{"p50":>9s}{"p90":>9s}{"p99":>9s}{"max":>10s}{"n":>8s}')
    window = int(node.core._costs.size)
    print(row(f'retune + guard + PID (last {window})', percentiles(cost)))
    print(row('supervisor step (rule + guard)', percentiles(np.array(sup_ns) / 1e3)))
    print(row('PID step (velocity form)', percentiles(np.array(pid_ns) / 1e3)))
    print(row('joint-state callback incl. publish', percentiles(np.array(callback_ns) / 1e3)))
    print(row('in the closed loop (recorded)', percentiles(trace.column('cost_us'))))
    return trace, sup


def theta_per_cycle(trace) -> list:
    """Return the identifier's newest theta at every control cycle of ``trace``."""
    n = len(trace.column('time'))
    ks = np.asarray(trace.theta_k, dtype=int)
    thetas = np.asarray(trace.theta, dtype=float)
    first = int(max(ks[0], 0)) if ks.size else n
    out = []
    j = 0
    for k in range(first, n):
        while j + 1 < ks.size and ks[j + 1] <= k:
            j += 1
        out.append(thetas[j])
    return out


def time_steps(sup: Supervisor, thetas, cycles: int, probe: np.ndarray):
    """Return the step and eigvals times [us] and the decision mix over ``cycles``."""
    health = Health(excitation=1.0, trace_p=1.0)
    step_ns = np.empty(cycles)
    eig_ns = np.empty(cycles)
    mix = {}
    clock = time.perf_counter_ns
    eigvals = np.linalg.eigvals
    for i in range(cycles):
        theta = thetas[i % len(thetas)]
        start = clock()
        d = sup.step(theta, health)
        mid = clock()
        eigvals(probe)
        end = clock()
        step_ns[i] = mid - start
        eig_ns[i] = end - mid
        kind = re.split('[(0-9=]', d.reason)[0].strip(' :,')
        mix[kind] = mix.get(kind, 0) + 1
    return step_ns / 1e3, eig_ns / 1e3, mix


def bench_supervisor(trace, node_sup: Supervisor, cycles: int, json_path=None) -> dict:
    """Time Supervisor.step beside a 5x5 eigvals over ``cycles`` replayed cycles; print."""
    thetas = theta_per_cycle(trace)
    probe = np.random.default_rng(0).standard_normal((5, 5))
    load_before = os.getloadavg()
    results = {}
    for name, compiled, n in (('compiled', True, cycles),
                              ('reference', False, max(2000, cycles // 10))):
        sup = Supervisor(node_sup.structure, node_sup.T0, node_sup.safe, node_sup.config,
                         compiled=compiled)
        step_us, eig_us, mix = time_steps(sup, thetas, n, probe)
        results[name] = {'step': percentiles(step_us), 'eigvals': percentiles(eig_us),
                         'decisions': mix, 'compiled': sup.compiled}
    load_after = os.getloadavg()
    print(f'\nSupervisor step (rule {node_sup.config.rule}, guard, rate limit) beside one '
          f'numpy 5x5 eigvals, {len(thetas)} recorded cycles replayed, microseconds')
    print(f'{"":34s}{"p50":>9s}{"p90":>9s}{"p99":>9s}{"max":>10s}{"n":>8s}')
    for name, r in results.items():
        print(row(f'supervisor step, {name}', r['step']))
        print(row('  numpy 5x5 eigvals beside it', r['eigvals']))
    fast = results['compiled']
    ratios = {'p99_step_over_p99_eigvals': fast['step']['p99'] / fast['eigvals']['p99'],
              'p99_step_over_p50_eigvals': fast['step']['p99'] / fast['eigvals']['p50'],
              'p50_step_over_p50_eigvals': fast['step']['p50'] / fast['eigvals']['p50']}
    print('compiled: ' + ', '.join(f'{k} = {v:.2f}' for k, v in ratios.items()))
    print('decisions (compiled): ' + ', '.join(f'{k}: {v}' for k, v in
                                               sorted(fast['decisions'].items(),
                                                      key=lambda kv: -kv[1])))
    report = {'machine': {'cpu_count': os.cpu_count(), 'loadavg_before': load_before,
                          'loadavg_after': load_after},
              'recorded_cycles': len(thetas), 'ratios': ratios,
              'runs': {name: {'step_us': {k: float(v) for k, v in r['step'].items()},
                              'eigvals_us': {k: float(v) for k, v in r['eigvals'].items()},
                              'decisions': r['decisions'], 'compiled': r['compiled']}
                       for name, r in results.items()}}
    if json_path:
        with open(json_path, 'w') as f:
            json.dump(report, f, indent=2)
        print(f'written: {json_path}')
    return report


def _model_message(stamp_ns: int, theta) -> JointState:
    """Return a healthy /servo/ident/model message of an ARX(3, 3) theta."""
    est = ModelEstimate(stamp_ns, 3, 3, 0, np.asarray(theta, dtype=float), trace_p=1.0,
                        excitation=1.0)
    names, values = to_fields(est)
    msg = JointState(name=names, position=values)
    msg.header.stamp = common.ns_to_stamp(stamp_ns)
    return msg


def bench_lockstep(seconds: float, processes: bool) -> None:
    """Print the closed-loop lockstep rate for each way of running the three nodes."""
    print(f'\nClosed loop in lockstep, {seconds:g} s simulated (plant + identifier + MIAC)')
    print(f'{"":40s}{"cycles/s":>10s}{"x real time":>13s}')
    runs = [('one process, EventsExecutor', {}),
            ('one process, SingleThreadedExecutor', {'single': True})]
    if processes:
        runs.append(('three processes over DDS', {'processes': True}))
    for name, how in runs:
        if how.get('processes'):
            trace = demo.run_processes('bench', PARAMS, seconds, math.inf, {}, {})
        elif how.get('single'):
            os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'OFF'
            context = Context()
            rclpy.init(context=context, domain_id=os.getpid() % 100 + 100)
            executor = SingleThreadedExecutor(context=context)
            try:
                trace = demo.run_in_process('bench', PARAMS, seconds, math.inf, {}, {},
                                            context=context, executor=executor)
            finally:
                executor.shutdown()
                context.try_shutdown()
        else:
            trace = demo.run_in_process('bench', PARAMS, seconds, math.inf, {}, {})
        rate = trace.loop_rate
        print(f'{name:40s}{rate:10.0f}{rate / 1000.0:13.2f}')


def main() -> None:
    """Run the benchmarks and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=3.0,
                        help='simulated seconds per closed-loop run (default 3)')
    parser.add_argument('--processes', action='store_true',
                        help='also measure the three-process deployment')
    parser.add_argument('--cycles', type=int, default=20000,
                        help='supervisor steps timed (default 20000)')
    parser.add_argument('--json', metavar='FILE', help='write the supervisor figures here')
    parser.add_argument('--no-lockstep', action='store_true',
                        help='skip the closed-loop lockstep rates')
    args = parser.parse_args()
    print(f'machine: {os.cpu_count()} cores, load average '
          f'{", ".join(f"{v:.2f}" for v in os.getloadavg())}')
    trace, sup = bench_control_path(args.seconds)
    bench_supervisor(trace, sup, args.cycles, args.json)
    if not args.no_lockstep:
        bench_lockstep(args.seconds, args.processes)


if __name__ == '__main__':
    main()
