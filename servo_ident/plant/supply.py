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
The optional regulated supply: a first-order lag towards the pressure valve's setpoint.

With ``supply_tau`` set, the supply pressure is a state that follows the setpoint
``supply_pressure`` with time constant ``tau_S`` (20-50 ms on a proportional pressure valve,
docs/plant.md eq. 5), so a setpoint change is a supply-pressure drop or rise, not a jump.
"""

from servo_ident.plant.jit import kernel


@kernel
def supply_rate(p_s: float, setpoint: float, tau: float) -> float:
    """Return ``dp_S/dt = (setpoint - p_S) / tau_S``."""
    return (setpoint - p_s) / tau
