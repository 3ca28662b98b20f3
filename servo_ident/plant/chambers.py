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


"""The two cylinder chambers: volumes and pressure build-up (docs/plant.md eq. 3)."""

from servo_ident.plant.jit import kernel


@kernel
def chamber_volumes(x: float, area_a: float, area_b: float, stroke: float,
                    v_a0: float, v_b0: float):
    """Return (V_A, V_B) = (V_A0 + A_A x, V_B0 + A_B (L - x)) [m^3]."""
    return v_a0 + area_a * x, v_b0 + area_b * (stroke - x)


@kernel
def net_flows(q_a: float, q_b: float, p_a: float, p_b: float, v: float,
              area_a: float, area_b: float, leakage: float):
    """
    Return the net volume flows into A and B [m^3/s].

    ``Q_A - A_A v - C_Li (p_A - p_B)`` and ``Q_B + A_B v + C_Li (p_A - p_B)``.
    """
    leak = leakage * (p_a - p_b)
    return q_a - area_a * v - leak, q_b + area_b * v + leak


@kernel
def pressure_rate(p: float, net_flow: float, volume: float, beta: float,
                  floor: float) -> float:
    """
    Return ``dp/dt = beta / V * net_flow``, held at zero at the cavitation floor.

    A chamber at or below ``floor`` whose net flow would lower its pressure further is
    cavitating: vapour fills the volume and the pressure stays put (the integrator also
    clips the state at the floor, see ``integrator``).
    """
    rate = beta / volume * net_flow
    if p <= floor and rate < 0.0:
        return 0.0
    return rate
