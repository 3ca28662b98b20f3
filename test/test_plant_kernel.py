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


"""The compiled kernels against the plain-Python reference of the same equations."""

import numpy as np
import pytest

from servo_ident.plant import (dynamics, dynamics_reference, HAVE_NUMBA, initial_state,
                               PlantParams, rk4_run, rk4_run_fast, rk4_sample, rk4_sample_fast)
from servo_ident.plant import layout as L
from servo_ident.plant.jit import SOURCE_DIGEST

pytestmark = pytest.mark.skipif(not HAVE_NUMBA, reason='numba not installed')

PARAMS = [PlantParams(), PlantParams(spool_order=1, overlap=0.1, supply_tau=0.03,
                                     pressure_floor=-5e4, leakage=0.0)]


def _random_states(params, rng, n):
    """Return states spread over the physical range, including end-stop penetration."""
    x = np.empty((n, params.n_states))
    x[:, L.S] = rng.uniform(-1.1, 1.1, n)
    x[:, L.S_DOT] = rng.uniform(-300.0, 300.0, n)
    x[:, L.P_A] = rng.uniform(-5e4, 1.2e7, n)
    x[:, L.P_B] = rng.uniform(-5e4, 1.2e7, n)
    x[:, L.X] = rng.uniform(-1e-3, params.stroke + 1e-3, n)
    x[:, L.V] = rng.uniform(-0.6, 0.6, n)
    if params.regulated_supply:
        x[:, L.P_S] = rng.uniform(5e6, 1.5e7, n)
    return x


@pytest.mark.parametrize('params', PARAMS)
def test_compiled_right_hand_side_equals_the_reference(params):
    rng = np.random.default_rng(11)
    states = _random_states(params, rng, 500)
    commands = rng.uniform(-1.0, 1.0, 500)
    worst = 0.0
    for x, u in zip(states, commands):
        fast = dynamics(0.0, x, u, params)
        ref = dynamics_reference(0.0, x, u, params)
        scale = np.maximum(np.abs(ref), 1.0)
        worst = max(worst, float(np.max(np.abs(fast - ref) / scale)))
    assert worst < 1e-12


@pytest.mark.parametrize('params', PARAMS)
def test_compiled_rk4_sample_equals_the_reference(params):
    rng = np.random.default_rng(12)
    p = params.packed()
    for x0, u in zip(_random_states(params, rng, 20), rng.uniform(-1.0, 1.0, 20)):
        x0[L.P_A] = abs(x0[L.P_A])
        x0[L.P_B] = abs(x0[L.P_B])
        a, b = x0.copy(), x0.copy()
        rk4_sample_fast(a, float(u), p, params.substep, params.substeps)
        rk4_sample(b, float(u), p, params.substep, params.substeps)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)


def test_compiled_run_equals_sample_by_sample_reference():
    params = PlantParams()
    p = params.packed()
    commands = np.random.default_rng(13).uniform(-1.0, 1.0, 50)
    x = initial_state(params)
    out = np.empty((51, params.n_states))
    rk4_run_fast(x, commands, p, params.substep, params.substeps, out)
    ref_x = initial_state(params)
    ref = np.empty_like(out)
    rk4_run(ref_x, commands, p, params.substep, params.substeps, ref)
    np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(out[-1], x)


def test_cache_entry_is_named_after_the_source_digest():
    # numba's cache watches only the kernel's own file; the digest in the name makes an edit
    # of any physics module compile afresh (jit.py)
    assert rk4_sample_fast.py_func.__qualname__ == f'rk4_sample_{SOURCE_DIGEST}'
    assert rk4_sample.__qualname__ == 'rk4_sample'
