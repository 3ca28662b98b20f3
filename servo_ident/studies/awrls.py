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
AWRLS settings against RLS and WRLS: where adaptive directional forgetting earns its place.

``python -m servo_ident.studies.awrls --out study_out/awrls`` runs every setting of
:data:`SETTINGS` on

1. the measured record (docs/estimators.md; ARX(3, 2), d = 0, recursive run over samples
   0..511, the estimate at sample 511 validated on 512..1023 as the ``paper`` report does):
   one-step RMS, % of residual autocorrelation lags 1..25 outside the 99 % bounds, mean
   factor;
2. the simulated stand, open-loop PRBS (+-0.05, 5 ms bits), 40 s with a jump at 20 s
   (mass 100 -> 300 kg, supply 10 -> 4 MPa), identified as ARX(3, 3) every 5 ms (the
   decimation ``python -m servo_ident.studies.orders`` shows is needed for a model that is
   not noise-dominated; the held PRBS bit makes it an exact ZOH at 5 ms). The estimate at
   the end of each half is validated on a fresh record of that half's plant (other noise
   and PRBS seeds).

Re-convergence, defined. The model error of an estimate ``theta_k`` is
``E(k) = model_error(theta_k)`` against the linearisation of the plant in force at ``k``
(:func:`servo_ident.control.reduction.model_error`: RMS over 0.1-20 Hz of
``|G_k / G_lin - 1|``). Its settled value is ``E_LS2``, the error of the batch
least-squares fit of the post-jump half: the best those data support (friction and
sensor noise keep it above 0). The re-convergence time ``t_rc`` is the time from the
jump after which ``E(k) - E_LS2`` stays at or below ``X = 0.1`` to the end of the run
(``inf``: not within the 20 s); ``t_in`` is the first time it gets there. ``E(k)`` is
evaluated every 10 updates (50 ms).

A third run shows the paper's Fig. 5 behaviour: strong PRBS, then 4 s of weak excitation
(+-0.002), then strong again.
"""

import argparse
import json
import math
from pathlib import Path
import sys
from typing import Dict, List, Sequence

from matplotlib.figure import Figure
import numpy as np

from servo_ident.control.reduction import arx_response, band_grid, frequency_response
from servo_ident.estimation.presets import preset_options
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.estimation.validation import arx_least_squares, validate_model
from servo_ident.plant.linearise import linearise
from servo_ident.studies.experiment import (decimate, load_hydraulic, prbs_record,
                                            run_recursive, settle_time)

DATA_STRUCTURE = ArxStructure(na=3, nb=2, d=0)
SIM_STRUCTURE = ArxStructure(na=3, nb=3, d=0)
SPLIT = 512
DECIMATION = 5
N_HALF = 20000
N_VAL = 10000
JUMP = {'mass': 300.0, 'supply_pressure': 4e6}
THRESHOLD = 0.1
EVERY = 10

SETTINGS = (
    ('rls lam=1', 'rls', {}),
    ('rls lam=0.999', 'rls', {'lam': 0.999}),
    ('rls lam=0.995', 'rls', {'lam': 0.995}),
    ('rls lam=0.99', 'rls', {'lam': 0.99}),
    ('rls lam=0.98', 'rls', {'lam': 0.98}),
    ('wrls paper', 'wrls', {}),
    ('wrls lam0=0.999', 'wrls', {'lam0': 0.999}),
    ('awrls paper', 'awrls', preset_options('awrls', 'paper')),
    ('awrls kulhavy', 'awrls', {'adf_formula': 'kulhavy'}),
    ('awrls current', 'awrls', {'adf_order': 'current'}),
    ('awrls rho=0.1', 'awrls', {'rho': 0.1}),
    ('awrls rho=0.01', 'awrls', {'rho': 0.01}),
    ('awrls phi_min=0.9', 'awrls', {'phi_min': 0.9}),
    ('awrls phi_min=0.98', 'awrls', {'phi_min': 0.98}),
    ('awrls phi_min=0.99', 'awrls', {'phi_min': 0.99}),
    ('awrls phi_min=0.995', 'awrls', {'phi_min': 0.995}),
    ('awrls phi_min=0.998', 'awrls', {'phi_min': 0.998}),
    ('awrls phi_min=0.999', 'awrls', {'phi_min': 0.999}),
    ('awrls phi_min=0.995 p0=1e3', 'awrls', {'phi_min': 0.995, 'p0': 1e3}),
    ('awrls tracking', 'awrls', preset_options('awrls', 'tracking')),
)
"""``(label, method, options)`` of every setting compared."""


def _val(val) -> Dict:
    return {'rms_one_step': val.rms_one_step,
            'percent_outside': 100.0 * val.whiteness.fraction_outside}


def measured_data_rows(settings: Sequence = SETTINGS) -> List[Dict]:
    """Return one row per setting on the measured record (samples 0..511 -> 512..1023)."""
    u, y = load_hydraulic()
    rows = []
    ls = arx_least_squares(u, y, DATA_STRUCTURE, stop=SPLIT)
    rows.append({'label': 'batch LS (reference)', 'method': 'ls',
                 **_val(validate_model(u, y, ls, DATA_STRUCTURE, start=SPLIT)),
                 'mean_factor': None})
    for label, method, opts in settings:
        tr = run_recursive(method, opts, DATA_STRUCTURE, u, y, stop=SPLIT)
        val = validate_model(u, y, tr.theta[-1], DATA_STRUCTURE, start=SPLIT)
        rows.append({'label': label, 'method': method, **_val(val),
                     'mean_factor': float(np.mean(tr.lam)), 'theta_at_511': tr.theta[-1].tolist()})
    return rows


def simulated_records(seed: int = 1) -> Dict:
    """Return the training record with the jump and the two validation records (decimated)."""
    from servo_ident.plant.params import PlantParams
    train = prbs_record(2 * N_HALF, seed=seed, changes={N_HALF: JUMP})
    val1 = prbs_record(N_VAL, seed=seed + 10)
    val2 = prbs_record(N_VAL, seed=seed + 20, params=PlantParams().replace(**JUMP))
    return {name: decimate(rec, DECIMATION)
            for name, rec in (('train', train), ('val1', val1), ('val2', val2))}


class _Oracle:
    """Relative response error (model_error, 0.1-20 Hz) against one linearised plant."""

    def __init__(self, params, T0: float):
        self.omega = band_grid(n=100)
        self.T0 = T0
        self.g = frequency_response(linearise(params), T0, self.omega)

    def __call__(self, theta) -> float:
        g_id = arx_response(theta, SIM_STRUCTURE, self.T0, self.omega)
        return float(np.sqrt(np.mean(np.abs(g_id / self.g - 1.0) ** 2)))


def simulated_rows(records: Dict, settings: Sequence = SETTINGS) -> tuple:
    """Return ``(rows, curves)``: metrics per setting and the E(k) curves for the figure."""
    from servo_ident.plant.params import PlantParams
    tr_rec, v1, v2 = records['train'], records['val1'], records['val2']
    u, y, T = tr_rec.u, tr_rec.y, tr_rec.T0
    s = SIM_STRUCTURE
    jump = N_HALF // DECIMATION
    oracle = (_Oracle(PlantParams(), T), _Oracle(PlantParams().replace(**JUMP), T))
    ls1 = arx_least_squares(u, y, s, stop=jump)
    ls2 = arx_least_squares(u, y, s, start=jump + s.first_update)
    e_ls = (oracle[0](ls1), oracle[1](ls2))
    rows = [{'label': 'batch LS of each half (reference)', 'method': 'ls',
             'val1': _val(validate_model(v1.u, v1.y, ls1, s)),
             'val2': _val(validate_model(v2.u, v2.y, ls2, s)),
             'E_end_1': e_ls[0], 'E_end_2': e_ls[1], 'reconverge_s': None,
             'first_entry_s': None, 'mean_factor': None}]
    curves = {'E_ls': e_ls}
    t_jump = jump * T
    for label, method, opts in settings:
        tr = run_recursive(method, opts, s, u, y)
        idx = np.arange(0, tr.k.size, EVERY)
        t = tr.k[idx] * T
        e = np.array([oracle[0](tr.theta[i]) if tr.k[i] < jump else oracle[1](tr.theta[i])
                      for i in idx])
        excess = e - e_ls[1]
        end1 = int(np.searchsorted(tr.k, jump)) - 1
        entered = np.nonzero((t >= t_jump) & (excess <= THRESHOLD))[0]
        late1 = (t >= t_jump - 5.0) & (t < t_jump)
        rows.append({
            'label': label, 'method': method,
            'val1': _val(validate_model(v1.u, v1.y, tr.theta[end1], s)),
            'val2': _val(validate_model(v2.u, v2.y, tr.theta[-1], s)),
            'E_end_1': oracle[0](tr.theta[end1]), 'E_end_2': oracle[1](tr.theta[-1]),
            'E_median_last5s_1': float(np.median(e[late1])),
            'E_median_last5s_2': float(np.median(e[t >= 2 * t_jump - 5.0])),
            'reconverge_s': settle_time(t, excess, t_jump, THRESHOLD),
            'first_entry_s': float(t[entered[0]] - t_jump) if entered.size else math.inf,
            'mean_factor': float(np.mean(tr.lam)),
            'n_bound': tr.n_bound,
        })
        curves[label] = (t, e, tr.k * T, tr.lam)
    return rows, curves


def weak_excitation_run(settings: Sequence) -> Dict:
    """
    Return the factor trajectories of a strong / weak / strong PRBS run (Fig. 5).

    Each setting runs twice: on the position as measured and on its deviation from the
    first reading (the operating point), which removes the 0.1 m offset from the regressor.
    """
    rec = decimate(prbs_record(12000, seed=5, amplitude_at=[(4000, 0.002), (8000, 0.05)]),
                   DECIMATION)
    out = {'T0': rec.T0, 'u': rec.u}
    for label, method, opts in settings:
        for name, y in (('position', rec.y), ('deviation', rec.y - rec.y[0])):
            tr = run_recursive(method, opts, SIM_STRUCTURE, rec.u, y)
            out[f'{label}, {name}'] = (tr.k * rec.T0, tr.lam, tr.xi, tr.trace)
    return out


def _fmt(x, spec='.3g') -> str:
    if x is None:
        return '-'
    if isinstance(x, float) and math.isinf(x):
        return 'inf'
    return format(x, spec)


def print_tables(data_rows: List[Dict], sim_rows: List[Dict], stream=sys.stdout) -> None:
    """Print the two tables of the study."""
    w = max(len(r['label']) for r in data_rows + sim_rows) + 2
    print('Measured record, ARX(3,2): fit 0..511, validate 512..1023', file=stream)
    print(f'{"setting":<{w}}{"1-step RMS":>11}{"% lags out":>11}{"mean factor":>12}',
          file=stream)
    for r in data_rows:
        print(f'{r["label"]:<{w}}{r["rms_one_step"]:>11.4f}{r["percent_outside"]:>11.0f}'
              f'{_fmt(r["mean_factor"], ".4f"):>12}', file=stream)
    print(f'\nSimulated stand, ARX(3,3) at {DECIMATION} ms, PRBS +-0.05 / 5 ms, jump at '
          f'{N_HALF // 1000} s (mass 100->300 kg, supply 10->4 MPa); 1-step RMS in um on '
          'fresh validation records; E = model_error to the linearised plant', file=stream)
    print(f'{"setting":<{w}}{"v1 RMS":>8}{"%out":>5}{"v2 RMS":>8}{"%out":>5}{"E end1":>8}'
          f'{"E end2":>8}{"t_rc s":>8}{"t_in s":>8}{"mean fac":>9}', file=stream)
    for r in sim_rows:
        v1, v2 = r['val1'], r['val2']
        print(f'{r["label"]:<{w}}{1e6 * v1["rms_one_step"]:>8.2f}{v1["percent_outside"]:>5.0f}'
              f'{1e6 * v2["rms_one_step"]:>8.2f}{v2["percent_outside"]:>5.0f}'
              f'{r["E_end_1"]:>8.3f}{r["E_end_2"]:>8.3f}'
              f'{_fmt(r["reconverge_s"], ".2f"):>8}{_fmt(r["first_entry_s"], ".2f"):>8}'
              f'{_fmt(r["mean_factor"], ".4f"):>9}', file=stream)


def candidates(data_rows: List[Dict], sim_rows: List[Dict]) -> List[str]:
    """
    Return the AWRLS settings that validate at least as well as RLS and re-converge faster.

    "As well": one-step RMS at most 1 % above RLS (lambda = 1) on the measured record and
    on both simulated validation records; "faster": a re-convergence time below RLS's.
    """
    dref = next(r for r in data_rows if r['label'] == 'rls lam=1')
    sref = next(r for r in sim_rows if r['label'] == 'rls lam=1')
    out = []
    for d, s in zip(data_rows[1:], sim_rows[1:]):
        if d['method'] != 'awrls':
            continue
        ok = (d['rms_one_step'] <= 1.01 * dref['rms_one_step']
              and s['val1']['rms_one_step'] <= 1.01 * sref['val1']['rms_one_step']
              and s['val2']['rms_one_step'] <= 1.01 * sref['val2']['rms_one_step']
              and s['reconverge_s'] < sref['reconverge_s'])
        if ok:
            out.append(d['label'])
    return out


def plot_jump(curves: Dict, labels: Sequence[str], path: Path) -> None:
    """Plot E(k) across the jump for the chosen settings (log axis)."""
    fig = Figure(figsize=(11, 5.5), layout='constrained')
    ax = fig.subplots()
    for label in labels:
        t, e, _, _ = curves[label]
        ax.semilogy(t, e, linewidth=1.0, label=label)
    ax.axhline(curves['E_ls'][1], color='k', linestyle='-.', linewidth=1.0,
               label='E of the batch LS fit of the second half')
    ax.axvline(N_HALF * 1e-3, color='k', linestyle=':', linewidth=1.0)
    ax.axhline(curves['E_ls'][1] + THRESHOLD, color='C3', linestyle='--', linewidth=1.0,
               label=f're-convergence threshold E_LS2 + X, X = {THRESHOLD}')
    ax.set_ylim(0.02, 5.0)
    ax.set_xlabel(f'time [s] (jump at {N_HALF // 1000} s: mass 100 -> 300 kg, '
                  'supply 10 -> 4 MPa)')
    ax.set_ylabel('E = RMS |G_k / G_lin - 1|, 0.1-20 Hz')
    ax.legend(fontsize=8, ncol=2)
    ax.grid(True, which='both', alpha=0.3)
    fig.suptitle('Model error of theta_k against the linearisation of the plant in force',
                 fontsize=11)
    fig.savefig(path, dpi=120)


def plot_fig5(weak: Dict, data_phi: Dict, path: Path) -> None:
    """Plot the AWRLS factor under strong / weak / strong excitation and on the data."""
    labels = [k for k in weak if k not in ('T0', 'u') and not k.startswith('rls')]
    fig = Figure(figsize=(11, 2.3 * (len(labels) + 2)), layout='constrained')
    axes = fig.subplots(len(labels) + 2, 1, squeeze=False)[:, 0]
    t_u = np.arange(weak['u'].size) * weak['T0']
    axes[0].plot(t_u, weak['u'], linewidth=0.5, color='0.3')
    axes[0].set_ylabel('command u')
    axes[0].set_title(f'stand: PRBS +-0.05, weak +-0.002 from 4 s to 8 s, identified every '
                      f'{DECIMATION} ms', fontsize=10, loc='left')
    for ax, label in zip(axes[1:], labels):
        t, lam = weak[label][:2]
        ax.plot(t, lam, linewidth=0.6)
        ax.set_ylabel('phi')
        weak_mean = float(np.mean(lam[(t > 5.0) & (t < 8.0)]))
        strong_mean = float(np.mean(lam[(t > 1.0) & (t < 4.0)]))
        ax.set_title(f'{label}: mean phi {strong_mean:.3f} (strong, 1-4 s), '
                     f'{weak_mean:.3f} (weak, 5-8 s)', fontsize=10, loc='left')
        ax.axvspan(4.0, 8.0, color='0.9', zorder=0)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel('time [s]')
    ax = axes[-1]
    for label, (k, lam) in data_phi.items():
        ax.plot(k, lam, linewidth=0.7, label=label)
    ax.set_ylabel('phi')
    ax.set_xlabel('sample k (measured record)        |        upper panels: time [s]')
    ax.set_title('measured record, samples 0..1023', fontsize=10, loc='left')
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.suptitle('AWRLS factor phi (paper Fig. 5): it rises towards 1 only when the '
                 'regressor brings little new information', fontsize=11)
    fig.savefig(path, dpi=120)


def _segment_means(t, v) -> Dict:
    return {'strong_1_4s': float(np.mean(v[(t > 1) & (t < 4)])),
            'weak_5_8s': float(np.mean(v[(t > 5) & (t < 8)])),
            'strong_9_12s': float(np.mean(v[t > 9]))}


def aggregate(per_seed: List[List[Dict]]) -> List[Dict]:
    """Return one row per setting over the seeds: means, and medians of the times."""
    rows = []
    for group in zip(*per_seed):
        first = group[0]
        row = {'label': first['label'], 'method': first['method'], 'seeds': len(group)}
        for half in ('val1', 'val2'):
            row[half] = {key: float(np.mean([g[half][key] for g in group]))
                         for key in first[half]}
        for key in ('E_end_1', 'E_end_2', 'mean_factor'):
            vals = [g[key] for g in group]
            row[key] = None if vals[0] is None else float(np.mean(vals))
        for key in ('reconverge_s', 'first_entry_s'):
            vals = [g[key] for g in group]
            row[key] = None if vals[0] is None else float(np.median(vals))
            row[key + '_per_seed'] = vals
        rows.append(row)
    return rows


def main(argv=None) -> int:
    """Run the study; print the tables and write results.json and the figures."""
    ap = argparse.ArgumentParser(prog='python -m servo_ident.studies.awrls',
                                 description=__doc__.split('\n\n')[0])
    ap.add_argument('--out', default='study_out/awrls', help='output directory')
    ap.add_argument('--seeds', type=int, nargs='+', default=[1, 2, 3],
                    help='seeds of the simulated runs (default 1 2 3)')
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data_rows = measured_data_rows()
    per_seed, curves = [], None
    for seed in args.seeds:
        rows, c = simulated_rows(simulated_records(seed))
        per_seed.append(rows)
        curves = curves or c
    sim_rows = aggregate(per_seed)
    print_tables(data_rows, sim_rows)
    print(f'(simulated: means over seeds {args.seeds}; t_rc, t_in: medians)')
    good = candidates(data_rows, sim_rows)
    print('\nAWRLS settings that validate at least as well as RLS (lambda = 1) and '
          f're-converge faster: {", ".join(good) or "none"}')
    plot_jump(curves, ['rls lam=1', 'rls lam=0.995', 'wrls paper', 'awrls paper',
                       'awrls rho=0.1', 'awrls phi_min=0.9', 'awrls tracking'],
              out / 'jump_model_error.png')
    fig5_settings = [s for s in SETTINGS if s[0] in ('awrls paper', 'awrls rho=0.1',
                                                     'awrls tracking')]
    weak = weak_excitation_run(fig5_settings + [s for s in SETTINGS
                                                if s[0] in ('rls lam=1', 'rls lam=0.995')])
    u, y = load_hydraulic()
    data_phi = {}
    for label, method, opts in fig5_settings:
        tr = run_recursive(method, opts, DATA_STRUCTURE, u, y)
        data_phi[label] = (tr.k, tr.lam)
    plot_fig5(weak, data_phi, out / 'fig5_phi.png')
    fig5 = {}
    for label, (t, lam, xi, trace) in ((k, v) for k, v in weak.items()
                                       if k not in ('T0', 'u')):
        at4, at8 = (float(trace[np.searchsorted(t, x) - 1]) for x in (4.0, 8.0))
        fig5[label] = {'phi': _segment_means(t, lam), 'xi': _segment_means(t, xi),
                       'trace_growth_weak': at8 / at4}
    print("\nFig. 5 check, means of the factor and of xi = z' P z per segment "
          '(strong 1-4 s / weak 5-8 s / strong 9-12 s), and trace(P) at 8 s / at 4 s:')
    for label, v in fig5.items():
        print(f'  {label:<28} factor ' + ' / '.join(f'{x:.4f}' for x in v['phi'].values())
              + '   xi ' + ' / '.join(f'{x:.3g}' for x in v['xi'].values())
              + f'   trace growth {v["trace_growth_weak"]:.3g}')
    result = {'measured_record': data_rows, 'simulated_stand': sim_rows,
              'simulated_stand_per_seed': per_seed, 'candidates': good, 'fig5': fig5,
              'definitions': {'threshold_X': THRESHOLD, 'decimation': DECIMATION,
                              'structure_data': DATA_STRUCTURE.as_dict(),
                              'structure_sim': SIM_STRUCTURE.as_dict(), 'jump': JUMP,
                              'seeds': args.seeds}}
    (out / 'results.json').write_text(json.dumps(_plain(result), indent=1))
    print(f'written to {out}/')
    return 0


def _plain(x):
    """Return ``x`` with non-finite floats as None (JSON has no inf), recursively."""
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


if __name__ == '__main__':
    sys.exit(main())
