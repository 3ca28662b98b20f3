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
Records for the verbs: loading, running an estimator, and the summaries.

Sample ranges, validation and residual tests, as the verbs print and write them.
"""

import math
from typing import Optional, Sequence

import numpy as np

from servo_ident.cli.options import CliError, engine_of
from servo_ident.data_io import load_samples, SampleRecord
from servo_ident.estimation import ArxStructure, run_batch
from servo_ident.estimation.batch import select_engine
from servo_ident.estimation.validation import autocorrelation, compare_orders, validate_model


def load_record(args) -> tuple:
    """Load the record and select [start, stop); return (full record, selection)."""
    fast = {'python': False, 'compiled': True}.get(engine_of(args))
    try:
        full = load_samples(args.data, args.u, args.y, fast)
        return full, full.select(args.start, args.stop)
    except ValueError as err:
        raise CliError(str(err), 1) from None


def require_samples(rec: SampleRecord, structure: ArxStructure) -> None:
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


def run_record(est, rec: SampleRecord, progress: Optional[object] = None,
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


def parse_range(text: str, n: int) -> tuple:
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


def theta_dict(labels: Sequence[str], theta) -> dict:
    return {lab: float(v) for lab, v in zip(labels, theta)}


def fmt_theta(labels: Sequence[str], theta) -> str:
    return '  '.join(f'{lab} = {v:+.6f}' for lab, v in zip(labels, theta))


def verdict_text(test, good: str = 'white', bad: str = 'NOT white') -> str:
    d = test.as_dict()
    return (f'{d["n_outside"]} of {d["n_tested"]} lags outside +-{test.bound:.3f} -> '
            f'{good if test.passed else bad}')


def source_dict(rec: SampleRecord) -> dict:
    return {'path': rec.source, 'u': rec.u_name, 'y': rec.y_name,
            'samples': [rec.offset, rec.offset + len(rec)], 'n_samples': len(rec),
            'segments': len(rec.segments), 'n_unmatched': rec.n_unmatched,
            'notes': list(rec.notes)}


def settle_updates(args, structure: ArxStructure) -> int:
    """Return the number of start-up updates left out of the error statistics."""
    return 10 * structure.n_params if args.settle is None else args.settle


def error_test(error, args) -> Optional[object]:
    """Return the whiteness test of the a-priori errors, or None if too short."""
    lag = args.max_lag
    if error.size <= lag or not np.any(error):
        return None
    return autocorrelation(error, max_lag=lag, threshold=args.whiteness_threshold)


def validation_of(full: SampleRecord, theta, structure: ArxStructure, a: int, b: int, args):
    """Validate theta on [a, b) of the full record, as a CliError on failure."""
    try:
        return validate_model(full.u, full.y, theta, structure, a - full.offset,
                              b - full.offset, args.max_lag, args.whiteness_threshold)
    except ValueError as err:
        raise CliError(f'cannot validate on [{a}, {b}): {err}', 1) from None


def split_index(args, rec: SampleRecord) -> int:
    """Return the validated split index (file index)."""
    lo, hi = rec.offset, rec.offset + len(rec)
    split = args.split if args.split is not None else lo + len(rec) // 2
    if not lo < split < hi:
        raise CliError(f'--split {split} must lie inside the samples ({lo}, {hi})', 2)
    return split


def orders_table(rows) -> str:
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


def compare(args, rec: SampleRecord, split: int, orders: Sequence[int]):
    """Run compare_orders on the selection, as a CliError on failure."""
    try:
        return compare_orders(rec.u, rec.y, split - rec.offset, orders, d=args.delay,
                              max_lag=args.max_lag, threshold=args.whiteness_threshold)
    except ValueError as err:
        raise CliError(f'order comparison failed: {err}', 1) from None


def shift_rows(rows, offset: int) -> list:
    """Return the rows' JSON dicts with sample ranges as file indices."""
    out = []
    for r in rows:
        d = r.as_dict()
        d['validation']['samples'] = [r.validation.start + offset, r.validation.stop + offset]
        out.append(d)
    return out
