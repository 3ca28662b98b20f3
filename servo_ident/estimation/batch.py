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

"""Offline helper: run an estimator over whole records (built on the step API)."""

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from servo_ident.estimation.base import Estimator


@dataclass(frozen=True)
class BatchResult:
    """
    One row per :class:`~servo_ident.estimation.base.Update` of a :func:`run_batch` call.

    Attributes
    ----------
    k : ndarray of int, shape (N,)
        Sample index of each update's target.
    theta : ndarray, shape (N, n_params)
        Estimate after each update.
    lam : ndarray, shape (N,)
        Forgetting factor of each update.
    error : ndarray, shape (N,)
        A-priori prediction error of each update.

    """

    k: np.ndarray
    theta: np.ndarray
    lam: np.ndarray
    error: np.ndarray

    def __len__(self) -> int:
        return int(self.k.size)


def run_batch(est: Estimator, u, y, progress: Optional[Callable[[int], None]] = None,
              progress_every: int = 4096) -> BatchResult:
    """
    Feed the records ``u``, ``y`` to ``est`` sample by sample; return the updates.

    Equivalent to calling ``est.update(u[i], y[i])`` for every ``i`` and stacking the
    returned updates, without building the per-sample objects. The estimator keeps its
    state, so consecutive calls continue the same run.

    Parameters
    ----------
    est : Estimator
        The estimator (modified in place).
    u, y : array_like, shape (N,)
        Input and output samples.
    progress : callable, optional
        Called as ``progress(n_done)`` with the number of samples processed so far, every
        ``progress_every`` samples and once at the end.
    progress_every : int
        Samples between progress calls.

    Returns
    -------
    BatchResult

    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.ndim != 1 or u.shape != y.shape:
        raise ValueError(f'u and y must be 1-D of equal length, got {u.shape} and {y.shape}')
    if progress_every < 1:
        raise ValueError(f'progress_every must be >= 1, got {progress_every}')
    n_samples = u.size
    theta_out = np.empty((n_samples, est.n_params))
    ks = []
    lams = []
    errors = []
    advance = est._advance
    theta = est._theta
    row = 0
    for i, (ui, yi) in enumerate(zip(u.tolist(), y.tolist())):
        r = advance(ui, yi)
        if r is not None:
            theta_out[row] = theta
            row += 1
            ks.append(r[0])
            lams.append(r[1])
            errors.append(r[2])
        if progress is not None and (i + 1) % progress_every == 0:
            progress(i + 1)
    if progress is not None and n_samples % progress_every:
        progress(n_samples)
    return BatchResult(k=np.array(ks, dtype=np.int64), theta=theta_out[:row].copy(),
                       lam=np.array(lams, dtype=float), error=np.array(errors, dtype=float))
