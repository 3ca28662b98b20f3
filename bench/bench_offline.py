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
Offline identification speed end to end (``servo-ident identify``, CSV and rosbag2).

Run: ``.venv/bin/python bench/bench_offline.py [--repeats R] [--sizes 1e6,3.6e6]``.

1. End to end: ``servo-ident identify DATA.csv --u u --y y --order 3 --method awrls
   --json s.json`` as a subprocess (process start, imports, reading the CSV, estimation,
   JSON), on CSV files of a simulated ARX(3) with ``t, u, y`` columns written at round-trip
   precision (one hour at 1 kHz is 3.6e6 samples). Median wall time of ``R`` runs, and the
   children's CPU time; the runs of all rows go round-robin so that load from other
   processes on the shared machine affects every row alike. Also one run with ``--out``
   (the per-sample estimates file) and one with ``--engine python`` on the smallest file.
2. Start-up: the same command on a 2000-sample file with each engine (what the compiled
   path adds: importing numba and loading its cached machine code), and the first run
   against an empty numba cache (compiling the kernels once).
3. In process, CPU time: the CSV reader, the compiled AWRLS and RLS loops, the reference
   ``run_batch(engine='python')`` and the naive numpy RLS of ``bench_estimators`` (the
   baseline the issue names), with the largest difference between the engines' estimates.
"""

import argparse
import json
import os
from pathlib import Path
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
from scipy.signal import lfilter

from servo_ident.data_io import load_csv
from servo_ident.estimation import ArxStructure, make_estimator, run_batch

CLI = [sys.executable, '-m', 'servo_ident.cli']
A_TRUE = np.poly([0.9, 0.7, 0.5])
B_TRUE = np.array([0.0, 0.3, 0.2, 0.1])


def write_record(path: Path, n: int, seed: int = 1) -> None:
    """Write ``n`` samples of a simulated ARX(3) as ``t,u,y`` with repr precision."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    y = lfilter(B_TRUE, A_TRUE, u) + 0.01 * rng.standard_normal(n)
    t = np.arange(n) * 1e-3
    with open(path, 'w') as stream:
        stream.write('t,u,y\n')
        step = 200_000
        for a in range(0, n, step):
            rows = zip(t[a:a + step].tolist(), u[a:a + step].tolist(), y[a:a + step].tolist())
            stream.write(''.join(f'{ti!r},{ui!r},{yi!r}\n' for ti, ui, yi in rows))


def identify(data: Path, out_dir: Path, *extra, env=None) -> tuple:
    """Run ``servo-ident identify`` once; return (wall s, children's CPU s)."""
    cmd = [*CLI, 'identify', str(data), '--u', 'u', '--y', 'y', '--order', '3', '--method',
           'awrls', '--json', str(out_dir / 's.json'), '--quiet', *extra]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(cmd, check=True, env=env)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def end_to_end(files: dict, out_dir: Path, repeats: int) -> dict:
    """Return {label: (n, median wall, median CPU)} of the round-robin subprocess runs."""
    jobs = {f'{n:.3g} samples': (path, n, ()) for n, path in files.items()}
    times = {label: [] for label in jobs}
    for _ in range(repeats):
        for label, (path, n, extra) in jobs.items():
            times[label].append(identify(path, out_dir, *extra))
    return {label: (jobs[label][1], statistics.median(w for w, _ in ts),
                    statistics.median(c for _, c in ts)) for label, ts in times.items()}


def baseline():
    """Return the naive numpy RLS of ``bench_estimators`` (one baseline for both benches)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_estimators import naive_rls
    return naive_rls


def cpu_time(func) -> tuple:
    """Return ``(CPU seconds, result)`` of ``func()``."""
    start = time.process_time()
    result = func()
    return time.process_time() - start, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--sizes', default='1e6,3.6e6',
                        help='comma list of record lengths for the end-to-end runs')
    parser.add_argument('--reference-samples', type=int, default=20000,
                        help='samples for the reference and naive loops in process')
    parser.add_argument('--keep', metavar='DIR', help='write the data files here and keep them')
    args = parser.parse_args()
    sizes = sorted(int(float(s)) for s in args.sizes.split(','))
    work = Path(args.keep or tempfile.mkdtemp(prefix='bench_offline_'))
    work.mkdir(parents=True, exist_ok=True)
    try:
        run(args, sizes, work)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


def run(args, sizes, work: Path) -> None:
    files = {}
    for n in sizes:
        path = work / f'arx3_{n}.csv'
        if not path.exists():
            write_record(path, n)
        files[n] = path
    small = work / 'arx3_2000.csv'
    write_record(small, 2000)
    # start-up: empty numba cache first (compiles), then the normal cache
    cold = dict(os.environ, NUMBA_CACHE_DIR=str(work / 'numba_cache'))
    first_run = identify(small, work, '--engine', 'compiled', env=cold)[0]
    identify(files[sizes[0]], work)              # make sure the default cache is warm
    startup = {}
    for _ in range(args.repeats):
        for engine in ('python', 'compiled'):
            startup.setdefault(engine, []).append(identify(small, work, '--engine', engine))
    e2e = end_to_end(files, work, args.repeats)
    n0, path0 = sizes[0], files[sizes[0]]
    with_out = identify(path0, work, '--out', str(work / 'estimates.csv'))[0]
    python_e2e = identify(path0, work, '--engine', 'python')[0]

    # in process
    structure = ArxStructure(na=3, nb=3, d=0)
    load_csv(small, 'u', 'y', fast=True)             # load the cached scanner first
    t_csv, rec = cpu_time(lambda: load_csv(path0, 'u', 'y', fast=True))
    run_batch(make_estimator('awrls', structure), rec.u[:100], rec.y[:100], engine='compiled')
    kernel = {}
    for method in ('awrls', 'rls'):
        ts = [cpu_time(lambda: run_batch(make_estimator(method, structure), rec.u, rec.y,
                                         engine='compiled'))[0] for _ in range(args.repeats)]
        kernel[method] = statistics.median(ts)
    m = args.reference_samples
    u, y = rec.u[:m], rec.y[:m]
    t_ref, ref = cpu_time(lambda: run_batch(make_estimator('awrls', structure), u, y,
                                            engine='python'))
    new = run_batch(make_estimator('awrls', structure), u, y, engine='compiled')
    naive_rls = baseline()
    t_naive = statistics.median(cpu_time(lambda: naive_rls(u, y, 3, 3))[0]
                                for _ in range(3))
    naive_rate = m / t_naive

    print(f'machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end; '
          f'median of {args.repeats} runs')
    print(f'{"end to end (subprocess, --json)":44s} {"wall s":>8s} {"CPU s":>7s} '
          f'{"samples/s":>11s} {"x naive":>8s}')
    for label, (n, wall, cpu) in e2e.items():
        print(f'{"identify awrls, " + label:44s} {wall:8.2f} {cpu:7.2f} {n / wall:11.3g} '
              f'{n / wall / naive_rate:8.1f}')
    print(f'{"  same, " + f"{n0:.3g}" + " samples, with --out (1 run)":44s} {with_out:8.2f} '
          f'{"":7s} {n0 / with_out:11.3g} {n0 / with_out / naive_rate:8.1f}')
    print(f'{"  same, " + f"{n0:.3g}" + " samples, --engine python (1 run)":44s} '
          f'{python_e2e:8.2f} {"":7s} {n0 / python_e2e:11.3g} '
          f'{n0 / python_e2e / naive_rate:8.1f}')
    print()
    print(f'{"start-up (2000-sample file)":44s} {"wall s":>8s} {"CPU s":>7s}')
    for engine, ts in startup.items():
        print(f'{"identify --engine " + engine:44s} '
              f'{statistics.median(w for w, _ in ts):8.2f} '
              f'{statistics.median(c for _, c in ts):7.2f}')
    print(f'{"identify --engine compiled, empty numba cache":44s} {first_run:8.2f}')
    print()
    print(f'{"in process (CPU time)":44s} {"s":>8s} {"samples/s":>11s} {"x naive":>8s}')
    rows = [(f'CSV fast reader, {n0:.3g} rows', t_csv, n0),
            (f'compiled AWRLS loop, {n0:.3g} samples', kernel['awrls'], n0),
            (f'compiled RLS loop, {n0:.3g} samples', kernel['rls'], n0),
            (f'reference AWRLS run_batch, {m} samples', t_ref, m),
            (f'naive numpy RLS (baseline), {m} samples', t_naive, m)]
    for name, t, n in rows:
        print(f'{name:44s} {t:8.3f} {n / t:11.3g} {n / t / naive_rate:8.1f}')
    same = all(np.array_equal(getattr(ref, f), getattr(new, f))
               for f in ('k', 'theta', 'lam', 'error'))
    diff = float(np.max(np.abs(ref.theta - new.theta)))
    print(f'compiled vs reference AWRLS on {m} samples: bit-identical {same}, '
          f'max |theta difference| {diff:.3g}')
    summary = json.loads((work / 's.json').read_text())
    print(f'last summary: n_updates {summary["n_updates"]}, theta '
          f'{[round(v, 4) for v in summary["theta"].values()]}')


if __name__ == '__main__':
    main()
