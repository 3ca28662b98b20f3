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


"""The cylinder's end stops: a spring and damper acting only while the piston penetrates."""

from servo_ident.plant.jit import kernel


@kernel
def endstop_force(x: float, v: float, stroke: float, k: float, c: float) -> float:
    """
    Return the end-stop force [N], positive against extension (like the load force).

    Beyond the extended end (``x > L``) the stop pushes back with ``k (x - L) + c v``;
    below the retracted end (``x < 0``) with ``k x + c v``. The stop can only push, never
    pull: on the way out of the stop the damper term is cut off where it would.
    """
    if x > stroke:
        return max(k * (x - stroke) + c * v, 0.0)
    if x < 0.0:
        return min(k * x + c * v, 0.0)
    return 0.0
