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
The small-signal model and the paper's order finding: ARX(3) fits, ARX(2) does not.

Issue 3, deliverable 3: linearise around mid-stroke, sample the linear model's response to a
PRBS, identify ARX models of order 2 and 3 with RLS (lambda = 1) and compare them on
validation data.
"""

import math

import numpy as np
import pytest
from scipy import signal

from servo_ident.estimation import ArxStructure, make_estimator, run_batch
from servo_ident.estimation.validation import autocorrelation, one_step_prediction, rms
from servo_ident.plant import (dynamics, linearise, operating_point, PlantParams,
                               rk4_run_fast)
from servo_ident.plant import layout as L
from servo_ident.signals import Prbs

P = PlantParams()


def test_operating_point_is_a_resting_equilibrium():
    x_op, u_op = operating_point(P)
    assert x_op[L.X] == P.stroke / 2 and x_op[L.V] == 0.0
    rest = P.replace(friction_coulomb=0.0, friction_static=0.0)
    dx = dynamics(0.0, x_op, u_op, rest)
    assert np.max(np.abs(dx[[L.P_A, L.P_B]])) < 1e-3     # Pa/s
    assert abs(dx[L.V]) < 1e-9
    # the symmetric point of a critically lapped valve, the spool carrying the leakage
    assert x_op[L.P_A] + x_op[L.P_B] == pytest.approx(P.supply_pressure, rel=1e-6)
    assert x_op[L.P_A] * P.area_a - x_op[L.P_B] * P.area_b == pytest.approx(P.load_force)
    assert -2e-3 < u_op < 0.0
    x0, u0 = operating_point(P.replace(leakage=0.0))
    assert u0 == 0.0 and x0[L.P_A] + x0[L.P_B] == pytest.approx(P.supply_pressure)


def test_linear_model_has_integrator_resonance_and_spool():
    model = linearise(P)
    poles = model.poles()
    w_h = P.natural_frequency()
    assert np.min(np.abs(poles)) < 1e-6                                  # the integrator
    hydraulic = poles[np.argmin(np.abs(np.abs(poles) - w_h))]
    assert abs(abs(hydraulic) - w_h) < 0.01 * w_h
    assert -hydraulic.real / abs(hydraulic) < 0.05
    assert np.sum(np.isclose(np.abs(poles), P.spool_wn, rtol=1e-6)) == 2  # the spool pair


def test_linear_model_predicts_the_small_signal_nonlinear_response():
    rest = P.replace(friction_coulomb=0.0, friction_static=0.0)
    model = linearise(rest)
    du = Prbs(amplitude=4e-4, clock=2e-3, order=9, seed=3).sample(400, P.sample_time)
    out = np.empty((401, rest.n_states))
    rk4_run_fast(model.x_op.copy(), model.u_op + du, rest.packed(), rest.substep,
                 rest.substeps, out)
    ad, bd, cd, dd = model.discretise(P.sample_time)
    _, y_lin, _ = signal.dlsim((ad, bd, cd, dd, P.sample_time), du)
    y_nl = out[:-1, L.X] - model.x_op[L.X]
    print(f'small-signal travel {np.ptp(y_nl) * 1e6:.2f} um, linear-model error '
          f'{np.max(np.abs(y_nl - y_lin.ravel())) * 1e6:.4f} um')
    assert np.max(np.abs(y_nl - y_lin.ravel())) < 0.01 * np.ptp(y_nl)


def _identify(u, y, order, n_est):
    """Fit ARX(order, order, d=0) with RLS (lambda 1) on the first n_est samples."""
    structure = ArxStructure(na=order, nb=order, d=0)
    est = make_estimator('rls', structure, lam=1.0)
    run_batch(est, u[:n_est], y[:n_est])
    return structure, est.theta


def test_arx3_fits_the_linearised_stand_clearly_better_than_arx2():
    model = linearise(P)
    ad, bd, cd, dd = model.discretise(P.sample_time)
    n = 6000
    u = Prbs(amplitude=0.02, clock=2e-3, order=11, seed=1).sample(2 * n, P.sample_time)
    _, y, _ = signal.dlsim((ad, bd, cd, dd, P.sample_time), u)
    # position in micrometres: RLS starts from P0 = 1e6 I, an uninformative prior only when
    # the regressors are not tiny (metres would make it dominate the a-parameters)
    y = y.ravel() * 1e6
    result = {}
    for order in (2, 3):
        structure, theta = _identify(u, y, order, n)
        e = y[n:][structure.first_update:] - one_step_prediction(u[n:], y[n:], theta, structure)
        result[order] = (rms(e), autocorrelation(e).fraction_outside, theta)
    scale = rms(np.diff(y[n:]))
    for order, (err, outside, _) in result.items():
        print(f'ARX({order}): one-step RMS error {err:.4f} um ({err / scale:.4f} of the '
              f'per-sample change), autocorrelation lags outside 99 % bounds {outside:.2f}')
    assert result[2][0] > 5.0 * result[3][0]
    assert result[2][1] > result[3][1] + 0.3
    # ARX(3) recovers the structure: an integrator and the hydraulic resonance
    poles = np.roots(np.r_[1.0, result[3][2][:3]])
    real = poles[np.argmin(np.abs(poles.imag))]
    pair = poles[np.argmax(poles.imag)]
    f_pair = np.angle(pair) / (2 * math.pi * P.sample_time)
    print(f'ARX(3) poles: {real:.5f}, |pair| {abs(pair):.5f} at {f_pair:.2f} Hz')
    assert abs(real - 1.0) < 2e-3
    f_h = P.natural_frequency() / (2 * math.pi)
    assert abs(f_pair - f_h) < 0.05 * f_h
