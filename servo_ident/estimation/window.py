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

"""Fixed-window (finite history) least squares (``docs/estimators.md`` section 5)."""

import math

import numpy as np

from servo_ident.estimation.base import Estimator
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.options import defaults, Option

OPTIONS = (
    Option('window', 200, 1, None, 'samples', 'length N of the least-squares window '
           '(at least the number of parameters)', low_open=False, kind='int',
           param='window_length'),
)
"""Options of :class:`WindowLS` (``docs/estimators.md`` section 5)."""
_D = defaults(OPTIONS)


class WindowLS(Estimator):
    """
    Least squares over the last ``window`` samples, section 5.

    After each update ``theta`` minimises
    ``sum_{last N} e_k^2 + (theta - theta0)' P0^-1 (theta - theta0)``: the prior is kept
    (never forgotten), so the problem stays well posed while the window fills or lacks
    excitation; with the default ``p0 = 1e6`` its weight is negligible. The information
    matrix ``A = P0^-1 + sum z z'`` and vector ``b = P0^-1 theta0 + sum z y`` are updated by
    adding the new pair and removing the oldest, recomputed exactly from the buffer each time
    the ring buffer wraps (no drift), and ``theta = A^-1 b`` is solved each update.
    :attr:`P` is ``A^-1`` (computed on access, so a copy), bounded by ``P0``; ``trace_max``
    does not apply. Reported ``lam`` is 1.0.

    Parameters
    ----------
    structure : ArxStructure
        Model orders and delay.
    window : int
        Number of samples ``N >= n_params`` (default 200).
    p0, theta0
        See :class:`~servo_ident.estimation.base.Estimator`.

    """

    method = 'window'
    OPTIONS = OPTIONS
    _bounded = False

    def __init__(self, structure: ArxStructure, *, window: int = _D['window'], p0=1e6,
                 theta0=None, trace_max=None):
        n = structure.n_params if isinstance(structure, ArxStructure) else 1
        window = OPTIONS[0].validate(window)
        if window < n:
            raise ValueError(f'window must be >= n_params ({n}), got {window}')
        self._window = int(window)
        self._Zb = np.zeros((self._window, n))
        self._yb = np.zeros(self._window)
        self._Ab = np.zeros(n * n + n)           # [A, b] in one buffer, and its candidate
        self._A = self._Ab[:n * n].reshape(n, n)
        self._b = self._Ab[n * n:]
        self._Ab_new = np.zeros(n * n + n)
        self._A_new = self._Ab_new[:n * n].reshape(n, n)
        self._b_new = self._Ab_new[n * n:]
        self._T = np.zeros((n, n))
        super().__init__(structure, p0=p0, theta0=theta0, trace_max=trace_max)

    @property
    def P(self) -> np.ndarray:
        """Return ``A^-1``, the covariance of the window estimate (a new array)."""
        return np.linalg.inv(self._A)

    def _init_method_state(self) -> None:
        self._Zb[:] = 0.0
        self._yb[:] = 0.0
        self._pos = 0
        self._count = 0
        self._refresh(self._A, self._b)

    def _refresh(self, A, b) -> None:
        """Recompute ``A`` and ``b`` exactly from the buffer and the prior."""
        Zb = self._Zb
        np.matmul(Zb.T, Zb, out=A)
        A += A.T
        A *= 0.5
        A.flat[::self._n + 1] += 1.0 / np.broadcast_to(self._p0, (self._n,))
        np.matmul(Zb.T, self._yb, out=b)
        b += self._theta0 / self._p0

    def _adapt(self, z, y):
        """Slide the window by one pair and re-solve."""
        e = y - self._output(z)
        if not math.isfinite(e):
            return None
        A_new, b_new, T = self._A_new, self._b_new, self._T
        np.multiply(z[:, None], z[None, :], out=T)
        np.add(self._A, T, out=A_new)
        np.multiply(z, y, out=self._g)
        np.add(self._b, self._g, out=b_new)
        pos = self._pos
        if self._count == self._window:
            z_old = self._Zb[pos]
            np.multiply(z_old[:, None], z_old[None, :], out=T)
            np.subtract(A_new, T, out=A_new)
            np.multiply(z_old, self._yb[pos], out=self._g)
            np.subtract(b_new, self._g, out=b_new)
        if not math.isfinite(float(np.add.reduce(self._Ab_new))):
            return None
        old_row = self._Zb[pos].copy()
        old_y = self._yb[pos]
        self._Zb[pos] = z
        self._yb[pos] = y
        next_pos = pos + 1 if pos + 1 < self._window else 0
        if next_pos == 0:
            self._refresh(A_new, b_new)
        try:
            theta = np.linalg.solve(A_new, b_new)
            ok = math.isfinite(float(np.add.reduce(theta)))
        except np.linalg.LinAlgError:
            ok = False
        if not ok:
            self._Zb[pos] = old_row
            self._yb[pos] = old_y
            return None
        np.copyto(self._Ab, self._Ab_new)
        np.copyto(self._theta, theta)
        self._pos = next_pos
        if self._count < self._window:
            self._count += 1
        return 1.0, e

    def _method_state(self) -> dict:
        return {'pos': self._pos, 'count': self._count, 'Z': self._Zb.tolist(),
                'y': self._yb.tolist(), 'A': self._A.tolist(), 'b': self._b.tolist()}

    def _parse_method_state(self, state: dict):
        keys = {'pos', 'count', 'Z', 'y', 'A', 'b'}
        if not isinstance(state, dict) or set(state) != keys:
            raise ValueError(f'window state must have keys {sorted(keys)}')
        n, N = self._n, self._window
        pos, count = state['pos'], state['count']
        if not (isinstance(pos, int) and isinstance(count, int) and 0 <= pos < N
                and 0 <= count <= N):
            raise ValueError(f'window pos/count out of range for window {N}: {pos}, {count}')
        try:
            arrays = [np.array(state[key], dtype=float) for key in ('Z', 'y', 'A', 'b')]
        except (TypeError, ValueError) as exc:
            raise ValueError(f'malformed window state: {exc}') from None
        for arr, shape, key in zip(arrays, ((N, n), (N,), (n, n), (n,)), 'ZyAb'):
            if arr.shape != shape or not np.all(np.isfinite(arr)):
                raise ValueError(f'window state {key} must be finite with shape {shape} '
                                 f'(window {N}), got {arr.shape}')
        return pos, count, arrays

    def _load_method_state(self, parsed) -> None:
        pos, count, (Z, y, A, b) = parsed
        self._pos, self._count = pos, count
        self._Zb[:] = Z
        self._yb[:] = y
        self._A[:] = A
        self._b[:] = b
