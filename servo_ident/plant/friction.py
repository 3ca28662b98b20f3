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


"""Piston and guide friction: Stribeck curve, smoothed sign, viscous part (docs/plant.md eq. 4)."""

import math

from servo_ident.plant.jit import kernel


@kernel
def friction_force(v: float, f_c: float, f_s: float, v_s: float, b: float,
                   v_eps: float) -> float:
    """
    Return ``F_f = [F_C + (F_S - F_C) exp(-(v / v_S)^2)] tanh(v / v_eps) + b v`` [N].

    The force opposes the motion (it enters the piston equation with a minus sign).
    """
    r = v / v_s
    return (f_c + (f_s - f_c) * math.exp(-r * r)) * math.tanh(v / v_eps) + b * v
