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
Per-sample speed of every estimator against a naive numpy RLS loop.

Run: ``.venv/bin/python bench/bench_estimators.py [--samples N] [--repeats R] [--order n]``.
Each estimator is timed through ``est.update(u, y)`` (the node's path, one Update object per
sample) and through ``run_batch`` (the offline path). The baseline is the textbook loop a
user would write: regressor by slicing, ``P @ z``, ``np.outer``, new arrays every sample and
``0.5 (P + P')``. The table gives the median over the repeats, which go round-robin over
all timed runs so that a change in machine load affects every row alike; times are CPU
times of this process (``time.process_time``), which other load on a shared machine
disturbs less than wall time.
"""

import argparse
import statistics
import time

import numpy as np
from scipy.signal import lfilter

from servo_ident.estimation import ArxStructure, make_estimator, METHODS, run_batch


def naive_rls(u: np.ndarray, y: np.ndarray, na: int, nb: int, lam: float = 1.0,
              p0: float = 1e6) -> np.ndarray:
    """Return theta after a textbook numpy RLS over the records (the baseline)."""
    n = na + nb
    theta = np.zeros(n)
    P = p0 * np.eye(n)
    for t in range(max(na, nb), len(y)):
        z = np.concatenate((-y[t - na:t][::-1], u[t - nb:t][::-1]))
        e = y[t] - z @ theta
        g = P @ z
        den = lam + z @ g
        theta = theta + g * (e / den)
        P = (P - np.outer(g, g) / den) / lam
        P = 0.5 * (P + P.T)
    return theta


def _median_times(jobs: dict, repeats: int) -> dict:
    """Return the median CPU time of each job; the repeats go round-robin over the jobs."""
    times = {name: [] for name in jobs}
    for _ in range(repeats):
        for name, fn in jobs.items():
            t0 = time.process_time()
            fn()
            times[name].append(time.process_time() - t0)
    return {name: statistics.median(ts) for name, ts in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--samples', type=int, default=20000)
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--order', type=int, default=3, help='na = nb = order')
    args = parser.parse_args()

    n = args.order
    rng = np.random.default_rng(7)
    a = np.poly(np.linspace(0.3, 0.8, n))
    b = np.r_[0.0, rng.uniform(0.2, 1.0, n)]
    u = rng.standard_normal(args.samples)
    y = lfilter(b, a, u) + 0.01 * rng.standard_normal(args.samples)
    u_list, y_list = u.tolist(), y.tolist()
    structure = ArxStructure(na=n, nb=n, d=0)
    n_updates = args.samples - structure.first_update

    def run_updates(method):
        est = make_estimator(method, structure)
        update = est.update
        for ui, yi in zip(u_list, y_list):
            update(ui, yi)

    jobs = {('naive', None): lambda: naive_rls(u, y, n, n)}
    for method in METHODS:
        jobs[(method, 'update')] = lambda m=method: run_updates(m)
        jobs[(method, 'batch')] = lambda m=method: run_batch(make_estimator(m, structure), u, y)
    t = {key: value / n_updates for key, value in _median_times(jobs, args.repeats).items()}
    base = t[('naive', None)]
    rows = [('naive numpy RLS (baseline)', base, None)]
    rows += [(method, t[(method, 'update')], t[(method, 'batch')]) for method in METHODS]

    print(f'ARX({n},{n}), {structure.n_params} parameters, {args.samples} samples, '
          f'median of {args.repeats}')
    print(f'{"method":28s} {"update()/s":>11s} {"us/update":>10s} {"x baseline":>10s} '
          f'{"run_batch us":>13s} {"x baseline":>10s}')
    for name, t_up, t_batch in rows:
        line = f'{name:28s} {1.0 / t_up:11.0f} {t_up * 1e6:10.2f} {base / t_up:10.2f}'
        if t_batch is not None:
            line += f' {t_batch * 1e6:13.2f} {base / t_batch:10.2f}'
        print(line)
    print('x baseline > 1 means faster than the naive loop.')


if __name__ == '__main__':
    main()
