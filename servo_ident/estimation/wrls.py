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

"""WRLS: the paper's RLS with a time-varying factor (``docs/estimators.md`` section 3)."""

from servo_ident.estimation.regressor import ArxStructure
from servo_ident.estimation.rls import RLS
from servo_ident.options import by_name, defaults, Option

OPTIONS = (
    Option('lam0', 0.99, 0.0, 1.0, '1',
           'rate of lambda_t = lam0 lambda_{t-1} + 1 - lam0 towards 1', param='lambda0'),
    Option('lam_init', 0.95, 0.0, 1.0, '1', 'initial factor lambda_0', param='lambda_init'),
)
"""Options of :class:`WRLS` (``docs/estimators.md`` section 3)."""
_D = defaults(OPTIONS)
_O = by_name(OPTIONS)


class WRLS(RLS):
    """
    RLS whose factor rises towards 1, section 3.

    Before each update ``lambda_t = lam0 * lambda_{t-1} + (1 - lam0)``, starting from
    ``lambda_0 = lam_init``, so the first update already uses ``lambda_1`` and
    ``lambda_t = 1 - lam0^t (1 - lam_init)``. Then the section-2 step runs with
    ``lambda_t``. This forgets the poor initial estimate quickly and then becomes RLS with
    ``lambda = 1``: it does not track late changes. ``lam0 = lam_init = 1`` is exactly RLS
    with ``lambda = 1``.

    The recursion is carried in the deficit ``delta_t = 1 - lambda_t = lam0 delta_{t-1}``
    (the same recursion, rearranged): iterating ``lam0 lambda + (1 - lam0)`` in floating
    point stalls a few ulps below 1, while the deficit decays to exactly 0, so the estimator
    does become RLS with ``lambda = 1``.

    Parameters
    ----------
    structure : ArxStructure
        Model orders and delay.
    lam0 : float
        Rate in (0, 1] at which ``lambda_t`` approaches 1 (default 0.99).
    lam_init : float
        Initial factor ``lambda_0`` in (0, 1] (default 0.95).
    p0, theta0, trace_max
        See :class:`~servo_ident.estimation.base.Estimator`.

    """

    method = 'wrls'
    OPTIONS = OPTIONS

    def __init__(self, structure: ArxStructure, *, lam0: float = _D['lam0'],
                 lam_init: float = _D['lam_init'], p0=1e6, theta0=None, trace_max=None):
        self._lam0 = _O['lam0'].validate(lam0)
        self._lam_init = _O['lam_init'].validate(lam_init)
        super().__init__(structure, lam=self._lam_init, p0=p0, theta0=theta0,
                         trace_max=trace_max)

    def _init_method_state(self) -> None:
        self._deficit = 1.0 - self._lam_init

    def _current_lam(self) -> float:
        return 1.0 - self._deficit

    def _next_lam(self) -> float:
        return 1.0 - self._lam0 * self._deficit

    def _lam_used(self, lam: float) -> None:
        self._deficit *= self._lam0

    def _method_state(self) -> dict:
        return {'deficit': self._deficit}

    def _parse_method_state(self, state: dict):
        if not isinstance(state, dict) or set(state) != {'deficit'}:
            raise ValueError(f'WRLS state must be {{"deficit": float}}, got {state!r}')
        deficit = state['deficit']
        if not (isinstance(deficit, float) and 0.0 <= deficit < 1.0):
            raise ValueError(f'WRLS deficit (1 - lambda) must be a float in [0, 1), '
                             f'got {deficit!r}')
        return deficit

    def _load_method_state(self, parsed) -> None:
        self._deficit = parsed
