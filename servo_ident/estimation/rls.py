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

"""RLS with a constant forgetting factor (``docs/estimators.md`` section 2)."""

import math

from servo_ident.estimation.base import Estimator
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.options import defaults, Option

OPTIONS = (
    Option('lam', 1.0, 0.0, 1.0, '1', 'constant forgetting factor lambda (1: no forgetting)',
           param='lambda'),
)
"""Options of :class:`RLS` (``docs/estimators.md`` section 2)."""
_D = defaults(OPTIONS)


class RLS(Estimator):
    r"""
    Recursive least squares with constant forgetting, section 2.

    Per sample, with ``g = P z`` and ``xi = z' g``:

    1. ``e = y - z' theta``
    2. ``theta <- theta + g e / (lam + xi)``
    3. ``P <- (P - g g' / (lam + xi)) / lam``

    (``lam + xi`` in both; the paper's ``1 + xi`` in eq. 3 is a misprint.) The recursion
    minimises :math:`\sum_k \lambda^{t-k} e_k^2 + \lambda^t (\theta-\theta_0)' P_0^{-1}
    (\theta-\theta_0)`. With ``lam < 1`` and poor excitation ``P`` winds up like
    ``lam^-t``; use ``trace_max`` to bound it.

    Parameters
    ----------
    structure : ArxStructure
        Model orders and delay.
    lam : float
        Forgetting factor in (0, 1] (default 1.0: no forgetting).
    p0, theta0, trace_max
        See :class:`~servo_ident.estimation.base.Estimator`.

    Examples
    --------
    >>> est = RLS(ArxStructure(na=1, nb=1), lam=0.99)
    >>> est.update(0.0, 0.0) is None      # the history fills first
    True
    >>> est.update(1.0, 0.5).k
    1

    """

    method = 'rls'
    OPTIONS = OPTIONS

    def __init__(self, structure: ArxStructure, *, lam: float = _D['lam'], p0=1e6,
                 theta0=None, trace_max=None):
        self._lam = OPTIONS[0].validate(lam)
        super().__init__(structure, p0=p0, theta0=theta0, trace_max=trace_max)

    def _current_lam(self) -> float:
        return self._lam

    def _adapt(self, z, y):
        """Apply the section-2 step with the factor returned by :meth:`_next_lam`."""
        xi, e = self._project(z, y)
        lam = self._next_lam()
        den = lam + xi
        if not (math.isfinite(xi) and math.isfinite(e) and den > 0.0):
            return None
        if not self._commit(e / den, 1.0 / den, lam):
            return None
        self._lam_used(lam)
        return lam, e

    def _next_lam(self) -> float:
        """Return the factor for this update (constant here; WRLS overrides)."""
        return self._lam

    def _lam_used(self, lam: float) -> None:
        """Record that ``lam`` was applied (no state here; WRLS overrides)."""
