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

"""The paper's time-varying forgetting factor, WRLS (docs/estimators.md section 3)."""

import numpy as np
import pytest
from scipy.signal import lfilter

from servo_ident.estimation import ArxStructure, make_estimator, regression_matrix, run_batch

STRUCTURE = ArxStructure(na=3, nb=3, d=0)
A_TRUE = np.poly([0.85, 0.6, -0.4])
B_TRUE = np.array([0.0, 0.5, 0.4, -0.2])


def simulate(n_samples: int, seed: int, noise: float = 0.1):
    """Return u, y of A(q) y = B(q) u + e with white u and e."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n_samples)
    e = noise * rng.standard_normal(n_samples)
    return u, lfilter(B_TRUE, A_TRUE, u) + lfilter([1.0], A_TRUE, e)


def test_unit_factors_are_exactly_rls_lambda_one():
    u, y = simulate(5000, seed=21)
    wrls = make_estimator('wrls', STRUCTURE, lam0=1.0, lam_init=1.0, p0=1e4)
    rls = make_estimator('rls', STRUCTURE, lam=1.0, p0=1e4)
    tw, tr = run_batch(wrls, u, y), run_batch(rls, u, y)
    np.testing.assert_array_equal(tw.theta, tr.theta)
    np.testing.assert_array_equal(tw.error, tr.error)
    np.testing.assert_array_equal(wrls.P, rls.P)
    assert np.all(tw.lam == 1.0)


@pytest.mark.parametrize('lam0, lam_init', [(0.99, 0.95), (0.9, 0.5), (0.999, 0.98)])
def test_factor_follows_closed_form(lam0, lam_init):
    u, y = simulate(2000, seed=22)
    est = make_estimator('wrls', STRUCTURE, lam0=lam0, lam_init=lam_init)
    lam = run_batch(est, u, y).lam
    t = np.arange(1, lam.size + 1)                  # the first update uses lambda_1
    np.testing.assert_allclose(lam, 1.0 - lam0 ** t * (1.0 - lam_init), rtol=0, atol=2e-15)
    assert lam[0] == pytest.approx(lam0 * lam_init + 1.0 - lam0, abs=1e-15)
    assert np.all(np.diff(lam) >= 0.0) and np.all(lam <= 1.0)


def test_equals_batch_ls_with_time_varying_weights():
    """With lambda_t the weight of sample j at time m is prod_{i=j+1..m} lambda_i."""
    u, y = simulate(3000, seed=23)
    p0, lam0, lam_init = 200.0, 0.98, 0.9
    theta0 = np.random.default_rng(24).standard_normal(STRUCTURE.n_params)
    est = make_estimator('wrls', STRUCTURE, lam0=lam0, lam_init=lam_init, p0=p0, theta0=theta0)
    trace = run_batch(est, u, y)
    Z, target = regression_matrix(STRUCTURE, u, y)
    lam = 1.0 - lam0 ** np.arange(1, Z.shape[0] + 1) * (1.0 - lam_init)
    log_lam = np.log(lam)
    for m in (3, 40, 400, Z.shape[0]):
        # weight of sample j (1-based) at time m: exp(sum_{i=j+1..m} log lambda_i)
        tail = np.concatenate([np.cumsum(log_lam[:m][::-1])[::-1][1:], [0.0]])
        w = np.sqrt(np.exp(tail))
        prior = np.sqrt(np.exp(log_lam[:m].sum()) / p0)
        M = np.vstack([Z[:m] * w[:, None], prior * np.eye(STRUCTURE.n_params)])
        rhs = np.concatenate([target[:m] * w, prior * theta0])
        theta_ls = np.linalg.lstsq(M, rhs, rcond=None)[0]
        err = np.linalg.norm(trace.theta[m - 1] - theta_ls) / np.linalg.norm(theta_ls)
        assert err <= 1e-9, m


def test_factor_tends_to_one_and_freeze_holds_it():
    u, y = simulate(4000, seed=25)
    est = make_estimator('wrls', STRUCTURE)
    run_batch(est, u[:100], y[:100])
    lam_now = est.lam
    est.freeze()
    frozen = run_batch(est, u[100:200], y[100:200])
    assert np.all(frozen.lam == lam_now) and est.lam == lam_now
    est.unfreeze()
    after = run_batch(est, u[200:], y[200:])
    assert after.lam[0] == pytest.approx(0.99 * lam_now + 0.01, abs=1e-15)
    assert after.lam[-1] == 1.0                   # the deficit has decayed to exactly 0


@pytest.mark.parametrize('kwargs, reason', [
    ({'lam0': 0.0}, r'lam0 must be in \(0, 1\]'),
    ({'lam0': 1.01}, r'lam0 must be in \(0, 1\]'),
    ({'lam_init': 0.0}, r'lam_init must be in \(0, 1\]'),
    ({'lam_init': 1.5}, r'lam_init must be in \(0, 1\]'),
    ({'lam': 0.99}, "option 'lam' does not apply to method 'wrls'"),
])
def test_invalid_arguments(kwargs, reason):
    with pytest.raises(ValueError, match=reason):
        make_estimator('wrls', STRUCTURE, **kwargs)
