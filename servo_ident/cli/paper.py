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

"""``servo-ident paper`` (alias ``report``): the seed paper's analysis into a directory."""

from pathlib import Path

import numpy as np

from servo_ident.cli.options import (add_data_args, add_engine_arg, add_method_args,
                                     add_settle_arg, add_structure_args, add_test_args,
                                     check_test_args, CliError, engine_of, estimator_for,
                                     int_at_least, method_kwargs, structure_of)
from servo_ident.cli.output import plot, Progress, write_estimates, write_json
from servo_ident.cli.records import (compare, error_test, load_record, orders_table,
                                     require_samples, run_record, settle_updates,
                                     shift_rows, source_dict, split_index, theta_dict,
                                     validation_of)
from servo_ident.estimation import METHODS
from servo_ident.estimation.validation import arx_least_squares


def add_parser(verbs) -> None:
    """Add the verb to the sub-parsers ``verbs``."""
    p = verbs.add_parser(
        'paper', aliases=['report'],
        help="reproduce the paper's analysis into a report directory",
        description="The paper's analysis of a record: RLS, WRLS and AWRLS run over "
                    '[start, stop) and overlaid (theta-hat, lambda, |e| and R(tau): Figs. 3-8), '
                    'the batch LS fit on [start, split) as reference, validation of every '
                    'estimate on [split, stop) (one-step and simulation RMS, whiteness), and '
                    'the order comparison n = 1..N. Writes figures, estimates_<method>.csv '
                    'and summary.json into --out-dir. The defaults fit the shared hydraulic '
                    'data set (u = valve opening, p = oil pressure, ARX(3,2) with b1 z^-1).')
    add_data_args(p, defaults=('u', 'p'))
    add_structure_args(p, 3, 2, 0)
    add_method_args(p, several=True)
    g = p.add_argument_group('report')
    g.add_argument('--split', type=int_at_least(1), metavar='K',
                   help='first validation sample (file index; default: middle of the range)')
    g.add_argument('--max-order', type=int_at_least(1), default=4, metavar='N',
                   help='order comparison n = 1..N (default 4)')
    g.add_argument('--out-dir', required=True, metavar='DIR',
                   help='directory for the report (created if missing)')
    g.add_argument('--quiet', action='store_true', help='no progress bar, no text summary')
    add_settle_arg(g)
    add_engine_arg(g)
    add_test_args(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """Run ``servo-ident paper`` (the seed paper's analysis into --out-dir)."""
    from servo_ident import report
    check_test_args(args)
    structure = structure_of(args)
    methods = [m.strip() for m in args.methods.split(',') if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if not methods or unknown:
        raise CliError(f'--methods: unknown method {unknown[0] if unknown else "(none)"!r} '
                       f'(choose from {", ".join(METHODS)})', 2)
    options = method_kwargs(args, methods)
    estimators = {m: estimator_for(m, structure, args, options[m]) for m in methods}
    full, rec = load_record(args)
    require_samples(rec, structure)
    split = split_index(args, rec)
    lo, hi = rec.offset, rec.offset + len(rec)
    out = Path(args.out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CliError(f'cannot create {str(out)!r}: {err.strerror}', 1) from None
    labels = structure.labels
    settle = settle_updates(args, structure)
    try:
        theta_ls = arx_least_squares(rec.u, rec.y, structure, stop=split - lo)
    except ValueError as err:
        raise CliError(f'batch LS on [{lo}, {split}) failed: {err}', 1) from None
    ls_val = validation_of(full, theta_ls, structure, split, hi, args)
    runs, results = [], {}
    for method, est in estimators.items():
        progress = Progress(len(rec), method, args.quiet)
        try:
            k, theta, lam, error = run_record(est, rec, progress, engine_of(args))
        finally:
            progress.close()
        write_estimates(out / f'estimates_{method}.csv', labels, k, theta, lam, error)
        runs.append(report.Run(method.upper(), method, k, theta, lam, error))
        at_split = theta[np.flatnonzero(k < split)[-1]]
        val = validation_of(full, at_split, structure, split, hi, args)
        later = k >= split
        early = (k < split) & (np.arange(k.size) >= settle)
        results[method] = {
            'options': est.options(),
            'theta_at_split': theta_dict(labels, at_split),
            'theta_final': theta_dict(labels, theta[-1]),
            'validation': val.as_dict(),
            'a_priori_error': {
                'settle_updates': settle,
                'rms_estimation': (float(np.sqrt(np.mean(error[early] ** 2)))
                                   if early.any() else None),
                'rms_validation': (float(np.sqrt(np.mean(error[later] ** 2)))
                                   if later.any() else None),
                'whiteness_validation': (None if error_test(error[later], args) is None
                                         else error_test(error[later], args).as_dict()),
            },
            'lambda': {'last': float(lam[-1]), 'min': float(np.min(lam)),
                       'mean': float(np.mean(lam))},
            'n_updates': est.n_updates, 'n_rejected': est.n_rejected, 'n_bound': est.n_bound,
            'estimates_csv': f'estimates_{method}.csv',
            '_val': val,
            '_theta': theta[-1],
        }
    rows = compare(args, rec, split, range(1, args.max_order + 1))
    name = Path(rec.source).name
    model = f'ARX(na={structure.na}, nb={structure.nb}, d={structure.d})'
    files = {
        'theta': 'theta.png', 'lambda': 'lambda.png', 'errors': 'errors.png',
        'validation': 'validation.png', 'orders': 'orders.png', 'bode': 'bode.png',
    }
    plot(report.plot_theta, runs, labels, out / files['theta'], reference=theta_ls,
         split=split, title=f'theta-hat of {model}, {rec.y_name} from {rec.u_name}, {name} '
                            f'(paper Figs. 3-4)')
    plot(report.plot_lambda, runs, out / files['lambda'], split=split,
         title=f'Forgetting factor per update, {model}, {name} (paper Fig. 5)')
    plot(report.plot_errors, runs, out / files['errors'], max_lag=args.max_lag,
         threshold=args.whiteness_threshold, from_k=split, split=split,
         title=f'A-priori error |e| and R(tau) on the validation samples k >= {split}, '
               f'{model}, {name} (paper Figs. 7-8)')
    plot(report.plot_validation, np.arange(split, hi), ls_val.y, ls_val.one_step,
         ls_val.simulation, out / files['validation'], y_label=rec.y_name,
         title=f'Batch LS {model} fitted on samples {lo}..{split - 1}, validated on '
               f'{split}..{hi - 1} ({name})')
    plot(report.plot_orders, rows, out / files['orders'],
         title=f'Order comparison on {name}: batch LS ARX(n, n, d={args.delay}) on samples '
               f'{lo}..{split - 1}, residuals on {split}..{hi - 1} (paper Figs. 7-8)')
    plot(report.plot_bode, [('batch LS', theta_ls)] + [
        (f'{m.upper()} (final)', results[m]['_theta']) for m in methods],
        structure.na, structure.nb, structure.d, out / files['bode'],
        title=f'Bode plot of the identified {model}, {name}')
    summary = {
        'command': 'paper',
        'data': source_dict(rec),
        'structure': structure.as_dict(),
        'labels': list(labels),
        'estimation_samples': [lo, split],
        'validation_samples': [split, hi],
        'batch_ls': {'theta': theta_dict(labels, theta_ls), 'validation': ls_val.as_dict()},
        'methods': {m: {k: v for k, v in r.items() if not k.startswith('_')}
                    for m, r in results.items()},
        'orders': shift_rows(rows, lo),
        'files': dict(files, **{f'estimates_{m}': f'estimates_{m}.csv' for m in methods},
                      summary='summary.json'),
    }
    write_json(out / 'summary.json', summary)
    if not args.quiet:
        _print_paper(rec, structure, split, theta_ls, ls_val, results, rows, out)
    return 0


def _print_paper(rec, structure, split, theta_ls, ls_val, results, rows, out) -> None:
    lo, hi = rec.offset, rec.offset + len(rec)
    labels = structure.labels
    print(f'{rec.source}: {rec.y_name} from {rec.u_name}, ARX(na={structure.na}, '
          f'nb={structure.nb}, d={structure.d}); estimation samples {lo}..{split - 1}, '
          f'validation {split}..{hi - 1}')
    print(f'{"estimate":<16} ' + ' '.join(f'{lab:>10}' for lab in labels)
          + f' {"RMS 1-step":>10} {"RMS sim":>9}  residuals')
    entries = [('batch LS', theta_ls, ls_val)]
    entries += [(f'{m} at k={split - 1}', list(r['theta_at_split'].values()), r['_val'])
                for m, r in results.items()]
    for name, theta, val in entries:
        print(f'{name:<16} ' + ' '.join(f'{v:10.6f}' for v in theta)
              + f' {val.rms_one_step:10.4f} {val.rms_simulation:9.4f}  '
              + ('white' if val.whiteness.passed else 'NOT white')
              + f' ({100 * val.whiteness.fraction_outside:.0f} % of lags outside)')
    print()
    print(orders_table(rows))
    print(f'\nreport written to {out}/')
