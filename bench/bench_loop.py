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
The compiled real-time loop at 1 kHz beside GIL-heavy Python work, and the machine's floor.

Run: ``.venv/bin/python bench/bench_loop.py [--seconds 10] [--rates 1000]
[--layouts loop,loop_idle] [--json FILE]``.

Layouts: ``loop`` runs :class:`~servo_ident.loop.runner.RealtimeRunner` (the demo's stand,
reference and dither, a fixed PID) while a Python thread does what the identifier and the
redesign would do beside it (numpy solves and a pure-Python loop, holding the GIL most of
the time) and the main thread drains the record ring every 10 ms; ``loop_gil`` adds to each
round of that work 20 ms of compiled code that keeps the GIL (nothing in Python runs then:
a loop that needed the GIL would miss 20 samples each time); ``loop_idle`` is the loop
alone. In the same run, when ``cyclictest`` (rt-tests) is installed, ``cyclictest -m -p 90
-i <period_us> -D <seconds>s -q -h 4000`` times the machine's floor beside it (without
``-p``, and the loop without SCHED_FIFO, when that is refused or with ``--no-fifo``):
docs/design.md, "The real-time loop", asks for the loop's figure as a ratio to that floor.

Reported per run, after a warm-up: ``late_fraction`` (cycles whose wake-up was more than one
period late), ``skipped_fraction`` (samples skipped by the late policy: never served),
p50 / p99 / max wake latency [us], and ``cpu_us_per_sample`` (the loop thread's CPU time per
sample, from its thread CPU clock); the cyclictest row has the same latency columns from its
histogram. ``--json FILE`` writes the rows as a JSON list.
"""

import argparse
import json
import math
import os
import shutil
import subprocess
import threading
import time
from typing import List, Optional

import numba
import numpy as np

from servo_ident.loop.rtclock import clock_ns
from servo_ident.loop.runner import RealtimeRunner
from servo_ident.plant.params import PlantParams
from servo_ident.reference import ReferenceGenerator

WARM_UP = 0.5           # s of the run before the measured window opens
DEMO_REFERENCE = {'shape': 'sine', 'offset': 0.1, 'amplitude': 0.03, 'frequency': 0.5,
                  'dither': 'prbs', 'dither_amplitude': 0.02, 'dither_clock': 0.005}
HIST_US = 4000          # cyclictest histogram range [us]
GIL_HOLD_NS = 20_000_000
#: layout -> (Python work beside the loop, GIL hold per round of it [ns])
LAYOUTS = {'loop': (True, 0), 'loop_gil': (True, GIL_HOLD_NS), 'loop_idle': (False, 0)}


@numba.njit(nogil=False)
def hold_gil(duration_ns):
    """Spin for ``duration_ns`` in compiled code that keeps the GIL all along."""
    end = clock_ns() + duration_ns
    while clock_ns() < end:
        pass


def python_work(stop: threading.Event, counts: List[int], gil_ns: int = 0) -> None:
    """Keep the GIL busy as the identifier and the redesign would, until ``stop``."""
    rng = np.random.default_rng(0)
    while not stop.is_set():
        if gil_ns:
            hold_gil(gil_ns)
        a = rng.standard_normal((80, 80))
        np.linalg.solve(a @ a.T + np.eye(80), a[:, 0])
        acc = 0.0
        for i in range(20000):          # pure Python: holds the GIL throughout
            acc += i * 1e-9
        counts[0] += 1


def cyclictest_command(period_us: int, seconds: float, fifo: bool) -> List[str]:
    """Return the cyclictest command line of the floor measurement."""
    cmd = ['cyclictest', '-m', '-i', str(period_us), '-D', f'{int(math.ceil(seconds))}s',
           '-q', '-h', str(HIST_US)]
    return cmd[:2] + ['-p', '90'] + cmd[2:] if fifo else cmd


def parse_cyclictest(text: str, period_us: int) -> Optional[dict]:
    """Return the latency figures of a cyclictest ``-q -h`` histogram, or None."""
    counts = np.zeros(HIST_US, dtype=np.int64)
    overflows = 0
    maximum = None
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[0].isdigit() and parts[1].isdigit():
            us = int(parts[0])
            if us < HIST_US:
                counts[us] = int(parts[1])
        elif line.startswith('# Histogram Overflows:'):
            overflows = int(line.split(':')[1].split()[0])
        elif line.startswith('# Max Latencies:'):
            maximum = int(line.split(':')[1].split()[0])
    total = int(counts.sum()) + overflows
    if total == 0:
        return None
    cum = np.cumsum(counts)

    def quantile(q: float) -> float:
        idx = int(np.searchsorted(cum, q * total))
        return float(idx) if idx < HIST_US else math.inf
    late = int(counts[period_us + 1:].sum()) + overflows if period_us < HIST_US else overflows
    return {'late_fraction': late / total, 'skipped_fraction': None,
            'p50_us': quantile(0.5), 'p99_us': quantile(0.99),
            'max_us': float(maximum) if maximum is not None else math.nan,
            'cpu_us_per_sample': None, 'samples': total}


def run_loop(rate: float, seconds: float, load: bool, gil_ns: int = 0,
             priority: Optional[int] = 80) -> dict:
    """Run the loop at ``rate`` for ``seconds`` beside the Python load or not; return its row."""
    params = PlantParams(sample_time=1.0 / rate)
    period_ns = round(1e9 / rate)
    loop = RealtimeRunner(params, seed=0, generator=ReferenceGenerator(**DEMO_REFERENCE),
                          gains=(10.0, -10.0), ring_capacity=1 << 16, priority=priority)
    stop = threading.Event()
    counts = [0]
    hold_gil(0)
    worker = threading.Thread(target=python_work, args=(stop, counts, gil_ns), daemon=True)
    if load:
        worker.start()
    loop.start()
    begin = time.monotonic()
    records = []
    cpu0 = k0 = None
    while time.monotonic() - begin < seconds:
        time.sleep(0.01)
        records.append(loop.drain())
        if cpu0 is None and time.monotonic() - begin >= WARM_UP:
            cpu0, k0 = loop.thread_cpu_ns(), loop.counters['next_k']
    cpu1, k1 = loop.thread_cpu_ns(), loop.counters['next_k']
    counters = loop.stop()
    stop.set()
    if load:
        worker.join()
    records.append(loop.drain())
    rec = np.concatenate(records)
    window = rec[rec['stamp_ns'] >= counters['start_ns'] + int(WARM_UP * 1e9)]
    due = int(window['k'][-1] - window['k'][0] + 1) if window.size else 0
    wake_us = window['wake_ns'] * 1e-3
    late = int(np.count_nonzero(window['wake_ns'] > period_ns))
    skipped = due - window.size
    cpu = ((cpu1 - cpu0) / (k1 - k0) * 1e-3
           if None not in (cpu0, cpu1) and k1 > k0 else math.nan)
    return {'late_fraction': late / max(window.size, 1),
            'skipped_fraction': skipped / max(due, 1),
            'p50_us': float(np.percentile(wake_us, 50)),
            'p99_us': float(np.percentile(wake_us, 99)), 'max_us': float(wake_us.max()),
            'cpu_us_per_sample': cpu,
            'compute_p50_us': float(np.percentile(window['compute_ns'], 50) * 1e-3),
            'samples': int(due), 'overflow': counters['overflow'],
            'scheduler': counters['scheduler'], 'python_work_rounds': counts[0]}


def fifo_permitted() -> bool:
    """Return True when this process may ask for SCHED_FIFO (tried on a scratch thread)."""
    result = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            result.append(True)
        except (OSError, AttributeError):
            result.append(False)
    thread = threading.Thread(target=probe)
    thread.start()
    thread.join()
    return result[0]


def finite(value):
    """Return ``value``, or None for a non-finite float (JSON has no NaN)."""
    return None if isinstance(value, float) and not math.isfinite(value) else value


def fmt(value) -> str:
    """Return a table cell."""
    if value is None:
        return '-'
    if isinstance(value, float):
        return 'nan' if math.isnan(value) else f'{value:.4g}'
    return str(value)


def main() -> int:
    """Run the layouts at the rates, print the table, write --json."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--rates', default='1000', help='comma-separated sample rates [Hz]')
    parser.add_argument('--layouts', default='loop,loop_gil,loop_idle',
                        help=f'comma-separated, of {", ".join(LAYOUTS)}')
    parser.add_argument('--no-cyclictest', action='store_true')
    parser.add_argument('--no-fifo', action='store_true',
                        help='run the loop and cyclictest without SCHED_FIFO')
    parser.add_argument('--json', help='write the rows to this file')
    args = parser.parse_args()
    layouts = [s for s in args.layouts.split(',') if s]
    for layout in layouts:
        if layout not in LAYOUTS:
            parser.error(f'unknown layout {layout!r}')
    if not args.seconds > WARM_UP:
        parser.error(f'--seconds must exceed the warm-up ({WARM_UP} s)')
    rates = [float(r) for r in args.rates.split(',') if r]
    have_ct = shutil.which('cyclictest') is not None and not args.no_cyclictest
    fifo = fifo_permitted() and not args.no_fifo
    print(f'machine: {os.cpu_count()} cpus, load average '
          f'{" ".join(f"{v:.2f}" for v in os.getloadavg())}, SCHED_FIFO '
          f'{"used" if fifo else "not used"}, cyclictest '
          f'{"found" if have_ct else "not used"}')
    rows = []
    for rate in rates:
        period_us = int(round(1e6 / rate))
        for layout in layouts:
            ct = None
            if have_ct:
                ct = subprocess.Popen(cyclictest_command(period_us, args.seconds, fifo),
                                      stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      text=True)
            row = {'layout': layout, 'rate_hz': rate,
                   **run_loop(rate, args.seconds, *LAYOUTS[layout],
                              priority=80 if fifo else None)}
            rows.append(row)
            if ct is not None:
                out, _ = ct.communicate(timeout=args.seconds + 30)
                floor = parse_cyclictest(out, period_us)
                if floor is not None:
                    rows.append({'layout': f'cyclictest (beside {layout})', 'rate_hz': rate,
                                 **floor})
                else:
                    print(f'cyclictest gave no histogram (rc {ct.returncode}): '
                          f'{out.strip()[:200]}')
    cols = ('layout', 'rate_hz', 'late_fraction', 'skipped_fraction', 'p50_us', 'p99_us',
            'max_us', 'cpu_us_per_sample', 'samples')
    print('  '.join(f'{c:>14}' for c in cols))
    for row in rows:
        print('  '.join(f'{fmt(row.get(c)):>14}' for c in cols))
    for row in rows:
        if 'scheduler' in row:
            print(f'{row["layout"]}: loop thread {row["scheduler"]}, compute p50 '
                  f'{row["compute_p50_us"]:.3g} us, ring overflow {row["overflow"]}, '
                  f'python work rounds {row["python_work_rounds"]}')
    for loop_row, floor_row in zip(rows, rows[1:]):
        if floor_row['layout'] == f'cyclictest (beside {loop_row["layout"]})':
            ratio = (loop_row['late_fraction'] / floor_row['late_fraction']
                     if floor_row['late_fraction'] > 0 else math.nan)
            print(f'{loop_row["layout"]} at {loop_row["rate_hz"]:g} Hz: late '
                  f'{loop_row["late_fraction"]:.3%} vs floor {floor_row["late_fraction"]:.3%} '
                  f'(ratio {ratio:.3g}); p99 {loop_row["p99_us"]:.3g} vs '
                  f'{floor_row["p99_us"]:.3g} us')
    if args.json:
        keys = ('layout', 'rate_hz', 'late_fraction', 'p50_us', 'p99_us', 'max_us',
                'cpu_us_per_sample', 'skipped_fraction', 'samples')
        with open(args.json, 'w') as f:
            json.dump([{k: finite(row.get(k)) for k in keys} for row in rows], f, indent=1)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
