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
ARX order 2 against 3 on the simulated stand: when order-3 residuals are whiter.

The paper's Figs. 7-8 conclude that order 3 leaves whiter residuals than order 2. On the
stand with the default sensors, identified at the loop's 1 kHz, both orders leave nearly
every lag of R(tau) outside the 99 % bounds. ``python -m servo_ident.studies.orders --out
study_out/orders`` sweeps what the experiment can change:

* excitation: PRBS amplitude (+-0.02 .. +-0.2 of full command) and bit clock (5, 20 ms);
* the identifier's sample time: decimation by 1, 2, 5, 10 (every D-th position reading,
  the mean command over the D held samples - exact ZOH when D divides the PRBS clock);
* sensor noise: ideal (no position noise, 24-bit A/D), the default (5 um, 16 bit) and
  four times the default noise (20 um).

Per case two seeds, 20 s at 1 kHz, batch LS ARX(n, n), d = 0, on the first half,
validated on the second: % of R(tau) lags 1..25 outside the 99 % bounds, one-step RMS,
and the model error ``E`` (:func:`servo_ident.control.reduction.model_error`, RMS over
0.1-20 Hz of ``|G_id / G_lin - 1|``) against the plant's linearisation. The orders a
noise-free fit could reach are the reductions of the linearisation at each sample time
(:func:`servo_ident.control.reduction.reduce_to_arx`).
"""

import argparse
import itertools
import json
from pathlib import Path
import sys
from typing import Dict, List

from matplotlib.figure import Figure
import numpy as np

from servo_ident.control.reduction import model_error, reduce_to_arx
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.estimation.validation import arx_least_squares, compare_orders, validate_model
from servo_ident.plant.linearise import linearise
from servo_ident.plant.params import PlantParams
from servo_ident.report import plot_orders
from servo_ident.studies.experiment import decimate, prbs_record

N = 20000
AMPLITUDES = (0.02, 0.05, 0.1, 0.2)
CLOCKS = (0.005, 0.02)
DECIMATIONS = (1, 2, 5, 10)
SENSORS = {
    'ideal': {'position_noise': 0.0, 'adc_bits': 24},
    'default': {},
    'noise x4': {'position_noise': 2e-5},
}
SEEDS = (1, 2)
ORDERS = (2, 3)


def fit_case(u, y, T0: float, lin) -> Dict:
    """Return per order: % lags outside, one-step RMS and model error of the LS fit."""
    half = y.size // 2
    out = {}
    for n in ORDERS:
        s = ArxStructure(na=n, nb=n, d=0)
        theta = arx_least_squares(u, y, s, stop=half)
        val = validate_model(u, y, theta, s, start=half)
        out[n] = {'percent_outside': 100.0 * val.whiteness.fraction_outside,
                  'rms_one_step': val.rms_one_step,
                  'model_error': model_error(theta, s, T0, lin, n=100)}
    return out


def sweep(amplitudes=AMPLITUDES, clocks=CLOCKS, sensors=SENSORS, seeds=SEEDS,
          decimations=DECIMATIONS) -> List[Dict]:
    """Return one row per (amplitude, clock, sensors, seed, decimation)."""
    lin = linearise(PlantParams())
    rows = []
    for amp, clock, sname, seed in itertools.product(amplitudes, clocks, sensors, seeds):
        params = PlantParams().replace(**sensors[sname])
        rec = prbs_record(N, amplitude=amp, clock=clock, seed=seed, params=params)
        for dec in decimations:
            r = decimate(rec, dec)
            rows.append({'amplitude': amp, 'clock': clock, 'sensors': sname, 'seed': seed,
                         'decimation': dec, 'T0': r.T0,
                         'orders': fit_case(r.u, r.y, r.T0, lin)})
    return rows


def summarise(rows: List[Dict]) -> List[Dict]:
    """Average the seeds: one line per (amplitude, clock, sensors, decimation)."""
    keys = sorted({(r['amplitude'], r['clock'], r['sensors'], r['decimation']) for r in rows},
                  key=lambda k: (list(SENSORS).index(k[2]), k[0], k[1], k[3]))
    out = []
    for key in keys:
        group = [r for r in rows
                 if (r['amplitude'], r['clock'], r['sensors'], r['decimation']) == key]
        line = {'amplitude': key[0], 'clock': key[1], 'sensors': key[2],
                'decimation': key[3], 'seeds': len(group)}
        for n in ORDERS:
            for metric in ('percent_outside', 'rms_one_step', 'model_error'):
                line[f'{metric}_{n}'] = float(np.mean([g['orders'][n][metric]
                                                      for g in group]))
        # order 3 whiter than order 2 in every seed
        line['order3_whiter_all_seeds'] = all(
            g['orders'][3]['percent_outside'] < g['orders'][2]['percent_outside']
            for g in group)
        out.append(line)
    return out


def reductions(decimations=DECIMATIONS, orders=(1, 2, 3, 4)) -> List[Dict]:
    """Return the model error of the best ARX(n, n) of the linearisation per sample time."""
    lin = linearise(PlantParams())
    out = []
    for dec in decimations:
        T0 = 1e-3 * dec
        row = {'decimation': dec, 'T0': T0}
        for n in orders:
            s = ArxStructure(na=n, nb=n, d=0)
            row[f'E_{n}'] = model_error(reduce_to_arx(lin, s, T0), s, T0, lin)
        out.append(row)
    return out


def balanced_truncation_arx(lin, T0: float, keep: int = 2) -> tuple:
    """
    Return ``(theta, hankel_sv)``: ARX(keep + 1, keep + 1) of a balanced truncation.

    The integrator is split off (ordered real Schur form, decoupled with a Sylvester
    equation), the stable part is balanced with its Gramians and truncated to ``keep``
    states, the integrator is put back and the result ZOH-discretised at ``T0``; its
    transfer function is then exactly ARX. ``hankel_sv`` are the Hankel singular values of
    the stable part.
    """
    import control
    import scipy.linalg as sl
    a, b, c = lin.a, lin.b, lin.c
    tol = 1e-6 * float(np.max(np.abs(np.linalg.eigvals(a))))
    t, z, n1 = sl.schur(a, output='real', sort=lambda re, im: abs(complex(re, im)) < tol)
    x = sl.solve_sylvester(t[:n1, :n1], -t[n1:, n1:], -t[:n1, n1:])
    s = np.eye(a.shape[0])
    s[:n1, n1:] = x
    si = np.linalg.inv(s)
    at, bt, ct = si @ t @ s, si @ z.T @ b, c @ z @ s
    a2, b2, c2 = at[n1:, n1:], bt[n1:], ct[:, n1:]
    wc = sl.solve_continuous_lyapunov(a2, -b2 @ b2.T)
    wo = sl.solve_continuous_lyapunov(a2.T, -c2.T @ c2)
    lc = np.linalg.cholesky((wc + wc.T) / 2)
    lo = np.linalg.cholesky((wo + wo.T) / 2)
    u, sv, vt = np.linalg.svd(lo.T @ lc)
    scale = np.diag(sv[:keep] ** -0.5)
    left, right = scale @ u[:, :keep].T @ lo.T, lc @ vt[:keep].T @ scale
    ar = sl.block_diag(at[:n1, :n1], left @ a2 @ right)
    br = np.vstack([bt[:n1], left @ b2])
    cr = np.hstack([ct[:, :n1], c2 @ right])
    tf = control.c2d(control.ss2tf(control.ss(ar, br, cr, 0.0)), T0, 'zoh')
    num = np.asarray(tf.num[0][0], dtype=float).ravel()
    den = np.asarray(tf.den[0][0], dtype=float).ravel()
    num = np.concatenate([np.zeros(den.size - num.size), num]) / den[0]
    return np.concatenate([den[1:] / den[0], num[1:]]), sv


def reduction_methods(decimations=(1, 5)) -> List[Dict]:
    """
    Compare three ways to an ARX(3, 3) of the linearisation by their model error.

    Frequency fit (:func:`reduce_to_arx`), balanced truncation (:func:`balanced_truncation_arx`)
    and the least-squares ARX fit of the noise-free ZOH response to a +-1 PRBS
    (4000 samples, the time-domain equation error).
    """
    import control
    from servo_ident.control.reduction import sampled_plant
    lin = linearise(PlantParams())
    s = ArxStructure(na=3, nb=3, d=0)
    out = []
    for dec in decimations:
        T0 = 1e-3 * dec
        u = np.sign(np.random.default_rng(0).standard_normal(4000))
        y = np.asarray(control.forced_response(sampled_plant(lin, T0), U=u).outputs).ravel()
        bt, sv = balanced_truncation_arx(lin, T0)
        out.append({'T0': T0,
                    'frequency_fit': model_error(reduce_to_arx(lin, s, T0), s, T0, lin),
                    'balanced_truncation': model_error(bt, s, T0, lin),
                    'prbs_response_ls': model_error(arx_least_squares(u, y, s), s, T0, lin),
                    'hankel_sv': sv.tolist()})
    return out


def print_tables(summary: List[Dict], red: List[Dict], stream=sys.stdout) -> None:
    """Print the sweep and the reduction tables."""
    print('Batch LS ARX(n,n) on the stand, fit first 10 s, validate last 10 s '
          '(mean of the seeds)', file=stream)
    print(f'{"sensors":<9}{"amp":>5}{"clock":>6}{"D":>4}{"%out n=2":>9}{"%out n=3":>9}'
          f'{"3 whiter":>9}{"RMS2 um":>9}{"RMS3 um":>9}{"E2":>7}{"E3":>7}', file=stream)
    for r in summary:
        print(f'{r["sensors"]:<9}{r["amplitude"]:>5.2f}{1e3 * r["clock"]:>6.0f}'
              f'{r["decimation"]:>4}{r["percent_outside_2"]:>9.0f}{r["percent_outside_3"]:>9.0f}'
              f'{"yes" if r["order3_whiter_all_seeds"] else "no":>9}'
              f'{1e6 * r["rms_one_step_2"]:>9.2f}{1e6 * r["rms_one_step_3"]:>9.2f}'
              f'{r["model_error_2"]:>7.3f}{r["model_error_3"]:>7.3f}', file=stream)
    print('\nBest ARX(n,n) of the linearised plant (reduce_to_arx), model error over '
          '0.1-20 Hz', file=stream)
    print(f'{"T0 ms":>6}' + ''.join(f'{"n=" + k[2:]:>10}' for k in red[0] if k[:2] == 'E_'),
          file=stream)
    for r in red:
        print(f'{1e3 * r["T0"]:>6.0f}' + ''.join(f'{r[k]:>10.2e}' for k in r if k[:2] == 'E_'),
              file=stream)


def plot_sweep(summary: List[Dict], path: Path) -> None:
    """Plot % lags outside against decimation, n = 2 dashed and n = 3 solid."""
    fig = Figure(figsize=(13, 7.5), layout='constrained')
    axes = fig.subplots(len(CLOCKS), len(SENSORS), sharey=True, squeeze=False)
    for (i, clock), (j, sname) in itertools.product(enumerate(CLOCKS), enumerate(SENSORS)):
        ax = axes[i, j]
        for c, amp in enumerate(AMPLITUDES):
            sel = [r for r in summary if r['clock'] == clock and r['sensors'] == sname
                   and r['amplitude'] == amp]
            d = [r['decimation'] for r in sel]
            ax.plot(d, [r['percent_outside_2'] for r in sel], '--o', color=f'C{c}',
                    markersize=3, linewidth=1.0)
            ax.plot(d, [r['percent_outside_3'] for r in sel], '-s', color=f'C{c}',
                    markersize=3, linewidth=1.4, label=f'PRBS +-{amp:g}')
        ax.axhline(5.0, color='C3', linestyle=':', linewidth=1.0)
        ax.set_xscale('log')
        ax.set_xticks(DECIMATIONS, [f'{d} ms' for d in DECIMATIONS])
        ax.set_title(f'{sname} sensors, PRBS bit {1e3 * clock:g} ms', fontsize=10, loc='left')
        ax.grid(True, alpha=0.3)
        if j == 0:
            ax.set_ylabel('% of R(tau) lags outside 99 %')
        if i == len(CLOCKS) - 1:
            ax.set_xlabel('identifier sample time (decimation of the 1 kHz loop)')
    axes[0, 0].legend(fontsize=8, title='n = 3 solid, n = 2 dashed', title_fontsize=8)
    fig.suptitle('Whiteness of the validation residuals, ARX(2,2) against ARX(3,3) '
                 '(5 % dotted: the "white" verdict)', fontsize=11)
    fig.savefig(path, dpi=120)


def main(argv=None) -> int:
    """Run the study; print the tables and write results.json and the figures."""
    ap = argparse.ArgumentParser(prog='python -m servo_ident.studies.orders',
                                 description=__doc__.split('\n\n')[0])
    ap.add_argument('--out', default='study_out/orders', help='output directory')
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = sweep()
    summary = summarise(rows)
    red = reductions()
    print_tables(summary, red)
    methods = reduction_methods()
    print('\nARX(3,3) of the linearisation three ways, model error over 0.1-20 Hz:')
    for m in methods:
        print(f'  T0 = {1e3 * m["T0"]:g} ms: frequency fit {m["frequency_fit"]:.4f}, '
              f'balanced truncation {m["balanced_truncation"]:.4f}, LS fit of the PRBS '
              f'response {m["prbs_response_ls"]:.4f}; Hankel singular values of the stable '
              'part ' + ', '.join(f'{v:.3g}' for v in m['hankel_sv']))
    plot_sweep(summary, out / 'whiteness_sweep.png')
    figs = {}
    for name, (amp, dec) in {'orders_1ms_default': (0.05, 1),
                             'orders_5ms_default': (0.05, 5)}.items():
        rec = decimate(prbs_record(N, amplitude=amp, clock=0.005, seed=1), dec)
        recs = compare_orders(rec.u, rec.y, rec.y.size // 2, orders=(1, 2, 3, 4))
        plot_orders(recs, out / f'{name}.png',
                    title=f'Stand, default sensors, PRBS +-{amp:g} / 5 ms, identified every '
                          f'{dec} ms: batch LS ARX(n, n), residuals on the last 10 s')
        figs[name] = [{'n': r.order, 'percent_outside':
                       100.0 * r.validation.whiteness.fraction_outside,
                       'rms_one_step': r.validation.rms_one_step, 'aic': r.aic}
                      for r in recs]
    (out / 'results.json').write_text(json.dumps(
        {'summary': summary, 'per_seed': rows, 'reductions': red,
         'reduction_methods': methods, 'figures': figs},
        indent=1, default=str))
    print(f'\nFigs. 7-8 at 1 ms and 5 ms (seed 1, +-0.05): {json.dumps(figs)}')
    print(f'written to {out}/')
    return 0


if __name__ == '__main__':
    sys.exit(main())
