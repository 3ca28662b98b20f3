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
Index names of the state vector and of the packed parameter vector.

State (docs/plant.md "States and equations"): ``x = [s, s_dot, p_A, p_B, x, v]``, plus the
supply pressure ``p_S`` as a seventh state when the supply is regulated. The packed
parameter vector is what :meth:`PlantParams.packed` builds and the compiled kernels read.
"""

# state vector
S = 0            #: spool position, normalised (-1..1)
S_DOT = 1        #: spool velocity [1/s] (stays 0 with the first-order spool)
P_A = 2          #: chamber A (piston side) pressure [Pa]
P_B = 3          #: chamber B (rod side) pressure [Pa]
X = 4            #: piston position [m], 0 = retracted
V = 5            #: piston velocity [m/s]
P_S = 6          #: supply pressure [Pa] (regulated supply only)
N_STATES = 6     #: states without the regulated supply
STATE_NAMES = ('s', 's_dot', 'p_a', 'p_b', 'x', 'v', 'p_s')

# packed parameter vector
K_AREA_A = 0
K_AREA_B = 1
K_STROKE = 2
K_VOL_A0 = 3
K_VOL_B0 = 4
K_BETA = 5
K_LEAK = 6
K_MASS = 7
K_LOAD = 8
K_SUPPLY = 9
K_TANK = 10
K_FLOOR = 11
K_SUPPLY_TAU = 12   #: 0 = constant supply
K_KV = 13
K_DP_TR = 14
K_ORDER = 15
K_WN = 16
K_ZETA = 17
K_TAU = 18
K_OVERLAP = 19
K_FC = 20
K_FS = 21
K_VS = 22
K_B = 23
K_VEPS = 24
K_KES = 25
K_CES = 26
N_PACKED = 27
