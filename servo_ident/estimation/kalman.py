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

"""Kalman filter for random-walk ARX parameters (``docs/estimators.md`` section 5)."""

import math

import numpy as np

from servo_ident.estimation.base import Estimator
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.options import by_name, defaults, Option

OPTIONS = (
    Option('q', 1e-6, 0.0, None, 'parameter^2 per sample',
           'random-walk variance of each parameter, Q = q I (or one value per parameter)',
           low_open=False, kind='real_or_vector'),
    Option('r2', 1.0, 0.0, None, 'y^2', 'measurement noise variance R2'),
)
"""Options of :class:`KalmanRW` (``docs/estimators.md`` section 5)."""
_D = defaults(OPTIONS)
_O = by_name(OPTIONS)


class KalmanRW(Estimator):
    """
    Kalman filter with the random-walk parameter model of section 5.

    ``theta_t = theta_{t-1} + w_t`` with ``cov(w) = Q`` and ``y_t = z_t' theta_t + v_t`` with
    ``var(v) = R2``. Per sample, with ``g = P z`` and ``xi = z' g``:
    ``K = g / (R2 + xi)``, ``theta <- theta + K e``, ``P <- P - g g' / (R2 + xi) + Q``
    (``K z' P = g g' / (R2 + xi)``). Reported ``lam`` is 1.0.

    Parameters
    ----------
    structure : ArxStructure
        Model orders and delay.
    q : float or array_like, shape (n_params,)
        Random-walk variance, ``Q = q I`` or ``diag(q)``, >= 0 (default 1e-6).
    r2 : float
        Measurement noise variance ``R2`` > 0 (default 1.0).
    p0, theta0, trace_max
        See :class:`~servo_ident.estimation.base.Estimator`.

    """

    method = 'kalman'
    OPTIONS = OPTIONS

    def __init__(self, structure: ArxStructure, *, q=_D['q'], r2: float = _D['r2'], p0=1e6,
                 theta0=None, trace_max=None):
        super().__init__(structure, p0=p0, theta0=theta0, trace_max=trace_max)
        q = _O['q'].validate(q)
        if isinstance(q, list):
            if len(q) != self._n:
                raise ValueError(f'q must have length {self._n} (n_params), got {len(q)}')
            q = np.array(q)
        self._q = q
        self._r2 = _O['r2'].validate(r2)

    def _adapt(self, z, y):
        """Apply the Kalman step of section 5."""
        xi, e = self._project(z, y)
        den = self._r2 + xi
        if not (math.isfinite(xi) and math.isfinite(e) and den > 0.0):
            return None
        if not self._commit(e / den, 1.0 / den, 1.0, self._q):
            return None
        return 1.0, e
