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


"""Turbulent flow through the four metering edges, smoothed square root (docs/plant.md eq. 2)."""

from servo_ident.plant.jit import kernel


@kernel
def smoothed_root(dp: float, dp_tr: float) -> float:
    """
    Return ``R(dp) = dp / (dp^2 + dp_tr^2)^(1/4)``.

    ``R`` tends to ``sign(dp) sqrt(|dp|)`` for ``|dp| >> dp_tr`` and is linear with slope
    ``1 / sqrt(dp_tr)`` near zero, which keeps the chamber equations Lipschitz.
    """
    return dp / (dp * dp + dp_tr * dp_tr) ** 0.25


@kernel
def metering_flows(opening: float, p_a: float, p_b: float, p_s: float, p_t: float,
                   kv: float, dp_tr: float):
    """
    Return the flows (Q_A, Q_B) [m^3/s] into chambers A and B.

    ``opening >= 0`` connects P->A and B->T: ``Q_A = K_v s R(p_S - p_A)``,
    ``Q_B = -K_v s R(p_B - p_T)``; ``opening < 0`` connects A->T and P->B:
    ``Q_A = K_v s R(p_A - p_T)``, ``Q_B = -K_v s R(p_S - p_B)``.
    """
    if opening >= 0.0:
        q_a = kv * opening * smoothed_root(p_s - p_a, dp_tr)
        q_b = -kv * opening * smoothed_root(p_b - p_t, dp_tr)
    else:
        q_a = kv * opening * smoothed_root(p_a - p_t, dp_tr)
        q_b = -kv * opening * smoothed_root(p_s - p_b, dp_tr)
    return q_a, q_b
