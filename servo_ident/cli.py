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
The ``servo-ident`` command: offline ARX identification of recorded servo data.

Verbs:

* ``identify DATA`` - run one recursive estimator over a record; write the estimates
  (``--out``), a summary figure (``--plot``) and a JSON summary (``--json``);
* ``orders DATA`` - fit ARX(n, n, d), n = 1..N, by batch least squares on an estimation part
  and compare them on a validation part (table and figure);
* ``paper DATA --out-dir DIR`` (alias ``report``) - the seed paper's analysis in one go:
  RLS, WRLS and AWRLS overlaid, the batch LS reference, validation and the order comparison,
  written as figures, CSV files and ``summary.json``;
* ``demo`` - the closed-loop MIAC demo on the simulated stand (:mod:`servo_ident.demo`);
* ``watch`` - a live terminal view of the running nodes (:mod:`servo_ident.watch`).

DATA is a CSV file with a header row or a rosbag2 recording (see :mod:`servo_ident.data_io`).
Exit status: 0 on success, 1 for bad or unreadable data (or an output that cannot be
written), 2 for an invalid command line. Errors are one line on stderr, without traceback.
"""

import argparse
import csv
import io
import json
import math
import os
from pathlib import Path
import sys
from typing import Optional, Sequence

import numpy as np

from servo_ident import demo, watch_view
from servo_ident.data_io import load_samples, SampleRecord
from servo_ident.estimation import (ArxStructure, make_estimator, method_options, METHODS,
                                    run_batch)
from servo_ident.estimation.batch import ENGINE_ENV, ENGINES, select_engine
from servo_ident.estimation.validation import (arx_least_squares, autocorrelation,
                                               compare_orders, DEFAULT_MAX_LAG,
                                               DEFAULT_THRESHOLD, validate_model)

PROG = 'servo-ident'
PROGRESS_MIN_SAMPLES = 20000
"""Records at least this long get a progress bar (on a terminal, unless --quiet)."""
FAST_WRITE_MIN_ROWS = 20000
"""Estimates files at least this long are written by the compiled writer (unless
--engine python)."""

# command-line flag -> estimator option (make_estimator keyword)
METHOD_FLAGS = {
    'lam': '--lam', 'lam0': '--lam0', 'lam_init': '--lam-init', 'rho': '--rho',
    'adf_order': '--adf-order', 'adf_formula': '--adf-formula', 'q': '--q', 'r2': '--r2',
    'gamma': '--gamma', 'window': '--window',
}
PAPER_METHODS = ('rls', 'wrls', 'awrls')


class CliError(Exception):
    """A user-facing error: one line on stderr and an exit status."""

    def __init__(self, message: str, status: int = 1):
        super().__init__(message)
        self.status = status


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors become a CliError (one line, exit status 2)."""

    def error(self, message: str):
        """Raise a usage error instead of printing the usage and exiting."""
        raise CliError(f'{message} (see {self.prog} --help)', 2)


def _int_at_least(low: int):
    """Return an argparse type for integers >= low."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'expected an integer, got {text!r}') from None
        if value < low:
            raise argparse.ArgumentTypeError(f'must be an integer >= {low}, got {value}')
        return value
    return parse


def _real(text: str) -> float:
    """Parse a finite real number (argparse type)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'expected a finite number, got {text!r}')
    return value


def _real_list(text: str) -> list:
    """Parse a comma-separated list of finite numbers (argparse type)."""
    values = []
    for cell in text.split(','):
        try:
            values.append(_real(cell.strip()))
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(
                f'expected comma-separated numbers, {cell.strip()!r} is not one') from None
    return values


def _orders_list(text: str) -> list:
    """Parse a comma list of orders >= 1 (argparse type)."""
    parse = _int_at_least(1)
    return [parse(cell.strip()) for cell in text.split(',')]


def _add_data_args(p: argparse.ArgumentParser, defaults: Optional[tuple] = None) -> None:
    """Add DATA, --u, --y, --start, --stop."""
    p.add_argument('data', metavar='DATA',
                   help='CSV file with a header row, or a rosbag2 recording (bag directory, '
                        '.mcap or sqlite3 .db3 file)')
    need = defaults is None
    u_default, y_default = defaults or (None, None)
    p.add_argument('--u', metavar='COL', required=need, default=u_default,
                   help='input signal: CSV column name, or for a bag TOPIC[:FIELD] such as '
                        '/servo/applied_command:position[0] (FIELD defaults to data for '
                        'std_msgs and position[0] for JointState)'
                        + ('' if need else f' (default: {u_default})'))
    p.add_argument('--y', metavar='COL', required=need, default=y_default,
                   help='output signal, same form as --u, e.g. /servo/joint_states or a CSV '
                        'column' + ('' if need else f' (default: {y_default})'))
    p.add_argument('--start', type=_int_at_least(0), metavar='K',
                   help='first sample to use (sample index in the file: CSV data row from 0, '
                        'or bag (u, y) pair from 0; default 0)')
    p.add_argument('--stop', type=_int_at_least(1), metavar='K',
                   help='one past the last sample to use: the range is [start, stop) '
                        '(default: end of the record)')


def _add_structure_args(p: argparse.ArgumentParser, na: int, nb: int, d: int,
                        orders_only: bool = False) -> None:
    """Add --order / --na / --nb / --delay."""
    g = p.add_argument_group('model structure (ARX, docs/estimators.md section 1)')
    if orders_only:
        g.add_argument('--delay', type=_int_at_least(0), default=d, metavar='D',
                       help='extra input delay d in samples, on top of the one of b1 z^-1 '
                            f'(MATLAB nk = d + 1; default {d})')
        return
    g.add_argument('--order', type=_int_at_least(1), metavar='N',
                   help='set na = nb = N')
    g.add_argument('--na', type=_int_at_least(1), metavar='NA',
                   help=f'number of a coefficients (overrides --order; default {na})')
    g.add_argument('--nb', type=_int_at_least(1), metavar='NB',
                   help=f'number of b coefficients (overrides --order; default {nb})')
    g.add_argument('--delay', type=_int_at_least(0), default=d, metavar='D',
                   help='extra input delay d in samples on top of the one of b1 z^-1, so '
                        "MATLAB's nk = d + 1: ARX(3,2,1) in MATLAB notation is --na 3 --nb 2 "
                        f'--delay 0 (default {d})')
    p.set_defaults(default_na=na, default_nb=nb)


def _add_method_args(p: argparse.ArgumentParser, several: bool = False) -> None:
    """Add the estimator choice and its options."""
    g = p.add_argument_group("estimator (options left out take the method's defaults)")
    if several:
        g.add_argument('--methods', default=','.join(PAPER_METHODS), metavar='M1,M2',
                       help=f'comma list of methods to overlay, from {", ".join(METHODS)} '
                            f'(default {",".join(PAPER_METHODS)})')
    else:
        g.add_argument('--method', choices=METHODS, default='rls',
                       help="rls: constant lambda; wrls: the paper's lambda_t schedule; "
                            'awrls: adaptive directional forgetting (paper eq. 6); kalman: '
                            'random-walk Kalman filter; ngrad: normalised gradient; window: '
                            'finite-window least squares (default rls)')
    g.add_argument('--lam', type=_real, help='rls: forgetting factor in (0, 1] (default 1.0)')
    g.add_argument('--lam0', type=_real, help='wrls: lambda0 of lambda_t = lambda0 '
                                              'lambda_{t-1} + 1 - lambda0 (default 0.99)')
    g.add_argument('--lam-init', type=_real, help='wrls: lambda_init (default 0.95)')
    g.add_argument('--rho', type=_real, help='awrls: rho (default 0.99)')
    g.add_argument('--adf-order', choices=('delayed', 'current'),
                   help="awrls: order of the factor computation (default delayed, the paper's)")
    g.add_argument('--adf-formula', choices=('book', 'kulhavy'),
                   help='awrls: factor formula (default book)')
    g.add_argument('--q', type=_real, help='kalman: random-walk variance (default 1e-6)')
    g.add_argument('--r2', type=_real, help='kalman: measurement noise variance (default 1.0)')
    g.add_argument('--gamma', type=_real, help='ngrad: step size (default 0.5)')
    g.add_argument('--window', type=_int_at_least(1), help='window: samples (default 200)')
    g.add_argument('--p0', type=_real, default=1e6,
                   help='initial covariance P0 = p0 I, > 0 (default 1e6)')
    g.add_argument('--trace-max', type=_real, metavar='T',
                   help='bound on trace(P): scale P down when it exceeds T (default none)')
    if not several:
        g.add_argument('--theta0', type=_real_list, metavar='A1,..,B1,..',
                       help='initial estimate [a1..a_na, b1..b_nb] as a comma list (default '
                            'zeros); start negative values with =, e.g. --theta0=-1.6,0.5')


def _add_test_args(p: argparse.ArgumentParser) -> None:
    """Add the residual-test options."""
    g = p.add_argument_group('residual tests')
    g.add_argument('--max-lag', type=_int_at_least(1), default=DEFAULT_MAX_LAG,
                   help=f'lags of R(tau) (default {DEFAULT_MAX_LAG})')
    g.add_argument('--whiteness-threshold', type=_real, default=DEFAULT_THRESHOLD,
                   metavar='F',
                   help='largest fraction of lags outside the 99 %% bounds +-2.58/sqrt(N) '
                        f'that still counts as white (default {DEFAULT_THRESHOLD})')


def _add_settle_arg(g) -> None:
    """Add --settle (start-up updates left out of the a-priori error statistics)."""
    g.add_argument('--settle', type=_int_at_least(0), metavar='N',
                   help='leave the first N updates (the start-up transient) out of the '
                        'a-priori error RMS and R(tau) (default 10 x the number of parameters)')


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``servo-ident``."""
    parser = _Parser(
        prog=PROG,
        description="Offline ARX identification of a hydraulic servo drive (RLS, the paper's "
                    'WRLS and AWRLS, Kalman, normalised gradient, window LS) on recorded data.',
        epilog='Exit status: 0 ok, 1 bad or unreadable data, 2 invalid command line. '
               'Run "servo-ident VERB --help" for the options of a verb.')
    verbs = parser.add_subparsers(dest='verb', metavar='VERB', parser_class=_Parser)
    verbs.required = True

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
    _add_data_args(p)
    _add_structure_args(p, 3, 3, 0)
    _add_method_args(p)
    _add_test_args(p)
    g = p.add_argument_group('output')
    _add_settle_arg(g)
    g.add_argument('--validate', metavar='A:B',
                   help='validate the final estimate on the targets [A, B) of the file '
                        '(one-step and simulation RMS, FIT, residual tests); B may be empty '
                        'for the end of the record, e.g. --validate 512:')
    g.add_argument('--out', metavar='CSV', help='write the estimates, one row per update')
    g.add_argument('--plot', metavar='PNG', help='write a summary figure (theta-hat, '
                                                 'lambda, |e|, R(tau))')
    g.add_argument('--json', metavar='FILE', help='write a JSON summary')
    g.add_argument('--quiet', action='store_true', help='no progress bar, no text summary')
    _add_engine_arg(g)
    p.set_defaults(func=cmd_identify)

    p = verbs.add_parser(
        'orders', help='compare model orders n = 1..N',
        description='Fit ARX(n, n, d) for each order by batch least squares on the samples '
                    '[start, split) and validate on [split, stop): one-step RMS, simulation '
                    'RMS, FIT, AIC, FPE and the residual whiteness verdict per order.')
    _add_data_args(p)
    _add_structure_args(p, 0, 0, 0, orders_only=True)
    g = p.add_argument_group('orders')
    g.add_argument('--max-order', type=_int_at_least(1), default=4, metavar='N',
                   help='compare n = 1..N (default 4)')
    g.add_argument('--orders', type=_orders_list, metavar='N1,N2',
                   help='explicit comma list of orders (overrides --max-order)')
    g.add_argument('--split', type=_int_at_least(1), metavar='K',
                   help='first validation sample (file index; default: middle of the range)')
    _add_test_args(p)
    g = p.add_argument_group('output')
    g.add_argument('--plot', metavar='PNG', help='write the comparison figure')
    g.add_argument('--json', metavar='FILE', help='write the table as JSON')
    p.set_defaults(func=cmd_orders)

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
    _add_data_args(p, defaults=('u', 'p'))
    _add_structure_args(p, 3, 2, 0)
    _add_method_args(p, several=True)
    g = p.add_argument_group('report')
    g.add_argument('--split', type=_int_at_least(1), metavar='K',
                   help='first validation sample (file index; default: middle of the range)')
    g.add_argument('--max-order', type=_int_at_least(1), default=4, metavar='N',
                   help='order comparison n = 1..N (default 4)')
    g.add_argument('--out-dir', required=True, metavar='DIR',
                   help='directory for the report (created if missing)')
    g.add_argument('--quiet', action='store_true', help='no progress bar, no text summary')
    _add_settle_arg(g)
    _add_engine_arg(g)
    _add_test_args(p)
    p.set_defaults(func=cmd_paper)

    p = verbs.add_parser(
        'demo', help='closed-loop demo: plant + identifier + MIAC, then a fixed PID',
        description='Run the simulated stand, the identifier and the MIAC in lockstep with a '
                    'plant change half-way, then the same scenario with a fixed PID designed '
                    'once from the nominal model; write figures and summary.json.')
    demo.add_arguments(p)
    p.set_defaults(func=demo.run_cli)

    p = verbs.add_parser(
        'watch', help='live terminal view of theta-hat, gains, tracking and health',
        description='Subscribe to the running nodes and show theta-hat, lambda, the errors, '
                    'the MIAC gains and decision, the plant state, /diagnostics and the rate '
                    'of every topic, refreshed in place; Ctrl-C quits.')
    watch_view.add_arguments(p)
    p.set_defaults(func=cmd_watch)
    return parser


# ---------------------------------------------------------------------------- helpers

def _structure(args) -> ArxStructure:
    """Return the ARX structure from --order/--na/--nb/--delay."""
    na = args.na or args.order or args.default_na
    nb = args.nb or args.order or args.default_nb
    return ArxStructure(na=na, nb=nb, d=args.delay)


def _method_kwargs(args, methods: Sequence[str]) -> dict:
    """Return ``{method: options}`` from the flags given, refusing flags no method takes."""
    given = {name: getattr(args, name) for name in METHOD_FLAGS
             if getattr(args, name) is not None}
    per_method = {}
    for method in methods:
        try:
            accepted = method_options(method)
        except ValueError as err:
            raise CliError(str(err), 2) from None
        per_method[method] = {k: v for k, v in given.items() if k in accepted}
    for name in given:
        if not any(name in opts for opts in per_method.values()):
            owners = [m for m in METHODS if _accepts(m, name)]
            raise CliError(f'{METHOD_FLAGS[name]} does not apply to --method '
                           f'{"/".join(methods)} (it is an option of {", ".join(owners)})', 2)
    return per_method


def _accepts(method: str, name: str) -> bool:
    """Return True if ``method`` is implemented and takes the option ``name``."""
    try:
        return name in method_options(method)
    except ValueError:
        return False


def _estimator(method: str, structure: ArxStructure, args, options: dict, theta0=None):
    """Build an estimator, turning a refused option value into a usage error."""
    if theta0 is not None and len(theta0) != structure.n_params:
        raise CliError(f'--theta0 has {len(theta0)} values, the model needs '
                       f'{structure.n_params} ({", ".join(structure.labels)})', 2)
    try:
        return make_estimator(method, structure, p0=args.p0, theta0=theta0,
                              trace_max=args.trace_max, **options)
    except ValueError as err:
        raise CliError(f'invalid estimator setting for {method}: {err}', 2) from None


def _check_test_args(args) -> None:
    """Refuse a whiteness threshold outside [0, 1)."""
    if not 0.0 <= args.whiteness_threshold < 1.0:
        raise CliError(f'--whiteness-threshold must be in [0, 1), got '
                       f'{args.whiteness_threshold}', 2)


def _add_engine_arg(g) -> None:
    """Add --engine (reference Python or the compiled loops; same results)."""
    g.add_argument('--engine', choices=ENGINES,
                   help='python: the reference implementation throughout; compiled: the '
                        'numba loop, CSV reader and writer (same results, 50-100x faster); auto: '
                        'compiled for long records (default: $SERVO_IDENT_ENGINE or auto)')


def _engine(args) -> str:
    """Return --engine, else $SERVO_IDENT_ENGINE, else auto."""
    engine = getattr(args, 'engine', None) or os.environ.get(ENGINE_ENV) or 'auto'
    if engine not in ENGINES:
        raise CliError(f'{ENGINE_ENV}={engine!r} is not one of {", ".join(ENGINES)}', 2)
    return engine


def _load(args) -> tuple:
    """Load the record and select [start, stop); return (full record, selection)."""
    fast = {'python': False, 'compiled': True}.get(_engine(args))
    try:
        full = load_samples(args.data, args.u, args.y, fast)
        return full, full.select(args.start, args.stop)
    except ValueError as err:
        raise CliError(str(err), 1) from None


def _require_samples(rec: SampleRecord, structure: ArxStructure) -> None:
    """Refuse a range too short for the model order."""
    need = structure.first_update + structure.n_params
    longest = max(np.diff(list(rec.segments) + [len(rec)]))
    if longest < need:
        s = structure
        raise CliError(
            f'too few samples for the order: {len(rec)} samples in [{rec.offset}, '
            f'{rec.offset + len(rec)}), ARX(na={s.na}, nb={s.nb}, d={s.d}) needs at least '
            f'{need} contiguous samples (first update at sample {s.first_update}, then '
            f'{s.n_params} updates for {s.n_params} parameters)', 1)


class _Progress:
    """A tqdm progress bar on stderr for long records (off when not a terminal or quiet)."""

    def __init__(self, total: int, desc: str, quiet: bool):
        self.shown = not (quiet or total < PROGRESS_MIN_SAMPLES or not sys.stderr.isatty())
        self.bar = None
        if self.shown:
            from tqdm import tqdm
            self.bar = tqdm(total=total, desc=desc, unit='sample', unit_scale=True,
                            file=sys.stderr, leave=False, dynamic_ncols=True)
        self.base = 0

    def callback(self, n_done: int) -> None:
        """Receive run_batch's progress (samples done in the current segment)."""
        if self.bar is not None:
            self.bar.update(self.base + n_done - self.bar.n)

    def close(self) -> None:
        """Remove the bar."""
        if self.bar is not None:
            self.bar.close()


def run_record(est, rec: SampleRecord, progress: Optional[_Progress] = None,
               engine: Optional[str] = None) -> tuple:
    """
    Run ``est`` over a record, restarting the regressor history at each segment start.

    Return ``(k, theta, lam, error)`` with ``k`` the sample index in the source file
    (``rec.offset`` plus the estimator's sample index). On a single-segment record this is
    exactly ``run_batch(est, rec.u, rec.y)`` with ``k`` shifted by the offset. ``engine``
    (see ``run_batch``) is chosen once for the whole record.
    """
    try:
        engine = select_engine(est, len(rec), engine)
    except ValueError as err:
        raise CliError(f'--engine: {err}', 2) from None
    callback = progress.callback if progress is not None and progress.shown else None
    bounds = list(rec.segments) + [len(rec)]
    parts = []
    for i, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        if i:
            est.restart_history()
        if progress is not None:
            progress.base = a
        parts.append(run_batch(est, rec.u[a:b], rec.y[a:b], progress=callback, engine=engine))
    if len(parts) == 1:
        p = parts[0]
        return p.k + rec.offset, p.theta, p.lam, p.error
    k = np.concatenate([p.k for p in parts]) + rec.offset
    theta = np.concatenate([p.theta for p in parts])
    lam = np.concatenate([p.lam for p in parts])
    error = np.concatenate([p.error for p in parts])
    return k, theta, lam, error


def write_estimates(path: str | Path, labels: Sequence[str], k, theta, lam, error,
                    fast: Optional[bool] = None) -> None:
    """
    Write ``k, a1..a_na, b1..b_nb, lambda, error`` rows with round-trip precision.

    The numbers are ``repr`` (CSV as ``csv.writer`` writes it). ``fast`` (default: for
    :data:`FAST_WRITE_MIN_ROWS` rows and more) formats them with the compiled writer of
    :mod:`servo_ident.fast_csv`, which gives the same bytes about ten times faster.
    """
    if fast is None:
        fast = len(k) >= FAST_WRITE_MIN_ROWS
    try:
        if fast:
            _write_estimates_fast(path, labels, k, theta, lam, error)
            return
        with open(path, 'w', newline='') as stream:
            writer = csv.writer(stream)
            writer.writerow(['k', *labels, 'lambda', 'error'])
            for row in zip(k.tolist(), theta.tolist(), lam.tolist(), error.tolist()):
                writer.writerow([row[0], *map(repr, row[1]), repr(row[2]), repr(row[3])])
    except OSError as err:
        raise CliError(f'cannot write {str(path)!r}: {err.strerror}', 1) from None


def _write_estimates_fast(path, labels, k, theta, lam, error, rows: int = 1 << 16) -> None:
    """Write the estimates file with ``fast_csv.write_rows``, ``rows`` rows at a time."""
    from servo_ident.fast_csv import write_rows
    header = io.StringIO()
    csv.writer(header).writerow(['k', *labels, 'lambda', 'error'])
    with open(path, 'wb') as stream:
        stream.write(header.getvalue().encode())
        for a in range(0, len(k), rows):
            b = a + rows
            write_rows(stream, k[a:b], np.column_stack((theta[a:b], lam[a:b], error[a:b])))


def _write_json(path: str | Path, data: dict) -> None:
    """Write a JSON document (no NaN/inf: they become null)."""
    try:
        Path(path).write_text(json.dumps(_clean(data), indent=2) + '\n')
    except OSError as err:
        raise CliError(f'cannot write {str(path)!r}: {err.strerror}', 1) from None


def _clean(obj):
    """Return obj with numpy scalars as Python numbers and non-finite floats as None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def _plot(func, *args, **kwargs) -> None:
    """Call a report function, turning an unwritable path into a data/output error."""
    try:
        func(*args, **kwargs)
    except OSError as err:
        raise CliError(f'cannot write figure: {err}', 1) from None


def _parse_range(text: str, n: int) -> tuple:
    """Parse ``A:B`` (B optional) into a validated [A, B) inside [0, n]."""
    left, sep, right = text.partition(':')
    try:
        if not sep:
            raise ValueError(text)
        a = int(left)
        b = int(right) if right.strip() else n
    except ValueError:
        raise CliError(f'--validate expects A:B sample indices (e.g. 512: or 512:1024), got '
                       f'{text!r}', 2) from None
    if not 0 <= a < b <= n:
        raise CliError(f'--validate {text}: need 0 <= A < B <= {n} (samples in the file)', 2)
    return a, b


def _theta_dict(labels: Sequence[str], theta) -> dict:
    return {lab: float(v) for lab, v in zip(labels, theta)}


def _fmt_theta(labels: Sequence[str], theta) -> str:
    return '  '.join(f'{lab} = {v:+.6f}' for lab, v in zip(labels, theta))


def _verdict_text(test, good: str = 'white', bad: str = 'NOT white') -> str:
    d = test.as_dict()
    return (f'{d["n_outside"]} of {d["n_tested"]} lags outside +-{test.bound:.3f} -> '
            f'{good if test.passed else bad}')


def _source_dict(rec: SampleRecord) -> dict:
    return {'path': rec.source, 'u': rec.u_name, 'y': rec.y_name,
            'samples': [rec.offset, rec.offset + len(rec)], 'n_samples': len(rec),
            'segments': len(rec.segments), 'n_unmatched': rec.n_unmatched,
            'notes': list(rec.notes)}


def _settle(args, structure: ArxStructure) -> int:
    """Return the number of start-up updates left out of the error statistics."""
    return 10 * structure.n_params if args.settle is None else args.settle


def _error_test(error, args) -> Optional[object]:
    """Return the whiteness test of the a-priori errors, or None if too short."""
    lag = args.max_lag
    if error.size <= lag or not np.any(error):
        return None
    return autocorrelation(error, max_lag=lag, threshold=args.whiteness_threshold)


def _validation(full: SampleRecord, theta, structure: ArxStructure, a: int, b: int, args):
    """Validate theta on [a, b) of the full record, as a CliError on failure."""
    try:
        return validate_model(full.u, full.y, theta, structure, a - full.offset,
                              b - full.offset, args.max_lag, args.whiteness_threshold)
    except ValueError as err:
        raise CliError(f'cannot validate on [{a}, {b}): {err}', 1) from None


# ---------------------------------------------------------------------------- identify

def cmd_identify(args) -> int:
    """Run ``servo-ident identify``."""
    _check_test_args(args)
    structure = _structure(args)
    options = _method_kwargs(args, [args.method])[args.method]
    est = _estimator(args.method, structure, args, options, args.theta0)
    full, rec = _load(args)
    _require_samples(rec, structure)
    val_range = None if args.validate is None else _parse_range(args.validate, len(full))
    progress = _Progress(len(rec), f'{args.method}', args.quiet)
    try:
        k, theta, lam, error = run_record(est, rec, progress, _engine(args))
    finally:
        progress.close()
    labels = structure.labels
    final = theta[-1]
    settle = _settle(args, structure)
    settled = error[settle:]
    err_test = _error_test(settled, args)
    validation = None
    if val_range is not None:
        validation = _validation(full, final, structure, *val_range, args)
    summary = {
        'command': 'identify',
        'data': _source_dict(rec),
        'structure': structure.as_dict(),
        'labels': list(labels),
        'method': args.method,
        'options': est.options(),
        'n_updates': est.n_updates,
        'n_rejected': est.n_rejected,
        'n_bound': est.n_bound,
        'trace_P': est.trace,
        'theta': _theta_dict(labels, final),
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
                        False if _engine(args) == 'python' else None)
    if args.plot:
        from servo_ident import report
        run = report.Run(args.method, args.method, k, theta, lam, error)
        title = (f'{args.method.upper()} ARX(na={structure.na}, nb={structure.nb}, '
                 f'd={structure.d}) on {Path(rec.source).name}, {rec.y_name} from '
                 f'{rec.u_name}, samples {rec.offset}..{rec.offset + len(rec) - 1}')
        _plot(report.plot_identification, run, labels, args.plot, max_lag=args.max_lag,
              threshold=args.whiteness_threshold, settle=settle, title=title)
    if args.json:
        _write_json(args.json, summary)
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
    print(f'theta       {_fmt_theta(labels, list(summary["theta"].values()))}')
    e = summary['a_priori_error']
    line = (f'a-priori e  after the first {e["settle_updates"]} updates: RMS '
            + ('-' if e['rms'] is None else f'{e["rms"]:.6g}'))
    if err_test is not None:
        line += f'; R(tau): {_verdict_text(err_test)}'
    print(line)
    if validation is not None:
        print(f'validation  samples {validation.start}..{validation.stop - 1}: one-step RMS '
              f'{validation.rms_one_step:.6g} (FIT {validation.fit_one_step:.1f} %), '
              f'simulation RMS {validation.rms_simulation:.6g} (FIT '
              f'{validation.fit_simulation:.1f} %)')
        print(f'            residual R(tau): {_verdict_text(validation.whiteness)}')
        print(f'            input-residual correlation: '
              f'{_verdict_text(validation.independence, "uncorrelated", "correlated")}')
    written = [v for v in summary['outputs'].values() if v]
    if written:
        print(f'wrote       {", ".join(written)}')


# ---------------------------------------------------------------------------- orders

def _split(args, rec: SampleRecord) -> int:
    """Return the validated split index (file index)."""
    lo, hi = rec.offset, rec.offset + len(rec)
    split = args.split if args.split is not None else lo + len(rec) // 2
    if not lo < split < hi:
        raise CliError(f'--split {split} must lie inside the samples ({lo}, {hi})', 2)
    return split


def _orders_table(rows) -> str:
    head = (f'{"n":>3} {"params":>6} {"RMS est":>9} {"RMS val":>9} {"RMS sim":>9} '
            f'{"FIT sim %":>9} {"AIC":>10} {"FPE":>10} {"R(tau) out":>10}  verdict')
    lines = [head]
    for r in rows:
        v = r.validation
        w = v.whiteness.as_dict()
        sim = f'{v.rms_simulation:9.4f}' if math.isfinite(v.rms_simulation) else f'{"inf":>9}'
        fit = f'{v.fit_simulation:9.1f}' if math.isfinite(v.fit_simulation) else f'{"-inf":>9}'
        lines.append(f'{r.order:>3} {r.structure.n_params:>6} {r.rms_estimation:9.4f} '
                     f'{v.rms_one_step:9.4f} {sim} {fit} {r.aic:10.1f} {r.fpe:10.4g} '
                     f'{w["n_outside"]:>4} of {w["n_tested"]:<3}  '
                     f'{"white" if v.whiteness.passed else "NOT white"}')
    return '\n'.join(lines)


def _compare(args, rec: SampleRecord, split: int, orders: Sequence[int]):
    """Run compare_orders on the selection, as a CliError on failure."""
    try:
        return compare_orders(rec.u, rec.y, split - rec.offset, orders, d=args.delay,
                              max_lag=args.max_lag, threshold=args.whiteness_threshold)
    except ValueError as err:
        raise CliError(f'order comparison failed: {err}', 1) from None


def _shift(rows, offset: int) -> list:
    """Return the rows' JSON dicts with sample ranges as file indices."""
    out = []
    for r in rows:
        d = r.as_dict()
        d['validation']['samples'] = [r.validation.start + offset, r.validation.stop + offset]
        out.append(d)
    return out


def cmd_orders(args) -> int:
    """Run ``servo-ident orders``."""
    _check_test_args(args)
    orders = args.orders or list(range(1, args.max_order + 1))
    full, rec = _load(args)
    split = _split(args, rec)
    rows = _compare(args, rec, split, orders)
    print(f'{rec.source}: {rec.y_name} from {rec.u_name}; batch LS ARX(n, n, d={args.delay}) '
          f'on samples {rec.offset}..{split - 1}, validation on {split}..'
          f'{rec.offset + len(rec) - 1}')
    print(_orders_table(rows))
    best = min(rows, key=lambda r: r.aic)
    print(f'minimum AIC at n = {best.order}; whiteness verdicts use the validation residuals '
          f'and {args.max_lag} lags')
    if args.plot:
        from servo_ident import report
        _plot(report.plot_orders, rows, args.plot,
              title=f'Order comparison on {Path(rec.source).name}: batch LS ARX(n, n, '
                    f'd={args.delay}) on samples {rec.offset}..{split - 1}, residuals on '
                    f'{split}..{rec.offset + len(rec) - 1}')
    if args.json:
        _write_json(args.json, {'command': 'orders', 'data': _source_dict(rec),
                                'split': split, 'orders': _shift(rows, rec.offset)})
    return 0


# ---------------------------------------------------------------------------- paper

def cmd_paper(args) -> int:
    """Run ``servo-ident paper`` (the seed paper's analysis into --out-dir)."""
    from servo_ident import report
    _check_test_args(args)
    structure = _structure(args)
    methods = [m.strip() for m in args.methods.split(',') if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if not methods or unknown:
        raise CliError(f'--methods: unknown method {unknown[0] if unknown else "(none)"!r} '
                       f'(choose from {", ".join(METHODS)})', 2)
    options = _method_kwargs(args, methods)
    estimators = {m: _estimator(m, structure, args, options[m]) for m in methods}
    full, rec = _load(args)
    _require_samples(rec, structure)
    split = _split(args, rec)
    lo, hi = rec.offset, rec.offset + len(rec)
    out = Path(args.out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CliError(f'cannot create {str(out)!r}: {err.strerror}', 1) from None
    labels = structure.labels
    settle = _settle(args, structure)
    try:
        theta_ls = arx_least_squares(rec.u, rec.y, structure, stop=split - lo)
    except ValueError as err:
        raise CliError(f'batch LS on [{lo}, {split}) failed: {err}', 1) from None
    ls_val = _validation(full, theta_ls, structure, split, hi, args)
    runs, results = [], {}
    for method, est in estimators.items():
        progress = _Progress(len(rec), method, args.quiet)
        try:
            k, theta, lam, error = run_record(est, rec, progress, _engine(args))
        finally:
            progress.close()
        write_estimates(out / f'estimates_{method}.csv', labels, k, theta, lam, error)
        runs.append(report.Run(method.upper(), method, k, theta, lam, error))
        at_split = theta[np.flatnonzero(k < split)[-1]]
        val = _validation(full, at_split, structure, split, hi, args)
        later = k >= split
        early = (k < split) & (np.arange(k.size) >= settle)
        results[method] = {
            'options': est.options(),
            'theta_at_split': _theta_dict(labels, at_split),
            'theta_final': _theta_dict(labels, theta[-1]),
            'validation': val.as_dict(),
            'a_priori_error': {
                'settle_updates': settle,
                'rms_estimation': (float(np.sqrt(np.mean(error[early] ** 2)))
                                   if early.any() else None),
                'rms_validation': (float(np.sqrt(np.mean(error[later] ** 2)))
                                   if later.any() else None),
                'whiteness_validation': (None if _error_test(error[later], args) is None
                                         else _error_test(error[later], args).as_dict()),
            },
            'lambda': {'last': float(lam[-1]), 'min': float(np.min(lam)),
                       'mean': float(np.mean(lam))},
            'n_updates': est.n_updates, 'n_rejected': est.n_rejected, 'n_bound': est.n_bound,
            'estimates_csv': f'estimates_{method}.csv',
            '_val': val,
            '_theta': theta[-1],
        }
    rows = _compare(args, rec, split, range(1, args.max_order + 1))
    name = Path(rec.source).name
    model = f'ARX(na={structure.na}, nb={structure.nb}, d={structure.d})'
    files = {
        'theta': 'theta.png', 'lambda': 'lambda.png', 'errors': 'errors.png',
        'validation': 'validation.png', 'orders': 'orders.png', 'bode': 'bode.png',
    }
    _plot(report.plot_theta, runs, labels, out / files['theta'], reference=theta_ls,
          split=split, title=f'theta-hat of {model}, {rec.y_name} from {rec.u_name}, {name} '
                             f'(paper Figs. 3-4)')
    _plot(report.plot_lambda, runs, out / files['lambda'], split=split,
          title=f'Forgetting factor per update, {model}, {name} (paper Fig. 5)')
    _plot(report.plot_errors, runs, out / files['errors'], max_lag=args.max_lag,
          threshold=args.whiteness_threshold, from_k=split, split=split,
          title=f'A-priori error |e| and R(tau) on the validation samples k >= {split}, '
                f'{model}, {name} (paper Figs. 7-8)')
    _plot(report.plot_validation, np.arange(split, hi), ls_val.y, ls_val.one_step,
          ls_val.simulation, out / files['validation'], y_label=rec.y_name,
          title=f'Batch LS {model} fitted on samples {lo}..{split - 1}, validated on '
                f'{split}..{hi - 1} ({name})')
    _plot(report.plot_orders, rows, out / files['orders'],
          title=f'Order comparison on {name}: batch LS ARX(n, n, d={args.delay}) on samples '
                f'{lo}..{split - 1}, residuals on {split}..{hi - 1} (paper Figs. 7-8)')
    _plot(report.plot_bode, [('batch LS', theta_ls)] + [
        (f'{m.upper()} (final)', results[m]['_theta']) for m in methods],
        structure.na, structure.nb, structure.d, out / files['bode'],
        title=f'Bode plot of the identified {model}, {name}')
    summary = {
        'command': 'paper',
        'data': _source_dict(rec),
        'structure': structure.as_dict(),
        'labels': list(labels),
        'estimation_samples': [lo, split],
        'validation_samples': [split, hi],
        'batch_ls': {'theta': _theta_dict(labels, theta_ls), 'validation': ls_val.as_dict()},
        'methods': {m: {k: v for k, v in r.items() if not k.startswith('_')}
                    for m, r in results.items()},
        'orders': _shift(rows, lo),
        'files': dict(files, **{f'estimates_{m}': f'estimates_{m}.csv' for m in methods},
                      summary='summary.json'),
    }
    _write_json(out / 'summary.json', summary)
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
    print(_orders_table(rows))
    print(f'\nreport written to {out}/')


def cmd_watch(args) -> int:
    """Run ``servo-ident watch`` (rclpy is imported only here)."""
    try:
        from servo_ident import watch
    except ImportError as err:
        raise CliError(f'watch needs rclpy and the ROS 2 message packages: {err}', 1) from None
    return watch.run(args)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the ``servo-ident`` command line; return the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return args.func(args)
    except CliError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return err.status
    except SystemExit as exc:       # --help / --version
        return exc.code if isinstance(exc.code, int) else 0
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
