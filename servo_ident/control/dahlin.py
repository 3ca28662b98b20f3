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
Dahlin's controller from the identified model (docs/tuning.md, rules).

With the closed-loop time constant ``B`` and ``kappa = 1 - exp(-T0/B)`` the controller is
``Q = kappa A(z^-1) / B(1)``, ``R = 1 - z^-1``: docs/tuning.md's ``q = Q [1, a1, a2] / (b1 + b2)``
for a second-order model, the same formula for any ``na`` (then ``Q`` has ``na + 1`` terms and
is a PID only for ``na <= 2``). The characteristic polynomial factors as
``A [(1 - z^-1) + kappa z^-d B / B(1)]``: the plant poles are cancelled and stay in the
closed loop, the rest has the pole ``exp(-T0/B)`` exactly when ``z^-d B / B(1) = z^-1``
(``nb = 1``, ``d = 0``) and near it otherwise. ``Design.poles`` lists the whole set.

Because it cancels ``A`` it is only for stable, well damped plants: it is refused for an
integrating model (the cancelled integrator leaves no integral action on load disturbances),
for a pole outside ``max_radius`` and for a complex pair damped less than ``min_damping``.
"""

import math

import numpy as np

from servo_ident.control.design import Design, DesignRejected
from servo_ident.control.model import ArxModel
from servo_ident.control.polynomials import poly_add, poly_roots
from servo_ident.estimation.base import check_float

RULE = 'dahlin'
DEFAULT_TIME_CONSTANT = 0.05
DEFAULT_MAX_RADIUS = 0.995
DEFAULT_MIN_DAMPING = 0.3
DEFAULT_INTEGRATING_TOL = 1e-2


def dahlin(model: ArxModel, *, time_constant: float = DEFAULT_TIME_CONSTANT,
           max_radius: float = DEFAULT_MAX_RADIUS, min_damping: float = DEFAULT_MIN_DAMPING,
           integrating_tol: float = DEFAULT_INTEGRATING_TOL) -> Design:
    """
    Return Dahlin's design for ``model`` (module docstring).

    Parameters
    ----------
    model : ArxModel
        Identified model.
    time_constant : float
        Closed-loop time constant ``B`` [s] (> 0; default 50 ms).
    max_radius : float
        Largest accepted open-loop pole modulus (the poles are cancelled).
    min_damping : float
        Smallest accepted damping of an open-loop complex pair.
    integrating_tol : float
        :meth:`ArxModel.is_integrating` tolerance; an integrating model is refused.

    """
    B = check_float('time_constant', time_constant, low=0.0)
    max_radius = check_float('max_radius', max_radius, low=0.0, high=1.0)
    min_damping = check_float('min_damping', min_damping, low=0.0, low_open=False)
    integrating_tol = check_float('integrating_tol', integrating_tol, low=0.0, low_open=False)
    targets = {'time_constant': B, 'max_radius': max_radius, 'min_damping': min_damping}
    if model.is_integrating(integrating_tol):
        raise DesignRejected(RULE, f'integrating model (|A(1)/A~(1)| = '
                                   f'{model.integrating_measure:.3g} <= {integrating_tol:.3g}):'
                                   ' cancelling the integrator leaves no integral action')
    radius = float(np.max(np.abs(model.poles)))
    if radius > max_radius:
        raise DesignRejected(RULE, f'open-loop pole radius {radius:.4g} > {max_radius:.4g}: '
                                   'Dahlin cancels the plant poles')
    _, damping = model.pole_frequencies()
    if damping.size and float(damping.min()) < min_damping:
        raise DesignRejected(RULE, f'open-loop pair damped {float(damping.min()):.3g} < '
                                   f'{min_damping:.3g}: Dahlin cancels the plant poles')
    b1 = model.b_at_one
    scale = float(np.abs(model.b).sum())
    if not abs(b1) > 1e-9 * scale:
        raise DesignRejected(RULE, f'B(1) = {b1:.3g}: no steady-state gain to invert')
    kappa = 1.0 - math.exp(-model.T0 / B)
    q = kappa * model.a / b1
    rest = poly_add(np.array([1.0, -1.0]), kappa * model.bd / b1)
    poles = np.concatenate([model.poles, poly_roots(rest)])
    return Design(RULE, tuple(q.tolist()), (1.0,), model.T0, targets, tuple(poles))
