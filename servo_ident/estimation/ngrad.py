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

"""Normalised-gradient (NLMS) estimator of ARX parameters (``docs/estimators.md`` section 5)."""

import math

import numpy as np

from servo_ident.estimation.base import Estimator
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.options import by_name, defaults, Option

OPTIONS = (
    Option('gamma', 0.5, 0.0, 2.0, '1', 'adaptation gain (the normalised update contracts '
           'in (0, 2))', high_open=True),
    Option('bias', 1e-6, 0.0, None, 'z^2', "regularisation of the normalisation z' z"),
)
"""Options of :class:`NormalisedGradient` (``docs/estimators.md`` section 5)."""
_D = defaults(OPTIONS)
_O = by_name(OPTIONS)


class NormalisedGradient(Estimator):
    """
    Normalised gradient, section 5: ``theta <- theta + gamma z e / (bias + z' z)``.

    The method adapts no covariance: :attr:`P` stays at ``P0`` (kept only so that every
    estimator exposes the same state), and ``trace_max`` does not apply. Reported ``lam``
    is 1.0.

    Parameters
    ----------
    structure : ArxStructure
        Model orders and delay.
    gamma : float
        Adaptation gain in (0, 2) (the range in which the normalised update contracts the
        parameter error; default 0.5).
    bias : float
        Regularisation of the normalisation, > 0 (default 1e-6).
    p0, theta0
        See :class:`~servo_ident.estimation.base.Estimator`.

    """

    method = 'ngrad'
    OPTIONS = OPTIONS
    _bounded = False

    def __init__(self, structure: ArxStructure, *, gamma: float = _D['gamma'],
                 bias: float = _D['bias'], p0=1e6, theta0=None, trace_max=None):
        self._gamma = _O['gamma'].validate(gamma)
        self._bias = _O['bias'].validate(bias)
        super().__init__(structure, p0=p0, theta0=theta0, trace_max=trace_max)

    def _adapt(self, z, y):
        """Apply the normalised-gradient step of section 5."""
        e = y - self._output(z)
        zz = float(np.dot(z, z))
        if not (math.isfinite(e) and math.isfinite(zz)):
            return None
        theta_new = self._W_theta
        np.multiply(z, self._gamma * e / (self._bias + zz), out=theta_new)
        np.add(theta_new, self._theta, out=theta_new)
        if not math.isfinite(float(np.add.reduce(theta_new))):
            return None
        np.copyto(self._theta, theta_new)
        return 1.0, e
