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
Fixed-step RK4 over one sample with the command held (docs/plant.md "Integration").

Classic RK4 with ``h = T_s / substeps`` (0.1 ms by default, ``|lambda h| ~ 0.9`` for the
stiffest mode), the zero-order-held command constant over the sample. After each substep
the chamber pressures are clipped at the cavitation floor (the projection that goes with
the floor in ``chambers.pressure_rate``).

``rk4_sample`` / ``rk4_run`` are the plain-Python reference; ``rk4_sample_fast`` /
``rk4_run_fast`` are the same source compiled by numba (``jit``).
"""

import numpy as np

from servo_ident.plant import layout as L
from servo_ident.plant.dynamics import state_derivative
from servo_ident.plant.jit import compile_kernel, kernel


@kernel
def rk4_sample(x, u, p, h, n) -> None:
    """
    Advance state ``x`` in place by ``n`` RK4 steps of length ``h`` with command ``u`` held.

    Parameters
    ----------
    x : ndarray of float64
        State, overwritten with the state at the end of the sample.
    u : float
        Normalised valve command (after D/A) held over the sample.
    p : ndarray of float64
        Packed parameters (``PlantParams.packed()``).
    h : float
        Step [s].
    n : int
        Number of steps.

    """
    m = x.shape[0]
    k1 = np.empty(m)
    k2 = np.empty(m)
    k3 = np.empty(m)
    k4 = np.empty(m)
    xt = np.empty(m)
    floor = p[L.K_FLOOR]
    for _ in range(n):
        state_derivative(x, u, p, k1)
        for j in range(m):
            xt[j] = x[j] + 0.5 * h * k1[j]
        state_derivative(xt, u, p, k2)
        for j in range(m):
            xt[j] = x[j] + 0.5 * h * k2[j]
        state_derivative(xt, u, p, k3)
        for j in range(m):
            xt[j] = x[j] + h * k3[j]
        state_derivative(xt, u, p, k4)
        for j in range(m):
            x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        if x[L.P_A] < floor:
            x[L.P_A] = floor
        if x[L.P_B] < floor:
            x[L.P_B] = floor


@kernel
def rk4_run(x, commands, p, h, n, out) -> None:
    """
    Run one RK4 sample per command, writing the state at every sample instant into ``out``.

    ``out[k]`` is the state at the start of sample ``k`` (``out[0]`` = the initial ``x``);
    ``out`` has ``len(commands) + 1`` rows, the last being the final state, where ``x``
    ends too.
    """
    for k in range(commands.shape[0]):
        out[k, :] = x
        rk4_sample(x, commands[k], p, h, n)
    out[commands.shape[0], :] = x


rk4_sample_fast = compile_kernel(rk4_sample)
rk4_run_fast = compile_kernel(rk4_run)
