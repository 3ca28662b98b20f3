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
ARX model structure and regressor (docs/estimators.md section 1).

The model is::

    y_t + a1 y_{t-1} + ... + a_na y_{t-na} = b1 u_{t-d-1} + ... + b_nb u_{t-d-nb} + e_t

with ``theta = [a1..a_na, b1..b_nb]`` and the regressor
``z_t = [-y_{t-1} .. -y_{t-na}, u_{t-d-1} .. u_{t-d-nb}]``, so ``y_hat_t = z_t' theta``.
``d = 0`` still has the one-sample delay of ``b1 z^-1`` (MATLAB's ``nk = d + 1``).
"""

from collections import deque
from dataclasses import dataclass
import numbers
from typing import Optional, Tuple

import numpy as np


def _count(name: str, value, low: int) -> int:
    """Return ``value`` as an int >= ``low`` or raise ValueError."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f'{name} must be an integer >= {low}, got {value!r}')
    if value < low:
        raise ValueError(f'{name} must be >= {low}, got {value}')
    return int(value)


@dataclass(frozen=True)
class ArxStructure:
    """
    Orders and delay of an ARX model (docs/estimators.md section 1).

    Parameters
    ----------
    na : int
        Number of ``a`` coefficients (>= 1).
    nb : int
        Number of ``b`` coefficients (>= 1).
    d : int
        Extra input delay in samples (>= 0) on top of the one of ``b1 z^-1``.

    Examples
    --------
    >>> s = ArxStructure(na=3, nb=2, d=0)
    >>> s.n_params, s.labels, s.first_update
    (5, ('a1', 'a2', 'a3', 'b1', 'b2'), 3)

    """

    na: int = 3
    nb: int = 3
    d: int = 0

    def __post_init__(self):
        object.__setattr__(self, 'na', _count('na', self.na, 1))
        object.__setattr__(self, 'nb', _count('nb', self.nb, 1))
        object.__setattr__(self, 'd', _count('d', self.d, 0))

    @property
    def n_params(self) -> int:
        """Return the number of parameters ``na + nb``."""
        return self.na + self.nb

    @property
    def labels(self) -> Tuple[str, ...]:
        """Return the parameter names ``('a1', .., 'a_na', 'b1', .., 'b_nb')``."""
        return (tuple(f'a{i}' for i in range(1, self.na + 1))
                + tuple(f'b{i}' for i in range(1, self.nb + 1)))

    @property
    def first_update(self) -> int:
        """Return ``max(na, nb + d)``: index of the first target ``y`` with a full regressor."""
        return max(self.na, self.nb + self.d)

    def as_dict(self) -> dict:
        """Return ``{'na': .., 'nb': .., 'd': ..}`` (JSON-serialisable)."""
        return {'na': self.na, 'nb': self.nb, 'd': self.d}


class ArxHistory:
    """
    Recursive ARX regressor: the sample history of section 1 kept as the next ``z``.

    ``push(u_t, y_t)`` appends one sample pair; afterwards :attr:`z` holds the regressor
    ``z_{t+1}`` of the next target. The buffer is updated in place with one shift per sample,
    so :attr:`z` is always the same array (read it, do not keep it across pushes).

    Parameters
    ----------
    structure : ArxStructure
        Model orders and delay.

    """

    def __init__(self, structure: ArxStructure):
        if not isinstance(structure, ArxStructure):
            raise ValueError(f'structure must be an ArxStructure, got {type(structure).__name__}')
        self.structure = structure
        self._na = structure.na
        self._d = structure.d
        self._need = structure.first_update
        self.z = np.zeros(structure.n_params)
        self._pending = deque()   # u_{t-d+1} .. u_t, oldest first (only when d > 0)
        self.count = 0            # samples pushed, saturated at first_update

    @property
    def full(self) -> bool:
        """Return True when :attr:`z` is a complete regressor."""
        return self.count >= self._need

    def clear(self) -> None:
        """Forget all samples (a gap in the sample stream)."""
        self.z[:] = 0.0
        self._pending.clear()
        self.count = 0

    def push(self, u: float, y: float) -> None:
        """Append the sample pair ``(u_t, y_t)``; :attr:`z` becomes ``z_{t+1}``."""
        z = self.z
        if self._d:
            pending = self._pending
            pending.append(u)
            u = pending.popleft() if len(pending) > self._d else 0.0
        # One shift moves both blocks; the y block's oldest lag spills into z[na], which is
        # then overwritten by the newest delayed input.
        z[1:] = z[:-1]
        z[0] = -y
        z[self._na] = u
        if self.count < self._need:
            self.count += 1

    def regressor(self) -> Optional[np.ndarray]:
        """Return a copy of the next regressor, or None while the history fills."""
        return self.z.copy() if self.count >= self._need else None

    def state_dict(self) -> dict:
        """Return the history as plain lists (JSON-serialisable)."""
        return {'count': self.count, 'z': self.z.tolist(), 'pending': list(self._pending)}

    def parse_state(self, state) -> tuple:
        """
        Validate a :meth:`state_dict` and return it as ``(count, z, pending)``.

        Raises ValueError with the reason if it does not fit this structure.
        """
        if not isinstance(state, dict):
            raise ValueError('history must be a dict')
        try:
            count = int(state['count'])
            z = np.array(state['z'], dtype=float)
            pending = [float(v) for v in state['pending']]
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f'malformed history: {exc}') from None
        if not 0 <= count <= self._need:
            raise ValueError(f'history count must be in [0, {self._need}], got {count}')
        if z.shape != self.z.shape or not np.all(np.isfinite(z)):
            raise ValueError(f'history z must be {self.z.size} finite numbers')
        if len(pending) != min(count, self._d) or not all(np.isfinite(pending)):
            raise ValueError(f'history pending must hold {min(count, self._d)} finite inputs')
        return count, z, pending

    def load_parsed(self, parsed: tuple) -> None:
        """Apply a state returned by :meth:`parse_state`."""
        count, z, pending = parsed
        self.count = count
        self.z[:] = z
        self._pending.clear()
        self._pending.extend(pending)


def regression_matrix(structure: ArxStructure, u, y) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the stacked regressors and targets of a record (section 1), vectorised.

    Parameters
    ----------
    structure : ArxStructure
        Model orders and delay.
    u, y : array_like, shape (N,)
        Input and output samples ``t = 0 .. N-1``.

    Returns
    -------
    Z : ndarray, shape (N - first_update, n_params)
        Row ``i`` is ``z_t`` for ``t = first_update + i``.
    target : ndarray, shape (N - first_update,)
        ``y_t`` for the same ``t``.

    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.ndim != 1 or u.shape != y.shape:
        raise ValueError(f'u and y must be 1-D of equal length, got {u.shape} and {y.shape}')
    t0 = structure.first_update
    n_rows = max(u.size - t0, 0)
    t = np.arange(t0, t0 + n_rows)
    Z = np.empty((n_rows, structure.n_params))
    for i in range(1, structure.na + 1):
        Z[:, i - 1] = -y[t - i]
    for j in range(1, structure.nb + 1):
        Z[:, structure.na + j - 1] = u[t - structure.d - j]
    return Z, y[t0:].copy()
