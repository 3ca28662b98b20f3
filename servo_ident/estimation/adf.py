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
AWRLS: RLS with adaptive directional forgetting (``docs/estimators.md`` section 4).

This is the paper's eq. (6) as corrected by the spec: Kulhavy's adaptive directional
forgetting in the form of Bobal et al., *Digital Self-tuning Controllers* (2005).
"""

import math

from servo_ident.estimation.base import Estimator
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.options import by_name, defaults, Option

ADF_ORDERS = ('delayed', 'current')
ADF_FORMULAS = ('book', 'kulhavy')
OPTIONS = (
    Option('rho', 0.99, 0.0, None, '1', 'constant rho of the factor formula (near 1)'),
    Option('adf_order', 'delayed', None, None, '',
           "when the new factor applies: delayed (the paper's eq. 6) or current (Kulhavy's)",
           choices=ADF_ORDERS, kind='choice'),
    Option('adf_formula', 'book', None, None, '',
           'factor formula: book (Bobal et al.) or kulhavy', choices=ADF_FORMULAS,
           kind='choice'),
    Option('phi_min', 1e-8, 1e-8, 1.0, '1', 'lower clamp of the directional factor phi',
           low_open=False),
    Option('xi_min', 1e-12, 0.0, None, '1',
           "smallest xi = z' C z for which the directional update runs", low_open=False),
    Option('Lam0', 0.001, 0.0, None, '1', 'initial weighted error sum Lambda_0'),
    Option('nu0', 1e-6, 0.0, None, 'samples', 'initial memory length nu_0', low_open=False),
)
"""Options of :class:`AWRLS` (``docs/estimators.md`` section 4)."""
_D = defaults(OPTIONS)
_O = by_name(OPTIONS)
LAM_FLOOR = 1e-300
"""Lower bound kept on ``Lam`` (section 4 safeguards: keep Lam > 0)."""


class AWRLS(Estimator):
    """
    Adaptive directional forgetting, section 4.

    State ``theta``, ``C`` (exposed as :attr:`P`), ``phi``, ``Lam``, ``nu``. Per sample,
    "delayed" order (the default, the order of eq. 6), with ``phi_prev`` the factor computed
    at the previous sample:

    1. ``e = y - z' theta``, ``g = C z``, ``xi = z' g``
    2. ``theta <- theta + g e / (1 + xi)``
    3. if ``xi > xi_min``: ``eps = phi_prev - (1 - phi_prev) / xi`` and
       ``C <- C - [eps / (phi_prev (1 + xi))] g g'`` (the form that never divides by eps)
    4. ``Lam <- phi_prev (Lam + e^2 / (1 + xi))``, ``nu <- phi_prev (nu + 1)``
    5. ``eta = e^2 / Lam``
    6. with ``r = (nu + 1) eta / (1 + xi + eta) - 1`` and ``w = xi / (1 + xi)``:
       book ``1/phi = 1 + (1 + rho) ln(1 + xi) + r w``, or
       kulhavy ``1/phi = 1 + (1 + rho) [ln(1 + xi) + r w]``; clamp to ``[phi_min, 1]``
    7. ``phi_prev <- phi``

    "current" order (Kulhavy's original): ``eta = e^2 / Lam_{k-1}`` and ``phi_k`` from
    ``(xi_k, nu_{k-1}, eta)`` first, then step 3 with ``phi_k``, then
    ``Lam_k = phi_k (Lam_{k-1} + e^2 / (1 + xi))``, ``nu_k = phi_k (nu_{k-1} + 1)``.

    In information form step 3 is ``C_k^-1 = C_{k-1}^-1 + eps z z'``: only information along
    the new regressor is forgotten, so unexcited directions do not wind up. ``phi`` is a
    directional factor (typically 0.02 to 0.45); it must never be used as the exponential
    factor of section 2. The reported ``lam`` of an update is the ``phi`` computed at that
    sample.

    Behaviour to expect (measured on white-input ARX(3) data): the factor settles where the
    information gained along ``z`` balances the information forgotten, ``eps ~ 0`` with
    ``xi ~ (1 - phi) / phi`` and ``phi ~ 0.35``, whatever the noise level, because ``eta``
    normalises the error by its own running mean square. The memory per direction is then
    short (``nu = phi / (1 - phi)``, below one sample): the estimator re-converges within
    tens of samples after a parameter jump, but its parameter error in steady state was
    about five times the noise standard deviation, far above that of RLS with
    ``lambda = 1``.

    Parameters
    ----------
    structure : ArxStructure
        Model orders and delay.
    rho : float
        Constant of the factor formula, > 0 (default 0.99).
    adf_order : {'delayed', 'current'}
        When the new factor is applied (see above).
    adf_formula : {'book', 'kulhavy'}
        Factor formula of step 6.
    phi_min : float
        Lower clamp of ``phi`` in [1e-8, 1] (default 1e-8). ``phi_min = 1`` freezes
        ``phi`` at 1, which makes the estimator exactly RLS with ``lambda = 1`` (for tests
        and diagnosis).
    xi_min : float
        Step 3 is skipped when ``xi <= xi_min`` (>= 0, default 1e-12).
    Lam0 : float
        Initial ``Lam`` (> 0, default 0.001).
    nu0 : float
        Initial ``nu`` (>= 0, default 1e-6).
    p0, theta0, trace_max
        See :class:`~servo_ident.estimation.base.Estimator`; ``P0`` is ``C0``, the book
        suggests ``p0`` from 1e3 to 1e9.

    """

    method = 'awrls'
    OPTIONS = OPTIONS

    def __init__(self, structure: ArxStructure, *, rho: float = _D['rho'],
                 adf_order: str = _D['adf_order'], adf_formula: str = _D['adf_formula'],
                 phi_min: float = _D['phi_min'], xi_min: float = _D['xi_min'],
                 Lam0: float = _D['Lam0'], nu0: float = _D['nu0'], p0=1e6, theta0=None,
                 trace_max=None):
        self._rho = _O['rho'].validate(rho)
        self._adf_order = _O['adf_order'].validate(adf_order)
        self._adf_formula = _O['adf_formula'].validate(adf_formula)
        self._phi_min = _O['phi_min'].validate(phi_min)
        self._xi_min = _O['xi_min'].validate(xi_min)
        self._Lam0 = _O['Lam0'].validate(Lam0)
        self._nu0 = _O['nu0'].validate(nu0)
        self._delayed = adf_order == 'delayed'
        self._book = adf_formula == 'book'
        super().__init__(structure, p0=p0, theta0=theta0, trace_max=trace_max)

    @property
    def phi(self) -> float:
        """Return the latest computed factor (applied at the next sample when delayed)."""
        return self._phi

    @property
    def Lam(self) -> float:
        """Return the weighted sum of normalised squared errors."""
        return self._Lam

    @property
    def nu(self) -> float:
        """Return the effective memory length."""
        return self._nu

    def _init_method_state(self) -> None:
        self._phi = 1.0
        self._Lam = self._Lam0
        self._nu = self._nu0

    def _current_lam(self) -> float:
        return self._phi

    def _factor(self, xi: float, opx: float, nu: float, eta: float) -> float:
        """Return ``phi`` of step 6 from ``xi``, ``1 + xi``, ``nu`` and ``eta``, clamped."""
        if eta <= 1e300:
            r = (nu + 1.0) * eta / (opx + eta) - 1.0
        else:                      # eta -> inf: (nu + 1) eta / (1 + xi + eta) -> nu + 1
            r = nu
        rw = r * (xi / opx)
        if self._book:
            inv_phi = 1.0 + (1.0 + self._rho) * math.log1p(xi) + rw
        else:
            inv_phi = 1.0 + (1.0 + self._rho) * (math.log1p(xi) + rw)
        phi = 1.0 / inv_phi        # inv_phi >= 1 in exact arithmetic
        if phi > 1.0:
            return 1.0
        if phi < self._phi_min:
            return self._phi_min
        return phi

    def _adapt(self, z, y):
        """Apply one step of section 4 in the configured order and formula."""
        xi, e = self._project(z, y)
        if not (math.isfinite(xi) and math.isfinite(e) and xi >= 0.0):
            return None
        opx = 1.0 + xi
        e2 = e * e
        if self._delayed:
            phi_c = self._phi                         # phi_prev
        else:
            eta = e2 / self._Lam
            phi_c = self._factor(xi, opx, self._nu, eta)
        if xi > self._xi_min:
            eps = phi_c - (1.0 - phi_c) / xi
            c = eps / (phi_c * opx)
        else:
            c = None
        Lam = phi_c * (self._Lam + e2 / opx)
        if Lam < LAM_FLOOR:
            Lam = LAM_FLOOR
        nu = phi_c * (self._nu + 1.0)
        if self._delayed:
            phi = self._factor(xi, opx, nu, e2 / Lam)
        else:
            phi = phi_c
        if not (math.isfinite(Lam) and math.isfinite(phi)):
            return None
        if not self._commit(e / opx, c):
            return None
        self._Lam = Lam
        self._nu = nu
        self._phi = phi
        return phi, e

    def _method_state(self) -> dict:
        return {'phi': self._phi, 'Lam': self._Lam, 'nu': self._nu}

    def _parse_method_state(self, state: dict):
        if not isinstance(state, dict) or set(state) != {'phi', 'Lam', 'nu'}:
            raise ValueError(f'AWRLS state must have keys phi, Lam, nu, got {state!r}')
        phi, Lam, nu = (state[key] for key in ('phi', 'Lam', 'nu'))
        if not all(isinstance(v, float) and math.isfinite(v) for v in (phi, Lam, nu)):
            raise ValueError(f'AWRLS phi, Lam, nu must be finite floats, got {state!r}')
        if not (0.0 < phi <= 1.0 and Lam > 0.0 and nu >= 0.0):
            raise ValueError(f'AWRLS state out of range (phi in (0, 1], Lam > 0, nu >= 0): '
                             f'{state!r}')
        return phi, Lam, nu

    def _load_method_state(self, parsed) -> None:
        self._phi, self._Lam, self._nu = parsed
