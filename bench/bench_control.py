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
Per-cycle cost of the MIAC's control path: retune + guard + PID step (docs/tuning.md, cost).

Each cycle gets a fresh ``theta`` (the cylinder's ARX(3) at 1 ms, perturbed by 1e-4
relative noise as an on-line estimate is), runs :meth:`Supervisor.step` (model checks, the
rule, the closed-loop pole guard, the rate limit) and one :class:`IncrementalPid` step with
the decided controller. Reported in microseconds: median and 99th percentile per rule, the
supervisor and the PID step separately, in wall-clock time, and the total also in the thread's
CPU time (on a shared machine the wall-clock p99 mostly shows other processes taking the
CPU); then python-control's loop (``tf``, ``feedback``, ``poles``) and ``stability_margins``
on the same model, the calls the per-cycle path avoids.

Run: ``.venv/bin/python bench/bench_control.py [--cycles N]``.
"""

import argparse
import math
import time
import warnings

import control
import numpy as np

from servo_ident.control.design import Design
from servo_ident.control.model import ArxModel
from servo_ident.control.pid import IncrementalPid
from servo_ident.control.supervision import Health, Supervisor, SupervisorConfig
from servo_ident.control.tuning import RULES
from servo_ident.estimation.regressor import ArxStructure

T0 = 1e-3


def model_of(G, Ts):
    """Return the ArxModel of the ZOH discretisation of the continuous ``G``."""
    Gd = control.c2d(G, Ts, 'zoh')
    num = np.trim_zeros(np.array(Gd.num[0][0], dtype=float), 'f')
    den = np.array(Gd.den[0][0], dtype=float)
    return ArxModel(np.r_[den[1:], num] / den[0], den.size - 1, num.size, 0, Ts)


def cylinder():
    """Return the ARX(3) of the integrator + 59 Hz resonance (docs/plant.md) at 1 ms."""
    w = 2 * math.pi * 59.0
    return model_of(control.tf([0.4 * w * w], [1.0, 0.1 * w, w * w, 0.0]), T0)


def stable_second_order():
    """Return a well damped stable second-order ARX(2) at 1 ms (for Dahlin)."""
    wn = 2 * math.pi * 10.0
    return model_of(control.tf([wn * wn], [1.0, 1.4 * wn, wn * wn]), T0)


def percentiles(samples_ns):
    us = np.asarray(samples_ns, dtype=float) * 1e-3
    return float(np.median(us)), float(np.percentile(us, 99))


def bench_rule(rule, model, cycles, rng):
    """Return (accepted count, supervisor, PID, total wall and total CPU times in ns)."""
    safe = Design.from_gains(5.0, 0.0, 0.0, T0, rule='safe')
    s = model.structure
    sup = Supervisor(ArxStructure(s.na, s.nb, s.d), T0, safe,
                     SupervisorConfig(rule=rule, trust_cycles=1))
    pid = IncrementalPid.from_design(safe)
    health = Health(excitation=1.0, trace_p=1.0)
    thetas = model.theta * (1.0 + 1e-4 * rng.standard_normal((cycles + 200, model.theta.size)))
    meas = 1e-3 * rng.standard_normal(cycles + 200)
    t_sup, t_pid, t_all, t_cpu = [], [], [], []
    accepted = 0
    pid_design = safe
    clock = time.perf_counter_ns
    cpu = time.thread_time_ns
    for k in range(cycles + 200):
        c0 = cpu()
        t0 = clock()
        decision = sup.step(thetas[k], health)
        t1 = clock()
        if decision.design is not pid_design:
            pid.set_design(decision.design)
        pid.step(0.0, meas[k])
        t2 = clock()
        c1 = cpu()
        pid_design = decision.design
        if k >= 200:
            t_sup.append(t1 - t0)
            t_pid.append(t2 - t1)
            t_all.append(t2 - t0)
            t_cpu.append(c1 - c0)
            accepted += decision.accepted
    return accepted, t_sup, t_pid, t_all, t_cpu


def bench_python_control(model, repeats):
    """Return (loop-poles times, stability-margin times) in ns for python-control."""
    d = RULES['pole_placement'](model)
    n = max(model.bd.size, model.a.size)
    r = np.convolve([1.0, -1.0], d.r)
    m = max(r.size, len(d.q))
    t_loop, t_margin = [], []
    clock = time.perf_counter_ns
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        for _ in range(repeats):
            t0 = clock()
            G = control.tf(np.r_[model.bd, np.zeros(n - model.bd.size)],
                           np.r_[model.a, np.zeros(n - model.a.size)], T0)
            C = control.tf(np.r_[d.q, np.zeros(m - len(d.q))], np.r_[r, np.zeros(m - r.size)],
                           T0)
            control.feedback(G * C, 1).poles()
            t1 = clock()
            control.stability_margins(G)
            t2 = clock()
            t_loop.append(t1 - t0)
            t_margin.append(t2 - t1)
    return t_loop, t_margin


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--cycles', type=int, default=5000)
    parser.add_argument('--repeats', type=int, default=50)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(2026)
    cyl = cylinder()
    cases = [(rule, cyl, 'cylinder ARX(3)') for rule in RULES]
    cases.append(('dahlin', stable_second_order(), 'stable ARX(2)'))
    print(f'per-cycle cost over {args.cycles} cycles, microseconds (T0 = 1 ms = 1000 us)')
    header = (f'{"rule":26s} {"model":16s} {"accepted":>8s} {"sup med":>8s} {"sup p99":>8s} '
              f'{"pid med":>8s} {"total med":>9s} {"total p99":>9s} {"cpu med":>8s} '
              f'{"cpu p99":>8s}')
    print(header)
    print('-' * len(header))
    for rule, model, label in cases:
        acc, t_sup, t_pid, t_all, t_cpu = bench_rule(rule, model, args.cycles, rng)
        s_med, s_99 = percentiles(t_sup)
        p_med, _ = percentiles(t_pid)
        a_med, a_99 = percentiles(t_all)
        c_med, c_99 = percentiles(t_cpu)
        print(f'{rule:26s} {label:16s} {acc / args.cycles:8.0%} {s_med:8.1f} {s_99:8.1f} '
              f'{p_med:8.1f} {a_med:9.1f} {a_99:9.1f} {c_med:8.1f} {c_99:8.1f}')
    t_loop, t_margin = bench_python_control(cyl, args.repeats)
    l_med, l_99 = percentiles(t_loop)
    m_med, m_99 = percentiles(t_margin)
    print()
    print(f'python-control reference over {args.repeats} calls, microseconds')
    print(f'{"tf + feedback + poles":38s} median {l_med:9.1f}  p99 {l_99:9.1f}')
    print(f'{"stability_margins":38s} median {m_med:9.1f}  p99 {m_99:9.1f}')


if __name__ == '__main__':
    main()
