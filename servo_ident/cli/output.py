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

"""Output of the verbs: the estimates CSV writer, the progress bar, JSON and figures."""

import csv
import io
import json
import math
from pathlib import Path
import sys
from typing import Optional, Sequence

import numpy as np

from servo_ident.cli.options import CliError

PROGRESS_MIN_SAMPLES = 20000
"""Records at least this long get a progress bar (on a terminal, unless --quiet)."""
FAST_WRITE_MIN_ROWS = 20000
"""Estimates files at least this long are written by the compiled writer (unless
--engine python)."""


class Progress:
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


def write_estimates(path: str | Path, labels: Sequence[str], k, theta, lam, error,
                    fast: Optional[bool] = None) -> None:
    """
    Write ``k, a1..a_na, b1..b_nb, lambda, error`` rows with round-trip precision.

    The numbers are ``repr`` (CSV as ``csv.writer`` writes it). ``fast`` (default: for
    :data:`FAST_WRITE_MIN_ROWS` rows and more) formats them with the compiled writer of
    :mod:`servo_ident.cli.repr_writer`, which gives the same bytes about ten times faster.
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
    """Write the estimates file with ``repr_writer.write_rows``, ``rows`` rows at a time."""
    from servo_ident.cli.repr_writer import write_rows
    header = io.StringIO()
    csv.writer(header).writerow(['k', *labels, 'lambda', 'error'])
    with open(path, 'wb') as stream:
        stream.write(header.getvalue().encode())
        for a in range(0, len(k), rows):
            b = a + rows
            write_rows(stream, k[a:b], np.column_stack((theta[a:b], lam[a:b], error[a:b])))


def write_json(path: str | Path, data: dict) -> None:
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


def plot(func, *args, **kwargs) -> None:
    """Call a report function, turning an unwritable path into a data/output error."""
    try:
        func(*args, **kwargs)
    except OSError as err:
        raise CliError(f'cannot write figure: {err}', 1) from None
