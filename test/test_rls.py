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

"""RLS with constant forgetting against batch weighted least squares (docs/estimators.md s. 2)."""

import numpy as np
import pytest
from scipy.signal import lfilter

from servo_ident.estimation import ArxStructure, make_estimator, RLS, run_batch

STRUCTURE = ArxStructure(na=3, nb=3, d=0)
A_TRUE = np.poly([0.8, 0.5 + 0.3j, 0.5 - 0.3j]).real       # stable ARX(3)
B_TRUE = np.array([0.0, 1.0, -0.6, 0.3])


def simulate(n_samples: int, seed: int, noise: float = 0.1):
    """Return u, y of A(q) y = B(q) u + e with white u and e (lfilter, independent of us)."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n_samples)
    e = noise * rng.standard_normal(n_samples)
    return u, lfilter(B_TRUE, A_TRUE, u) + lfilter([1.0], A_TRUE, e)


def hand_rows(u, y, na, nb, d):
    """Return the regressors and targets, built sample by sample (oracle side)."""
    t0 = max(na, nb + d)
    Z = np.array([[-y[t - i] for i in range(1, na + 1)] + [u[t - d - j] for j in range(1, nb + 1)]
                  for t in range(t0, len(y))])
    return Z, np.asarray(y[t0:])


def weighted_ls(Z, target, lam, p0, theta0):
    """
    Return argmin sum lam^(m-j) e_j^2 + lam^m (th - th0)' P0^-1 (th - th0) and its P.

    Solved as one stacked, square-root weighted least-squares problem (lstsq), and the
    covariance as the inverse of the weighted information matrix.
    """
    m, n = Z.shape
    w = np.sqrt(lam ** np.arange(m - 1, -1, -1, dtype=float))
    prior = np.sqrt(lam ** m / p0)
    M = np.vstack([Z * w[:, None], prior * np.eye(n)])
    rhs = np.concatenate([target * w, prior * theta0])
    theta = np.linalg.lstsq(M, rhs, rcond=None)[0]
    return theta, np.linalg.inv(M.T @ M)


def rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


@pytest.mark.parametrize('lam', [1.0, 0.995])
def test_equals_batch_weighted_regularised_ls(lam):
    """Section 2 exactness: the recursion is the weighted, regularised batch solution."""
    u, y = simulate(12000, seed=11)
    p0 = 300.0
    theta0 = np.random.default_rng(12).standard_normal(STRUCTURE.n_params)
    est = make_estimator('rls', STRUCTURE, lam=lam, p0=p0, theta0=theta0)
    trace = run_batch(est, u, y)
    Z, target = hand_rows(u, y, 3, 3, 0)
    assert trace.k[0] == 3 and len(trace) == Z.shape[0]
    for m in (5, 50, 700, 4000, Z.shape[0]):
        theta_ls, P_ls = weighted_ls(Z[:m], target[:m], lam, p0, theta0)
        assert rel(trace.theta[m - 1], theta_ls) <= 1e-9, m
    assert rel(est.P, P_ls) <= 1e-9
    # the estimate is also the truth to noise level
    truth = np.r_[A_TRUE[1:], B_TRUE[1:]]
    assert np.abs(est.theta - truth).max() < (0.03 if lam == 1.0 else 0.15)


def test_errors_and_lam_reported():
    u, y = simulate(300, seed=3)
    est = make_estimator('rls', STRUCTURE, lam=0.97, p0=100.0)
    trace = run_batch(est, u, y)
    Z, target = hand_rows(u, y, 3, 3, 0)
    assert np.all(trace.lam == 0.97)
    prior = np.vstack([np.zeros(STRUCTURE.n_params), trace.theta[:-1]])
    np.testing.assert_allclose(trace.error, target - np.sum(Z * prior, axis=1), rtol=0,
                               atol=1e-12)


def test_covariance_stays_exactly_symmetric():
    u, y = simulate(20000, seed=5)
    est = make_estimator('rls', STRUCTURE, lam=0.98)
    run_batch(est, u, y)
    np.testing.assert_array_equal(est.P, est.P.T)
    np.linalg.cholesky(est.P)


def test_trace_bound_stops_windup():
    """Section 2 numerics: lam < 1 with a constant input winds P up; the bound caps it."""
    u, y = simulate(3000, seed=9, noise=0.0)
    u[500:] = 1.0
    y[500:] = y[499]                       # a flat, unexcited stretch
    free = make_estimator('rls', STRUCTURE, lam=0.98, p0=10.0)
    run_batch(free, u, y)
    assert free.trace > 1e12 and free.n_bound == 0
    bounded = make_estimator('rls', STRUCTURE, lam=0.98, p0=10.0, trace_max=1e3)
    run_batch(bounded, u, y)
    assert bounded.trace <= 1e3 * (1 + 1e-12)
    assert bounded.n_bound > 2000


def test_rejects_update_that_would_overflow():
    """Finite scalars but an overflowing theta: rejected, counted, state bit-identical."""
    est = make_estimator('rls', ArxStructure(na=1, nb=1))
    state = est.state_dict()
    state['theta'] = [0.0, 1.5e308]
    state['P'] = [[1.0, 0.9], [0.9, 1.0]]
    est.load_state(state)
    before = est.state_dict()
    with np.errstate(over='ignore'):        # numpy reports the overflow it detected
        assert est.step([1.0, 0.0], 1e308) is None
    assert est.n_rejected == 1
    after = est.state_dict()
    assert after.pop('counters')['n_rejected'] == 1
    before.pop('counters')
    assert after == before
    assert est.step([1.0, 0.0], 1.0) is not None


@pytest.mark.parametrize('kwargs, reason', [
    ({'lam': 0.0}, r'lam must be in \(0, 1\], got 0.0'),
    ({'lam': 1.5}, r'lam must be in \(0, 1\], got 1.5'),
    ({'lam': float('nan')}, 'lam must be in'),
    ({'lam': 'one'}, 'lam must be a real number'),
    ({'p0': 0.0}, r'p0 must be in \(0, inf\]'),
    ({'p0': [1.0, 2.0]}, 'p0 must have length 6'),
    ({'p0': [1.0, 1.0, 1.0, 1.0, 1.0, -1.0]}, r'p0 must be all in \(0, inf\]'),
    ({'theta0': [0.0] * 5}, 'theta0 must have length 6'),
    ({'theta0': [0.0] * 5 + [np.inf]}, 'theta0 must be finite'),
    ({'trace_max': -1.0}, 'trace_max must be in'),
    ({'forgetting': 0.9}, "option 'forgetting' does not apply to method 'rls'"),
])
def test_invalid_arguments(kwargs, reason):
    with pytest.raises(ValueError, match=reason):
        make_estimator('rls', STRUCTURE, **kwargs)


def test_diagonal_p0():
    est = RLS(STRUCTURE, p0=[1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    np.testing.assert_array_equal(est.P, np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]))


def read_actuator(path):
    data = np.loadtxt(path, delimiter=',', skiprows=1)
    return data[:512, 1], data[:512, 2]        # u = valve opening, p = oil pressure


# Reference LS fit of the issue, "ARX(3,2,1)" in MATLAB's [na nb nk] sense: nk = 1 is the
# one-sample delay of b1 z^-1, which is d = 0 in our convention (nk = d + 1).
REFERENCE_THETA = np.array([-1.627939, 0.482985, 0.204824, -0.676455, 0.577403])


def test_real_data_reproduces_batch_ls(hydraulic_csv):
    u, y = read_actuator(hydraulic_csv)
    Z, target = hand_rows(u, y, 3, 2, 0)
    theta_ls = np.linalg.lstsq(Z, target, rcond=None)[0]
    np.testing.assert_allclose(theta_ls, REFERENCE_THETA, rtol=0, atol=1e-6)
    Z1, target1 = hand_rows(u, y, 3, 2, 1)          # d = 1 is a different model
    assert np.abs(np.linalg.lstsq(Z1, target1, rcond=None)[0] - REFERENCE_THETA).max() > 0.1

    est = make_estimator('rls', ArxStructure(na=3, nb=2, d=0), lam=1.0, p0=1e6)
    trace = run_batch(est, u, y)
    assert len(trace) == 509 and trace.k[0] == 3
    assert rel(est.theta, theta_ls) < 1e-5
    np.testing.assert_allclose(est.theta, REFERENCE_THETA, rtol=0, atol=1e-4)
    theta_reg, _ = weighted_ls(Z, target, 1.0, 1e6, np.zeros(5))
    assert rel(est.theta, theta_reg) < 1e-8
