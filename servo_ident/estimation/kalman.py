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

"""Kalman filter for random-walk ARX parameters (estimators.md section 5)."""

import math
import numbers

from servo_ident.estimation.base import check_float, check_vector, Estimator
from servo_ident.estimation.regressor import ArxStructure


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
    _option_names = ('q', 'r2')

    def __init__(self, structure: ArxStructure, *, q=1e-6, r2: float = 1.0, p0=1e6,
                 theta0=None, trace_max=None):
        super().__init__(structure, p0=p0, theta0=theta0, trace_max=trace_max)
        if isinstance(q, numbers.Real) and not isinstance(q, bool):
            self._q = check_float('q', q, low=0.0, low_open=False)
        else:
            self._q = check_vector('q', q, self._n, low=0.0, low_open=False)
        self._r2 = check_float('r2', r2, low=0.0)

    def _adapt(self, z, y):
        """Apply the Kalman step of section 5."""
        xi, e = self._project(z, y)
        den = self._r2 + xi
        if not (math.isfinite(xi) and math.isfinite(e) and den > 0.0):
            return None
        if not self._commit(e / den, 1.0 / den, 1.0, self._q):
            return None
        return 1.0, e
