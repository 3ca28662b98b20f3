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
On-line health measures of a recursive estimator: excitation and residual whiteness.

The MIAC retunes only while the estimator is healthy (docs/tuning.md, supervision): excitation
above a threshold and residuals not grossly non-white. Both are measured here on the running
stream at a cost of a few microseconds per sample; the expensive parts (an eigenvalue
decomposition, an autocorrelation) run only when a report is asked for.

- :class:`Excitation`: the forgetting-weighted regressor information matrix
  ``R_t = a R_{t-1} + (1 - a) z_t z_t'`` with ``a = 1 - 1/memory`` (normalised so that it
  estimates ``E[z z']`` over about ``memory`` samples). Its smallest eigenvalue says how well
  the least excited direction of the parameter space is seen (zero when the input is not
  persistently exciting of the model's order, docs/estimators.md section 2, wind-up), its
  condition number how unevenly. The same weighting gives the running input variance.
- :class:`ResidualWindow`: the last ``size`` a-priori errors in a ring buffer; its whiteness
  verdict is the autocorrelation test of :mod:`servo_ident.estimation.validation` (99 %
  bounds, Ljung section 16.6) over that sliding window.
"""

import math
from typing import Optional

import numpy as np

from servo_ident.estimation.validation import (aic, autocorrelation, CorrelationTest,
                                               DEFAULT_MAX_LAG, DEFAULT_THRESHOLD)


def _positive_int(name: str, value, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f'{name} must be an integer >= {low}, got {value!r}')
    return int(value)


class Excitation:
    """
    Forgetting-weighted regressor information matrix and input variance.

    Parameters
    ----------
    n_params : int
        Length of the regressor ``z``.
    memory : int
        Effective memory in samples (>= 2); the weight is ``a = 1 - 1/memory``.

    Notes
    -----
    ``R_t`` starts from zero, so it is divided by ``1 - a^t`` (the sum of the weights) when
    read: an unbiased weighted mean from the first sample on.

    """

    def __init__(self, n_params: int, memory: int = 1000) -> None:
        self.n_params = _positive_int('n_params', n_params)
        self.memory = _positive_int('memory', memory, 2)
        self._a = 1.0 - 1.0 / self.memory
        self._b = 1.0 / self.memory
        self._sqrt_b = math.sqrt(self._b)
        self._R = np.zeros((self.n_params, self.n_params))
        self._outer = np.zeros_like(self._R)
        self._zs = np.zeros(self.n_params)
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self._R[:] = 0.0
        self._weight = 0.0
        self._u_mean = 0.0
        self._u_sq = 0.0
        self.count = 0

    def update(self, z: np.ndarray, u: float) -> None:
        """Add the regressor ``z`` and the input sample ``u`` of one update."""
        zs = self._zs
        np.multiply(z, self._sqrt_b, out=zs)
        np.outer(zs, zs, out=self._outer)
        R = self._R
        R *= self._a
        R += self._outer
        a, b = self._a, self._b
        self._weight = a * self._weight + b
        self._u_mean = a * self._u_mean + b * u
        self._u_sq = a * self._u_sq + b * u * u
        self.count += 1

    @property
    def information(self) -> Optional[np.ndarray]:
        """Return the normalised information matrix (an estimate of E[z z']), or None."""
        if self._weight == 0.0:
            return None
        return self._R / self._weight

    def min_eig(self) -> float:
        """Return the smallest eigenvalue of the information matrix (0 before any sample)."""
        info = self.information
        if info is None:
            return 0.0
        return float(max(np.linalg.eigvalsh(info)[0], 0.0))

    def condition(self) -> float:
        """Return the condition number of the information matrix (inf when singular)."""
        info = self.information
        if info is None:
            return math.inf
        eig = np.linalg.eigvalsh(info)
        if eig[0] <= eig[-1] * 1e-15 or eig[-1] <= 0.0:
            return math.inf
        return float(eig[-1] / eig[0])

    def input_variance(self) -> float:
        """Return the forgetting-weighted variance of the input (0 before any sample)."""
        if self._weight == 0.0:
            return 0.0
        mean = self._u_mean / self._weight
        return max(self._u_sq / self._weight - mean * mean, 0.0)


class ResidualWindow:
    """
    The last ``size`` residuals (a-priori errors) and their sliding whiteness test.

    Parameters
    ----------
    size : int
        Window length in samples (>= 2).

    """

    def __init__(self, size: int = 500) -> None:
        self.size = _positive_int('size', size, 2)
        self._buf = np.zeros(self.size)
        self.reset()

    def reset(self) -> None:
        """Forget every residual."""
        self._buf[:] = 0.0
        self._i = 0
        self.count = 0

    def push(self, e: float) -> None:
        """Add one residual (the caller passes finite values only)."""
        i = self._i
        self._buf[i] = e
        i += 1
        self._i = 0 if i == self.size else i
        if self.count < self.size:
            self.count += 1

    @property
    def full(self) -> bool:
        """Return True when the window holds ``size`` residuals."""
        return self.count == self.size

    def values(self) -> np.ndarray:
        """Return the residuals in the window, oldest first (a copy)."""
        if self.count < self.size:
            return self._buf[:self.count].copy()
        return np.concatenate((self._buf[self._i:], self._buf[:self._i]))

    def mse(self) -> float:
        """Return the mean squared residual over the window (nan when empty)."""
        if self.count == 0:
            return math.nan
        e = self._buf[:self.count]
        return float(np.dot(e, e) / self.count)

    def aic(self, n_params: int) -> float:
        """
        Return Akaike's criterion ``N ln(V) + 2 p`` of the window (validation.aic).

        With recursive a-priori errors ``V`` is a predictive (honest) loss, so the ``2 p``
        penalty is mild on top of it. nan while the window holds ``n_params`` or fewer
        residuals.
        """
        if self.count <= n_params:
            return math.nan
        return aic(self._buf[:self.count], n_params)

    def whiteness(self, max_lag: int = DEFAULT_MAX_LAG,
                  threshold: float = DEFAULT_THRESHOLD) -> Optional[CorrelationTest]:
        """
        Return the autocorrelation test over the window, or None when it cannot be formed.

        None while the window holds no more than ``4 * max_lag`` residuals (too few for the
        asymptotic bounds) or when every residual is zero.
        """
        if self.count <= 4 * max_lag:
            return None
        e = self.values()
        if not np.any(e):
            return None
        return autocorrelation(e, max_lag, threshold)
