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

"""``servo-ident identify``: one recursive estimator over a record."""

from pathlib import Path

import numpy as np

from servo_ident.cli.options import (add_data_args, add_engine_arg, add_method_args,
                                     add_settle_arg, add_structure_args, add_test_args,
                                     check_test_args, engine_of, estimator_for,
                                     method_kwargs, structure_of)
from servo_ident.cli.output import plot, Progress, write_estimates, write_json
from servo_ident.cli.records import (error_test, fmt_theta, load_record, parse_range,
                                     require_samples, run_record, settle_updates,
                                     source_dict, theta_dict, validation_of, verdict_text)
from servo_ident.data_io import SampleRecord
from servo_ident.estimation import ArxStructure


def add_parser(verbs) -> None:
    """Add the verb to the sub-parsers ``verbs``."""
    p = verbs.add_parser(
        'identify', help='run a recursive estimator over a record',
        description='Run one recursive estimator over the samples [start, stop) of a record '
                    'and report the final estimate, the a-priori errors and their whiteness; '
                    'optionally validate the final estimate on another sample range.',
        epilog='estimates.csv columns: k, a1..a_na, b1..b_nb, lambda, error - one row per '
               'update; k is the sample index in the file (CSV data row from 0, or bag pair '
               'from 0) of the target y, lambda the forgetting factor computed at that '
               "sample, error the a-priori error y_k - z_k' theta_{k-1}. Example: "
               'servo-ident identify data.csv --u u --y p --na 3 --nb 2 --delay 0 --stop 512 '
               '--validate 512: --out estimates.csv --plot report.png --json summary.json')
    add_data_args(p)
    add_structure_args(p, 3, 3, 0)
    add_method_args(p)
    add_test_args(p)
    g = p.add_argument_group('output')
    add_settle_arg(g)
    g.add_argument('--validate', metavar='A:B',
                   help='validate the final estimate on the targets [A, B) of the file '
                        '(one-step and simulation RMS, FIT, residual tests); B may be empty '
                        'for the end of the record, e.g. --validate 512:')
    g.add_argument('--out', metavar='CSV', help='write the estimates, one row per update')
    g.add_argument('--plot', metavar='PNG', help='write a summary figure (theta-hat, '
                                                 'lambda, |e|, R(tau))')
    g.add_argument('--json', metavar='FILE', help='write a JSON summary')
    g.add_argument('--quiet', action='store_true', help='no progress bar, no text summary')
    add_engine_arg(g)
    p.set_defaults(func=run)


def run(args) -> int:
    """Run ``servo-ident identify``."""
    check_test_args(args)
    structure = structure_of(args)
    options = method_kwargs(args, [args.method])[args.method]
    est = estimator_for(args.method, structure, args, options, args.theta0)
    full, rec = load_record(args)
    require_samples(rec, structure)
    val_range = None if args.validate is None else parse_range(args.validate, len(full))
    progress = Progress(len(rec), f'{args.method}', args.quiet)
    try:
        k, theta, lam, error = run_record(est, rec, progress, engine_of(args))
    finally:
        progress.close()
    labels = structure.labels
    final = theta[-1]
    settle = settle_updates(args, structure)
    settled = error[settle:]
    err_test = error_test(settled, args)
    validation = None
    if val_range is not None:
        validation = validation_of(full, final, structure, *val_range, args)
    summary = {
        'command': 'identify',
        'data': source_dict(rec),
        'structure': structure.as_dict(),
        'labels': list(labels),
        'method': args.method,
        'options': est.options(),
        'n_updates': est.n_updates,
        'n_rejected': est.n_rejected,
        'n_bound': est.n_bound,
        'trace_P': est.trace,
        'theta': theta_dict(labels, final),
        'lambda_last': float(lam[-1]),
        'a_priori_error': {
            'settle_updates': settle,
            'rms': float(np.sqrt(np.mean(settled ** 2))) if settled.size else None,
            'whiteness': None if err_test is None else err_test.as_dict(),
        },
        'validation': None if validation is None else validation.as_dict(),
        'outputs': {'estimates': args.out, 'plot': args.plot, 'json': args.json},
    }
    if args.out:
        write_estimates(args.out, labels, k, theta, lam, error,
                        False if engine_of(args) == 'python' else None)
    if args.plot:
        from servo_ident import report
        run = report.Run(args.method, args.method, k, theta, lam, error)
        title = (f'{args.method.upper()} ARX(na={structure.na}, nb={structure.nb}, '
                 f'd={structure.d}) on {Path(rec.source).name}, {rec.y_name} from '
                 f'{rec.u_name}, samples {rec.offset}..{rec.offset + len(rec) - 1}')
        plot(report.plot_identification, run, labels, args.plot, max_lag=args.max_lag,
             threshold=args.whiteness_threshold, settle=settle, title=title)
    if args.json:
        write_json(args.json, summary)
    if not args.quiet:
        _print_identify(summary, rec, structure, err_test, validation)
    return 0


def _print_identify(summary: dict, rec: SampleRecord, structure: ArxStructure, err_test,
                    validation) -> None:
    s = structure
    labels = s.labels
    print(f'data        {rec.source}: {rec.y_name} from {rec.u_name}, samples '
          f'{rec.offset}..{rec.offset + len(rec) - 1} ({len(rec)})'
          + (f', {len(rec.segments)} segments' if len(rec.segments) > 1 else '')
          + (f', {rec.n_unmatched} unmatched messages dropped' if rec.n_unmatched else ''))
    opts = {k: v for k, v in summary['options'].items() if k != 'theta0' and v is not None}
    print(f'model       ARX(na={s.na}, nb={s.nb}, d={s.d}), theta = [{", ".join(labels)}], '
          f'first update at sample {rec.offset + s.first_update}')
    print(f'method      {summary["method"]}  '
          + '  '.join(f'{k}={v}' for k, v in opts.items()))
    print(f'updates     {summary["n_updates"]} (rejected {summary["n_rejected"]}, trace '
          f'bound {summary["n_bound"]}), trace(P) = {summary["trace_P"]:.4g}, last factor '
          f'{summary["lambda_last"]:.6g}')
    print(f'theta       {fmt_theta(labels, list(summary["theta"].values()))}')
    e = summary['a_priori_error']
    line = (f'a-priori e  after the first {e["settle_updates"]} updates: RMS '
            + ('-' if e['rms'] is None else f'{e["rms"]:.6g}'))
    if err_test is not None:
        line += f'; R(tau): {verdict_text(err_test)}'
    print(line)
    if validation is not None:
        print(f'validation  samples {validation.start}..{validation.stop - 1}: one-step RMS '
              f'{validation.rms_one_step:.6g} (FIT {validation.fit_one_step:.1f} %), '
              f'simulation RMS {validation.rms_simulation:.6g} (FIT '
              f'{validation.fit_simulation:.1f} %)')
        print(f'            residual R(tau): {verdict_text(validation.whiteness)}')
        print(f'            input-residual correlation: '
              f'{verdict_text(validation.independence, "uncorrelated", "correlated")}')
    written = [v for v in summary['outputs'].values() if v]
    if written:
        print(f'wrote       {", ".join(written)}')
