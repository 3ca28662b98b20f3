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
Soak run: plant + identifier + MIAC in lockstep for 10^6 samples with plant jumps.

Run: ``.venv/bin/python bench/soak.py [--samples 1000000] [--every 20000] [--json out]``.

The three nodes run in one process on an isolated context (config/demo.yaml, the plant in
lockstep, the EventsExecutor, no recorder: nothing here keeps the samples). Every
``--every`` samples the plant's load mass and supply pressure jump to the next entry of
:data:`JUMPS`. Every ``--every`` samples too, the run checks that theta, the plant state and
the applied command are finite and samples trace(P) and the resident set size (RSS, from
/proc/self/statm); the table at the end gives trace(P) max, RSS start / end / max and the
rate. A NaN ends the run with status 1.
"""

import argparse
import json
import math
import os
import time

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.logging import LoggingSeverity

from servo_ident import demo
from servo_ident.demo import runners
from servo_ident.nodes import common
from servo_ident.nodes.identifier import Identifier
from servo_ident.nodes.miac import Miac
from servo_ident.nodes.plant import Plant

#: Plant jumps, cycled: (mass [kg], supply pressure [Pa]), inside docs/plant.md's ranges.
JUMPS = ((300.0, 4e6), (100.0, 1e7), (300.0, 2e7), (150.0, 1e7))


def rss_mib() -> float:
    """Return this process's resident set size [MiB]."""
    with open('/proc/self/statm') as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf('SC_PAGE_SIZE') / 2 ** 20


def soak(samples: int, every: int, domain_id: int, log=print) -> dict:
    """Run the soak; return its figures (see the module docstring)."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'OFF'
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    executor = runners._executor(context)
    for name in ('plant', 'identifier', 'miac'):
        rclpy.logging.get_logger(name).set_level(LoggingSeverity.WARN)
    cli = ['--ros-args', '--params-file', str(demo.DEFAULT_PARAMS)]
    nodes = []
    figures = {'samples_asked': samples, 'every': every, 'nan_at': None}
    try:
        plant = Plant(context=context, cli_args=cli,
                      parameter_overrides=runners._parameters({'mode': 'lockstep'}))
        ident = Identifier(context=context, cli_args=cli)
        miac = Miac(context=context, cli_args=cli)
        nodes = [miac, ident, plant]
        for node in nodes:
            executor.add_node(node)
        traces, rss, jumps = [], [rss_mib()], 0
        next_check = every
        started = time.monotonic()
        while plant.stand.k < samples:
            executor.spin_once(timeout_sec=0.05)
            k = plant.stand.k
            if k < next_check:
                continue
            next_check += every
            est = ident.estimator
            x = plant.stand.state
            last = plant.last
            if not (np.all(np.isfinite(est.theta)) and np.all(np.isfinite(x))
                    and last is not None and math.isfinite(last.applied_command)):
                figures['nan_at'] = k
                break
            traces.append(est.trace)
            rss.append(rss_mib())
            mass, supply = JUMPS[jumps % len(JUMPS)]
            plant.set_parameters(runners._parameters({'mass': mass, 'supply_pressure': supply}))
            jumps += 1
            if len(rss) % 10 == 0:
                wall = time.monotonic() - started
                log(f'{k:9d} samples {wall:7.1f} s {k / wall:6.0f}/s trace(P) {traces[-1]:.3g} '
                    f'max {max(traces):.3g} RSS {rss[-1]:.1f} MiB', flush=True)
        wall = time.monotonic() - started
        figures.update(
            samples=plant.stand.k, wall_s=wall, rate=plant.stand.k / wall, jumps=jumps,
            trace_p_max=max(traces) if traces else math.nan,
            trace_p_end=traces[-1] if traces else math.nan,
            rss_start_mib=rss[0], rss_end_mib=rss[-1], rss_max_mib=max(rss),
            rss_after_first_check_mib=rss[1] if len(rss) > 1 else math.nan,
            timeouts=plant.n_timeouts, stale=plant.n_stale, watchdog=plant.n_watchdog,
            updates=ident.estimator.n_updates, identifier_nonfinite=ident.n_nonfinite,
            miac_cycles=miac.n_cycles)
        return figures
    finally:
        for node in nodes:
            executor.remove_node(node)
        executor.shutdown()
        common.destroy(*nodes)
        context.try_shutdown()


def main() -> int:
    """Run the soak and print its table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--samples', type=int, default=1_000_000)
    parser.add_argument('--every', type=int, default=20_000,
                        help='samples between plant jumps and checks')
    parser.add_argument('--domain-id', type=int, default=demo.unique_domain_id() % 100)
    parser.add_argument('--json', metavar='FILE', help='write the figures here too')
    opts = parser.parse_args()
    f = soak(opts.samples, opts.every, opts.domain_id)
    for key, value in f.items():
        print(f'{key:28s}{value:.6g}' if isinstance(value, float) else f'{key:28s}{value}')
    if opts.json:
        with open(opts.json, 'w') as out:
            json.dump(f, out, indent=1)
    return 1 if f['nan_at'] is not None else 0


if __name__ == '__main__':
    raise SystemExit(main())
