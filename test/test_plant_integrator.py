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
The RK4 sample step against scipy's Radau with tight tolerances (``docs/plant.md``).

The zero-order-held command is piecewise constant, so the oracle integrates sample by
sample, restarting at every sample instant, with the very right-hand side ``dynamics``.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from servo_ident.plant import dac_output, dynamics, initial_state, PlantParams, rk4_run_fast
from servo_ident.plant import layout as L


@pytest.mark.slow  # ~40 000 Radau steps in scipy's Python implementation: 10-20 s
def test_rk4_matches_radau_over_two_seconds_of_a_1hz_command():
    p = PlantParams()
    ts = p.sample_time
    n = 2000
    k = np.arange(n)
    commands = dac_output(0.5 * np.sin(2 * math.pi * 1.0 * k * ts), p.dac_bits)
    x0 = initial_state(p)
    rk4 = np.empty((n + 1, p.n_states))
    rk4_run_fast(x0.copy(), commands, p.packed(), p.substep, p.substeps, rk4)

    # absolute tolerances per state: spool, spool rate, pressures [Pa], position, velocity
    atol = np.array([1e-12, 1e-9, 1e-3, 1e-3, 1e-14, 1e-12])
    x = x0.copy()
    ref = [x.copy()]
    for i in range(n):
        sol = solve_ivp(dynamics, (i * ts, (i + 1) * ts), x, method='Radau', rtol=1e-10,
                        atol=atol, args=(float(commands[i]), p))
        assert sol.success, sol.message
        x = sol.y[:, -1]
        ref.append(x.copy())
    ref = np.array(ref)

    err = np.abs(rk4[:, L.X] - ref[:, L.X])
    travel = np.ptp(ref[:, L.X])
    print(f'position error max {err.max():.3g} m over a travel of {travel * 1e3:.1f} mm, '
          f'pressure error max {np.abs(rk4[:, 2:4] - ref[:, 2:4]).max():.3g} Pa')
    assert travel > 0.05  # the command did move the piston a good part of the stroke
    assert err.max() < 1e-8
    assert np.abs(rk4[:, L.V] - ref[:, L.V]).max() < 1e-6
