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
Real-time loop benchmark (``docs/design.md``): the plant in ``realtime`` mode closed by the MIAC.

Run: ``.venv/bin/python bench/bench_realtime.py [--seconds 60] [--rates 1000,500,250]
[--layouts processes,composed,one,echo,echo_one] [--costs S] [--profile S] [--figure PNG]``.

For each sample rate and layout, the plant runs in this process (config/demo.yaml, ``mode
realtime``, ``sample_time`` = 1 / rate, the identifier's and the MIAC's too) on the
EventsExecutor, timed by :class:`TimedPlant`: the perf_counter instant just before each joint
state is published and the instant each command arrives. Layouts:

- ``processes``: identifier and MIAC as two processes over DDS (a fresh domain, LOCALHOST);
- ``composed``: identifier and MIAC in one process (``compose``), over DDS to this one;
- ``one``: all three nodes in this process, on the one executor;
- ``echo`` / ``echo_one``: the floor. :class:`Echo` (a node that answers each joint state at
  once with a P law: same topics, types, QoS and executor, no other work) in the MIAC's
  place, as a process / in this process: what is left is DDS and rclpy.

Command i answers sample k(i): the latest sample it can answer such that k(i) - i never
decreases (the n-th command answers the n-th joint state the MIAC saw; a dropped joint
state shifts the rest by one), which is exact without drops and a lower bound with them.

Reported: command latency (publish -> command received) p50 / p99 / max [us], the fraction
of samples whose command arrived after the next sample was due (``late``: latency > T_s;
the plant's own count of samples without a fresh command is ``plant_late``), the loop
rate achieved (samples / wall s), samples skipped to catch up (``resync``) and the CPU
time per sample of each process (all threads: this one with the plant, then the
identifier and the MIAC, or the echo), from /proc. ``--profile S`` runs the one-process
layout at the first rate under cProfile for S seconds and prints the top functions by own
time; ``--costs S`` times each node callback there instead (perf_counter), which distorts
far less. ``--figure`` draws the latency distributions (CCDF) per layout and rate.
"""

import argparse
import cProfile
import os
import pstats
import subprocess
import sys
import time

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.logging import LoggingSeverity
from rclpy.node import Node
from sensor_msgs.msg import JointState

from servo_ident import demo
from servo_ident.demo import runners
from servo_ident.nodes import common
from servo_ident.nodes.identifier import Identifier
from servo_ident.nodes.miac import Miac
from servo_ident.nodes.plant import Plant
from std_msgs.msg import Float64
import yaml

PARAMS = str(demo.DEFAULT_PARAMS)
WARM_UP = 2.0    # wall s after the first command before the measured window opens


class TimedPlant(Plant):
    """The plant node, with the instant of every joint-state publish and command arrival."""

    def __init__(self, **kwargs) -> None:
        self.published = []
        self.received = []
        super().__init__(**kwargs)

    def _publish_readings(self, meas, stamp) -> None:
        self.published.append(time.perf_counter_ns())
        super()._publish_readings(meas, stamp)

    def _on_command(self, msg) -> None:
        self.received.append(time.perf_counter_ns())
        super()._on_command(msg)


#: Callbacks timed by ``--costs`` (perf_counter around each call; cProfile's own overhead
#: is larger than most of them), by node class.
TIMED = {Identifier: ('_on_sample', '_publish_step', '_publish_report'),
         Miac: ('_on_joint', '_cycle', '_on_model', '_publish_diagnostics'),
         TimedPlant: ('_on_tick', '_apply', '_publish_diagnostics')}


def time_callbacks() -> dict:
    """Wrap the :data:`TIMED` methods to record their wall cost [ns]; return the records."""
    costs = {}

    def timed(method, record):
        def call(self, *args):
            start = time.perf_counter_ns()
            result = method(self, *args)
            record.append(time.perf_counter_ns() - start)
            return result
        return call
    for cls, names in TIMED.items():
        for name in names:
            record = costs.setdefault(f'{cls.__name__.replace("Timed", "")}.{name}', [])
            setattr(cls, name, timed(getattr(cls, name), record))
    return costs


#: Extra MIAC parameters (``--miac name=value``), e.g. ``tuning=manual`` to take the
#: per-cycle redesign out of the loop.
MIAC_EXTRA = {}


def overrides(sample_time: float, node: str = '') -> dict:
    """Return the parameter overrides of a node at ``sample_time``."""
    extra = MIAC_EXTRA if node == 'miac' else {}
    return {'sample_time': sample_time, 'use_sim_time': False, **extra}


class Echo(Node):
    """
    The floor of the loop: answer every joint state at once with a P law, no other work.

    The same message types, topics and QoS as the MIAC, on the same executor: what is left of
    the latency with this node in the MIAC's place is DDS and rclpy.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__('echo', **kwargs)
        self._msg = Float64()
        self._pub = self.create_publisher(Float64, '/servo/command', common.SAMPLE_QOS)
        self.create_subscription(JointState, '/servo/joint_states', self._on_joint,
                                 common.SAMPLE_QOS)

    def _on_joint(self, msg: JointState) -> None:
        self._msg.data = max(-1.0, min(1.0, -10.0 * msg.position[0]))
        self._pub.publish(self._msg)


def echo_main() -> int:
    """Run :class:`Echo` as a process (``--echo-node``) until SIGINT."""
    return common.run(Echo, sys.argv[:1], executor_factory=common.executor_factory('events'))


#: The layouts whose nodes run as processes (the others run in this one), and those processes.
PROCESS_NODES = {'processes': ('identifier', 'miac'), 'composed': ('compose',),
                 'echo': ('echo',)}


def start_processes(layout: str, domain: int, sample_time: float, log_dir: str) -> list:
    """Start the nodes of ``layout`` as processes on ``domain``."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    procs = []
    for name in PROCESS_NODES[layout]:
        if name == 'echo':
            args = [sys.executable, os.path.abspath(__file__), '--echo-node']
        else:
            # compose: identifier + miac in one process (-p overrides apply to both)
            args = [sys.executable, '-m', f'servo_ident.nodes.{name}', '--ros-args',
                    '--params-file', PARAMS]
            for k, v in overrides(sample_time, 'miac' if name == 'compose' else name).items():
                args += ['-p', f'{k}:={str(v).lower() if isinstance(v, bool) else v}']
        with open(os.path.join(log_dir, f'realtime_{name}.log'), 'w') as log:
            procs.append(subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT))
    return procs


def stop(procs) -> None:
    """SIGINT the processes and wait for them."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(2)
    for p in procs:
        try:
            p.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def cpu_seconds(pid: int) -> float:
    """Return the CPU time [s] (user + system, every thread) of process ``pid`` so far."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def latencies(plant: TimedPlant, since_ns: int):
    """Return the command latencies [us] of the samples published after ``since_ns``."""
    pub = np.array(plant.published, dtype=np.int64)
    rec = np.array(plant.received, dtype=np.int64)
    if rec.size == 0:
        return np.array([]), 0
    # command i answers sample k(i) <= the newest sample published before it arrived; a
    # sample the MIAC never saw (a full queue) makes k(i) - i grow, it never shrinks: the
    # largest such assignment is the suffix minimum of newest - i (a lower bound on latency)
    newest = np.searchsorted(pub, rec) - 1
    k = np.arange(rec.size) + np.minimum.accumulate((newest - np.arange(rec.size))[::-1])[::-1]
    k = k[k >= 0]
    lat = (rec[-k.size:] - pub[k]) * 1e-3
    keep = pub[k] >= since_ns
    missing = int(np.sum(pub >= since_ns)) - int(np.sum(keep))   # never answered
    return lat[keep], missing


def run(layout: str, rate: float, seconds: float, domain: int, log_dir: str,
        profile: bool = False) -> dict:
    """Run one layout at one rate; return its figures."""
    ts = 1.0 / rate
    remote = layout in PROCESS_NODES
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST' if remote else 'OFF'
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    executor = runners._executor(context)
    for name in ('plant', 'identifier', 'miac'):
        rclpy.logging.get_logger(name).set_level(LoggingSeverity.WARN)
    cli = ['--ros-args', '--params-file', PARAMS]
    nodes, procs = [], []
    try:
        if remote:
            procs = start_processes(layout, domain, ts, log_dir)
        elif layout == 'echo_one':
            nodes.append(Echo(context=context))
        else:
            nodes.append(Identifier(context=context, cli_args=cli,
                                    parameter_overrides=runners._parameters(overrides(ts))))
            nodes.append(Miac(context=context, cli_args=cli,
                              parameter_overrides=runners._parameters(overrides(ts, 'miac'))))
        plant = TimedPlant(context=context, cli_args=cli, parameter_overrides=runners._parameters(
            {'mode': 'realtime', 'sample_time': ts, 'publish_pressures': False,
             'substeps': max(10, int(round(10 * ts / 1e-3)))}))
        nodes.append(plant)
        for node in nodes:
            executor.add_node(node)
        common.freeze_start_up_objects()
        end = time.monotonic() + 60.0
        while not plant.received:
            executor.spin_once(timeout_sec=0.01)
            if time.monotonic() > end or any(p.poll() is not None for p in procs):
                raise RuntimeError(f'{layout} at {rate:g} Hz: no command (see {log_dir})')
        end = time.monotonic() + WARM_UP
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        k0, late0, resync0 = plant.stand.k, plant.n_late, plant.n_resync
        pids = [os.getpid()] + [p.pid for p in procs]
        cpu0 = [cpu_seconds(pid) for pid in pids]
        since = time.perf_counter_ns()
        profiler = cProfile.Profile() if profile else None
        if profiler:
            profiler.enable()
        started = time.monotonic()
        end = started + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        wall = time.monotonic() - started
        cpu = [cpu_seconds(pid) - c for pid, c in zip(pids, cpu0)]
        if profiler:
            profiler.disable()
        samples = plant.stand.k - k0
        lat, missing = latencies(plant, since)
        p50, p99 = np.percentile(lat, [50, 99]) if lat.size else (np.nan, np.nan)
        late = int(np.sum(lat > ts * 1e6)) + missing
        return {'layout': layout, 'rate': rate, 'samples': samples, 'wall': wall,
                'loop_rate': samples / wall, 'p50': p50, 'p99': p99,
                'max': float(lat.max()) if lat.size else np.nan,
                'late': late / max(samples, 1), 'plant_late': (plant.n_late - late0)
                / max(samples, 1), 'resync': plant.n_resync - resync0, 'lat': lat,
                'cpu': [1e6 * c / max(samples, 1) for c in cpu],
                'profile': profiler}
    finally:
        stop(procs)
        for node in nodes:
            executor.remove_node(node)
        executor.shutdown()
        common.destroy(*nodes)
        context.try_shutdown()


HEADER = (f'{"layout":10s}{"rate Hz":>8s}{"loop Hz":>9s}{"p50 us":>9s}{"p99 us":>9s}'
          f'{"max us":>10s}{"late %":>9s}{"plant %":>9s}{"resync":>8s}  CPU us/sample')


def line(r: dict) -> str:
    """Return one table row."""
    return (f'{r["layout"]:10s}{r["rate"]:8.0f}{r["loop_rate"]:9.1f}{r["p50"]:9.0f}'
            f'{r["p99"]:9.0f}{r["max"]:10.0f}{100 * r["late"]:9.3f}{100 * r["plant_late"]:9.3f}'
            f'{r["resync"]:8d}  ' + ' + '.join(f'{c:.0f}' for c in r['cpu']))


def figure(results, path: str) -> None:
    """Draw the latency CCDFs, one line per layout and rate."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for r in results:
        lat = np.sort(r['lat'])
        if lat.size:
            ccdf = 1.0 - np.arange(lat.size) / lat.size
            line_ = ax.loglog(lat, ccdf, label=f'{r["layout"]} {r["rate"]:g} Hz')[0]
            ax.axvline(1e6 / r['rate'], color=line_.get_color(), ls=':', lw=0.8)
    ax.axhline(1e-3, color='k', lw=0.8, ls='--')
    ax.set_xlabel('command latency: plant publish -> command received [us]')
    ax.set_ylabel('fraction of samples with a larger latency')
    ax.set_title('realtime loop (dotted: the sample period; dashed: 0.1 %)')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> int:
    """Run the grid and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--seconds', type=float, default=60.0, help='measured wall s per run')
    parser.add_argument('--rates', default='1000,500,250', help='sample rates [Hz]')
    parser.add_argument('--layouts', default='processes,composed,one,echo,echo_one')
    parser.add_argument('--profile', type=float, default=0.0, metavar='S',
                        help='profile the one-process layout at the first rate for S s')
    parser.add_argument('--costs', type=float, default=0.0, metavar='S',
                        help='time the callbacks of the one-process layout at the first rate '
                        'for S s (per-call cost table)')
    parser.add_argument('--miac', action='append', default=[], metavar='NAME=VALUE',
                        help='an extra MIAC parameter (YAML value), e.g. tuning=manual')
    parser.add_argument('--figure', metavar='PNG')
    parser.add_argument('--log-dir', default='/tmp')
    parser.add_argument('--echo-node', action='store_true', help=argparse.SUPPRESS)
    opts = parser.parse_args()
    if opts.echo_node:
        return echo_main()
    rates = [float(r) for r in opts.rates.split(',')]
    for item in opts.miac:
        name, _, value = item.partition('=')
        MIAC_EXTRA[name] = yaml.safe_load(value)
    domain = 50 + os.getpid() % 40
    results = []
    print(HEADER, flush=True)
    for rate in rates:
        for layout in opts.layouts.split(','):
            r = run(layout, rate, opts.seconds, domain, opts.log_dir)
            results.append(r)
            print(line(r), flush=True)
    for layout in opts.layouts.split(','):
        ok = [r['rate'] for r in results if r['late'] <= 1e-3 and r['layout'] == layout]
        print(f'highest rate with <= 0.1 % late commands ({layout}): '
              f'{max(ok) if ok else "none"} Hz')
    if opts.figure:
        figure(results, opts.figure)
        print(f'figure: {opts.figure}')
    if opts.costs:
        costs = time_callbacks()
        r = run('one', rates[0], opts.costs, domain, opts.log_dir)
        print(f'\ncallback costs, one process at {rates[0]:g} Hz ({r["samples"]} samples) [us]')
        print(f'{"callback":26s}{"calls":>8s}{"mean":>8s}{"p50":>8s}{"p99":>8s}'
              f'{"per sample":>12s}')
        steps = max(len(costs['Plant._step']), 1)
        for name, record in costs.items():
            v = np.array(record, dtype=float) * 1e-3
            if v.size:
                print(f'{name:26s}{v.size:8d}{v.mean():8.0f}{np.median(v):8.0f}'
                      f'{np.percentile(v, 99):8.0f}{v.sum() / steps:12.0f}')
    if opts.profile:
        r = run('one', rates[0], opts.profile, domain, opts.log_dir, profile=True)
        print(line(r))
        stats = pstats.Stats(r['profile']).sort_stats('tottime')
        stats.print_stats(25)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
