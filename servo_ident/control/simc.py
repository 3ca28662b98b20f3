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
Skogestad's SIMC PI for an integrating plant (docs/tuning.md, rules).

The identified model is read as ``k' e^(-theta s) / s``: with ``A = (1 - z^-1) A~``
(:meth:`ArxModel.integrator_split`) the velocity gain is ``k' = B(1) / (T0 A~(1))``, and the
effective delay ``theta`` defaults to ``(d + 1/2) T0`` (the extra delay plus the half sample
of the zero-order hold; pass ``delay`` to add lags the model hides). Then
``K_c = 1 / (k' (tau_c + theta))``, ``tau_I = 4 (tau_c + theta)``, no derivative.

Without the delay the continuous loop has the double pole ``s = -1 / (2 (tau_c + theta))``
(``s^2 + s/T + 1/(4 T^2)`` with ``T = tau_c + theta``), which the discrete loop of the
identified integrator reproduces for ``T >> T0``; ``Design.poles`` holds its z-plane image.

``tau_c`` is SIMC's tuning knob. SIMC's "tight" choice ``tau_c = theta`` ignores the
hydraulic resonance, which with its light damping caps the loop gain far lower (the gain
margin of a proportional loop on the cylinder is ~40-90). ``tau_c=None`` (default) therefore
takes the larger of ``theta`` and the value that leaves the proportional part a gain margin
of ``gain_margin`` against the identified model's ultimate gain: ``K_c <= K_u / gain_margin``.
"""

import math
from typing import Optional

from servo_ident.control.design import Design, DesignRejected
from servo_ident.control.model import ArxModel
from servo_ident.control.ziegler_nichols import ultimate_point
from servo_ident.estimation.base import check_float

RULE = 'simc'
DEFAULT_GAIN_MARGIN = 3.0
DEFAULT_INTEGRATING_TOL = 1e-2


def simc(model: ArxModel, *, tau_c: Optional[float] = None,
         gain_margin: float = DEFAULT_GAIN_MARGIN, delay: Optional[float] = None,
         integrating_tol: float = DEFAULT_INTEGRATING_TOL) -> Design:
    """
    Return the SIMC PI for the integrating ``model`` (module docstring).

    Parameters
    ----------
    model : ArxModel
        Identified model.
    tau_c : float or None
        Desired closed-loop time constant [s] (> 0); None: chosen from ``gain_margin``.
    gain_margin : float
        Gain margin (> 1) kept by the automatic ``tau_c``.
    delay : float or None
        Effective delay ``theta`` [s] (>= 0); None: ``(d + 1/2) T0``.
    integrating_tol : float
        A model that is not integrating within this tolerance is refused.

    """
    if tau_c is not None:
        tau_c = check_float('tau_c', tau_c, low=0.0)
    gain_margin = check_float('gain_margin', gain_margin, low=1.0)
    T0 = model.T0
    theta = ((model.d + 0.5) * T0 if delay is None
             else check_float('delay', delay, low=0.0, low_open=False))
    integrating_tol = check_float('integrating_tol', integrating_tol, low=0.0, low_open=False)
    if not model.is_integrating(integrating_tol):
        raise DesignRejected(RULE, f'not an integrating model (|A(1)/A~(1)| = '
                                   f'{model.integrating_measure:.3g} > {integrating_tol:.3g})')
    tilde, _ = model.integrator_split()
    k_vel = model.b_at_one / (T0 * float(tilde.sum()))
    if not (math.isfinite(k_vel) and k_vel != 0.0):
        raise DesignRejected(RULE, f"velocity gain k' = {k_vel:.3g} is not usable")
    if tau_c is None:
        try:
            K_u = ultimate_point(model, RULE).K_u
        except DesignRejected:
            K_u = math.inf
        tau_c = max(theta, gain_margin / (abs(k_vel) * K_u) - theta)
    T = tau_c + theta
    K_c = 1.0 / (k_vel * T)
    tau_I = 4.0 * T
    pole = math.exp(-T0 / (2.0 * T))
    return Design.from_gains(K_c, K_c / tau_I, 0.0, T0, rule=RULE,
                             targets={'tau_c': tau_c, 'theta': theta, 'k_velocity': k_vel,
                                      'gain_margin': gain_margin},
                             poles=(pole, pole))
