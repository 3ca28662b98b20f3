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
Real-time benchmark: the layouts as the README starts them, each beside cyclictest.

(docs/design.md, "The real-time loop".)

Run: ``.venv/bin/python bench/bench_realtime.py [--seconds 60] [--repeat 3]
[--layouts composed,processes,echo] [--rate HZ] [--json FILE]``.

Layouts (each a fresh ROS domain, LOCALHOST discovery, the nodes as subprocesses):

- ``composed``: ``python -m servo_ident.nodes.compose plant identifier miac --ros-args
  --params-file config/realtime.yaml``: the plant's compiled loop with the MIAC's PID in
  it, the identifier and the redesign beside it (1 kHz);
- ``processes``: the three executables, ``plant``, ``identifier`` and ``miac`` with
  config/{plant,identifier,miac}.yaml, at the processes' default rate (config/plant.yaml's
  ``sample_time``; ``--rate`` sets it for all three);
- ``echo``: the DDS floor of ``processes``: the plant with config/plant.yaml and, in the
  MIAC's place, a process that answers each joint state at once with a P law (same topics,
  types and QoS, no other work).

The figures are the plant's own (README "Real time"): ``late_fraction`` = late commands /
samples over the measured window, from two of the plant's /diagnostics (``sample``,
``late_commands``; the compiled loop counts a wake-up more than a period late and, beside
it, the skipped samples); ``p50_us``, ``p99_us``, ``max_us`` = the command latency (the
sample's deadline to its command: the compiled loop's wake-up lateness plus the cycle's
computing time; the Python loop's first command after the sample went out) over the whole
run, from the ``loop summary`` JSON line the plant prints at exit;
``cpu_us_per_sample`` = CPU time of all the layout's processes over the window (/proc) per
sample. Beside every row, in the same window, ``cyclictest -m -p 90 -i <period_us> -D <s>
-q -h`` times the machine's floor at the row's period: its row has the same keys
(``late_fraction``: wake-ups at least one period late).

Take figures on a quiet machine: other jobs load the same two cores as the loop.
"""

import argparse
import json
import math
import os
from pathlib import Path
import re
import subprocess
import sys
import threading
import time
from typing import Dict, List, Optional

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'
WARM_UP = 3.0        # wall s after the layout is up before the window opens
START_TIMEOUT = 90.0


# ------------------------------------------------------------------------ the echo node
def echo_main() -> int:
    """Answer every /servo/joint_states with a P law on /servo/command until SIGINT."""
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from servo_ident.nodes import common
    from std_msgs.msg import Float64

    class Echo(Node):
        executable = 'echo'

        def __init__(self, **kwargs) -> None:
            super().__init__('echo', **kwargs)
            self._msg = Float64()
            self._pub = self.create_publisher(Float64, '/servo/command', common.SAMPLE_QOS)
            self.create_subscription(JointState, '/servo/joint_states', self._on_joint,
                                     common.SAMPLE_QOS)

        def _on_joint(self, msg: JointState) -> None:
            self._msg.data = max(-1.0, min(1.0, -10.0 * (msg.position[0] - 0.1)))
            self._pub.publish(self._msg)

    return common.run(Echo, sys.argv[:1])


# ------------------------------------------------------------------------ processes
EXECUTOR: List[str] = []
"""``['--executor', name]`` for the nodes' processes (``--executor``; default: theirs)."""


def commands(layout: str, rate: Optional[float]) -> Dict[str, List[str]]:
    """Return the processes of ``layout`` by name, as the README starts them."""
    py = [sys.executable, '-m']
    if layout == 'composed':
        return {'compose': py + ['servo_ident.nodes.compose', 'plant', 'identifier', 'miac',
                                 '--ros-args', '--params-file',
                                 str(CONFIG / 'realtime.yaml')]}
    extra = []
    if rate is not None:
        ts = 1.0 / rate
        extra = ['-p', f'sample_time:={ts!r}']
    plant = py + ['servo_ident.nodes.plant', *EXECUTOR, '--ros-args', '--params-file',
                  str(CONFIG / 'plant.yaml')] + extra
    if rate is not None:   # keep the RK4 substep at 0.1 ms
        plant += ['-p', f'substeps:={max(10, int(round(10 * (1.0 / rate) / 1e-3)))}']
    if layout == 'echo':
        return {'plant': plant, 'echo': [sys.executable, str(Path(__file__).resolve()),
                                         '--echo-node']}
    return {'plant': plant,
            'identifier': py + ['servo_ident.nodes.identifier', *EXECUTOR, '--ros-args',
                                '--params-file', str(CONFIG / 'identifier.yaml')] + extra,
            'miac': py + ['servo_ident.nodes.miac', *EXECUTOR, '--ros-args', '--params-file',
                          str(CONFIG / 'miac.yaml')] + extra}


def layout_rate(layout: str, rate: Optional[float]) -> float:
    """Return the sample rate [Hz] ``layout`` runs at."""
    import yaml
    name = 'realtime' if layout == 'composed' else 'plant'
    if rate is not None and layout != 'composed':
        return rate
    cfg = yaml.safe_load((CONFIG / f'{name}.yaml').read_text())['plant']['ros__parameters']
    return 1.0 / float(cfg.get('sample_time', 0.001))


def cpu_seconds(pid: int) -> float:
    """Return the CPU time [s] (user + system, every thread) of process ``pid`` so far."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class Diagnostics:
    """The plant's /diagnostics, watched from this process on the layout's domain."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from diagnostic_msgs.msg import DiagnosticArray
        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('bench_realtime', context=self.context)
        self.latest: Optional[dict] = None
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_diag(self, msg) -> None:
        for status in msg.status:
            if status.name == 'plant: test stand':
                self.latest = {kv.key: kv.value for kv in status.values}

    def spin(self, seconds: float) -> None:
        """Spin for ``seconds`` wall seconds."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)

    def fresh(self, timeout: float = 5.0) -> Optional[dict]:
        """Return the next plant status that arrives (None after ``timeout``)."""
        self.latest = None
        end = time.monotonic() + timeout
        while self.latest is None and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)
        return self.latest

    def close(self) -> None:
        """Shut the executor, the node and the context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


# ------------------------------------------------------------------------ cyclictest
def cyclictest(period_us: int, seconds: float, out: dict) -> None:
    """Run cyclictest at ``period_us`` for ``seconds``; put its row's figures in ``out``."""
    hist_us = max(10 * period_us, 1000)
    cmd = ['cyclictest', '-m', '-p', '90', '-i', str(period_us), '-D', f'{int(seconds)}',
           '-q', '-h', str(hist_us)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        out['error'] = str(exc)
        return
    bins, total, maximum, overflows = {}, 0, math.nan, 0
    for line in proc.stdout.splitlines():
        m = re.match(r'^(\d{6}) (\d+)', line)
        if m:
            bins[int(m.group(1))] = int(m.group(2))
        elif line.startswith('# Total:'):
            total = int(line.split()[-1])
        elif line.startswith('# Max Latencies:'):
            maximum = float(line.split()[-1])
        elif line.startswith('# Histogram Overflows:'):
            overflows = int(line.split()[-1])
    if not total:
        out['error'] = (proc.stderr or proc.stdout).strip()[-300:]
        return
    cum, p50, p99 = 0, math.nan, math.nan
    for us in sorted(bins):
        cum += bins[us]
        if math.isnan(p50) and cum >= 0.5 * total:
            p50 = float(us)
        if math.isnan(p99) and cum >= 0.99 * total:
            p99 = float(us)
    late = sum(n for us, n in bins.items() if us >= period_us) + overflows
    out.update({'late_fraction': late / total, 'p50_us': p50, 'p99_us': p99,
                'max_us': maximum, 'cpu_us_per_sample': None, 'samples': total})


# ------------------------------------------------------------------------ one run
def run(layout: str, seconds: float, rate: Optional[float], domain: int,
        log_dir: Path) -> List[dict]:
    """Run ``layout`` once beside cyclictest; return its row and the cyclictest row."""
    from servo_ident.demo.runners import stop_processes
    hz = layout_rate(layout, rate)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    procs: Dict[str, subprocess.Popen] = {}
    logs: Dict[str, Path] = {}
    diag = None
    try:
        for name, cmd in commands(layout, rate).items():
            logs[name] = log_dir / f'realtime_{layout}_{name}.log'
            with open(logs[name], 'w') as log:
                procs[name] = subprocess.Popen(cmd, env=env, stdout=log,
                                               stderr=subprocess.STDOUT, cwd=str(ROOT))
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        diag = Diagnostics(domain)
        end = time.monotonic() + START_TIMEOUT
        first = None
        while first is None or int(first.get('commands', 0)) == 0:
            if time.monotonic() > end or any(p.poll() is not None for p in procs.values()):
                raise RuntimeError(f'{layout}: the loop did not start (see {log_dir})')
            first = diag.fresh(1.0)
        diag.spin(WARM_UP)
        before = diag.fresh()
        cpu0 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
        floor: dict = {}
        timer = threading.Thread(target=cyclictest,
                                 args=(int(round(1e6 / hz)), seconds, floor))
        timer.start()
        diag.spin(seconds)
        after = diag.fresh()
        cpu = sum(cpu_seconds(p.pid) - cpu0[n] for n, p in procs.items())
        timer.join()
    finally:
        if diag is not None:
            diag.close()
        stop_processes(procs.values(), timeout=20.0)
    plant_log = logs['compose' if layout == 'composed' else 'plant'].read_text()
    summary = {}
    for line in plant_log.splitlines():
        if line.startswith('loop summary: '):
            summary = json.loads(line[len('loop summary: '):])
    samples = int(after['sample']) - int(before['sample'])
    late = int(after['late_commands']) - int(before['late_commands'])
    skipped = int(after['skipped_samples']) - int(before['skipped_samples'])
    row = {'layout': layout, 'rate_hz': hz, 'late_fraction': late / max(samples, 1),
           'p50_us': summary.get('latency_p50_us'), 'p99_us': summary.get('latency_p99_us'),
           'max_us': summary.get('latency_max_us'),
           'cpu_us_per_sample': 1e6 * cpu / max(samples, 1), 'samples': samples,
           'skipped': skipped, 'scheduler': after.get('scheduler', 'SCHED_OTHER (timer)')}
    floor_row = {'layout': f'cyclictest ({layout})', 'rate_hz': hz, **floor}
    return [row, floor_row]


def line(r: dict) -> str:
    """Return one table row."""
    def num(key, scale=1.0, fmt='9.0f'):
        v = r.get(key)
        return f'{v * scale:{fmt}}' if isinstance(v, (int, float)) else f'{"-":>9s}'
    return (f'{r["layout"]:24s}{r["rate_hz"]:8.0f}{num("late_fraction", 100, "9.3f")}'
            f'{num("p50_us")}{num("p99_us")}{num("max_us", 1, "10.0f")}'
            f'{num("cpu_us_per_sample")}  {r.get("scheduler", r.get("error", ""))}')


HEADER = (f'{"layout":24s}{"rate Hz":>8s}{"late %":>9s}{"p50 us":>9s}{"p99 us":>9s}'
          f'{"max us":>10s}{"CPU us/S":>9s}  scheduler')


def main() -> int:
    """Run the layouts ``--repeat`` times and print (and write) the rows."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--seconds', type=float, default=60.0, help='measured wall s per run')
    parser.add_argument('--repeat', type=int, default=1, help='runs per layout')
    parser.add_argument('--layouts', default='composed,processes,echo')
    parser.add_argument('--rate', type=float, default=None,
                        help='sample rate [Hz] of processes and echo (default: '
                        'config/plant.yaml)')
    parser.add_argument('--executor', choices=('single', 'events'),
                        help="the processes' executor (default: the nodes' own, single)")
    parser.add_argument('--json', metavar='FILE', help='write the rows as a JSON list')
    parser.add_argument('--log-dir', default='/tmp')
    parser.add_argument('--echo-node', action='store_true', help=argparse.SUPPRESS)
    opts = parser.parse_args()
    if opts.executor:
        EXECUTOR[:] = ['--executor', opts.executor]
    if opts.echo_node:
        return echo_main()
    rows = []
    domain = 50 + os.getpid() % 40
    Path(opts.log_dir).mkdir(parents=True, exist_ok=True)
    print(HEADER, flush=True)
    for i in range(opts.repeat):
        for layout in opts.layouts.split(','):
            domain = domain % 200 + 1
            for r in run(layout, opts.seconds, opts.rate, domain, Path(opts.log_dir)):
                r['repeat'] = i
                rows.append(r)
                print(line(r), flush=True)
    if opts.json:
        Path(opts.json).write_text(json.dumps(rows, indent=1) + '\n')
        print(f'rows: {opts.json}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
