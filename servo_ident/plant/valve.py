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
The proportional valve's spool: its dynamics and its metering opening (docs/plant.md eq. 1).

The command ``u`` reaching these functions is already normalised (``u / u_max``, -1..1).
"""

import math

from servo_ident.plant.jit import kernel


@kernel
def spool_rates(s: float, s_dot: float, u: float, order: float, wn: float, zeta: float,
                tau: float):
    """
    Return the time derivatives (ds/dt, d s_dot/dt) of the spool.

    Second order (``order == 2``): ``s'' = w_v^2 (u - s) - 2 z_v w_v s'``. First order:
    ``tau_v s' = u - s``, and the spool-velocity state is not used (its rate is 0).
    """
    if order == 2.0:
        return s_dot, wn * wn * (u - s) - 2.0 * zeta * wn * s_dot
    return (u - s) / tau, 0.0


@kernel
def metering_opening(s: float, overlap: float) -> float:
    """
    Return the effective opening of the metering edges, -1..1, for spool position ``s``.

    The opening saturates at the full port (``|s| <= 1``; the second-order spool may
    overshoot its nominal travel, the ports are then simply fully open) and the overlap dead
    band ``s0`` applies: ``s_eff = sign(s) max(|s| - s0, 0) / (1 - s0)``.
    """
    travel = min(abs(s), 1.0)
    if travel <= overlap:
        return 0.0
    return math.copysign((travel - overlap) / (1.0 - overlap), s)
