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

"""AWRLS, adaptive directional forgetting (docs/estimators.md section 4)."""

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from servo_ident.estimation import ArxStructure, AWRLS, make_estimator, run_batch

STRUCTURE = ArxStructure(na=3, nb=3, d=0)
A1 = np.poly([0.8, 0.5 + 0.3j, 0.5 - 0.3j]).real
B1 = np.array([0.0, 1.0, -0.6, 0.3])
A2 = np.poly([0.6, 0.2 + 0.5j, 0.2 - 0.5j]).real
B2 = np.array([0.0, 0.5, 0.4, -0.2])
THETA1 = np.r_[A1[1:], B1[1:]]
THETA2 = np.r_[A2[1:], B2[1:]]
VARIANTS = [(order, formula) for order in ('delayed', 'current')
            for formula in ('book', 'kulhavy')]


def simulate(u, noise, seed):
    """Return y of A1(q) y = B1(q) u + e (lfilter)."""
    e = noise * np.random.default_rng(seed).standard_normal(u.size)
    return lfilter(B1, A1, u) + lfilter([1.0], A1, e)


def poor_excitation(n_samples, seed):
    """Return u, y: white input, a constant input for the middle 60 %, white input again."""
    u = np.random.default_rng(seed).standard_normal(n_samples)
    u[n_samples // 5:4 * n_samples // 5] = 1.0
    return u, simulate(u, 1e-3, seed + 1)


def reference_awrls(z_rows, targets, p0, order, formula, rho=0.99):
    """Return theta, C and phi per step: section 4 written out with the 1/eps form."""
    n = z_rows.shape[1]
    theta, C = np.zeros(n), p0 * np.eye(n)
    phi, Lam, nu = 1.0, 0.001, 1e-6
    out = []

    def factor(xi, nu_, eta):
        r = (nu_ + 1) * eta / (1 + xi + eta) - 1
        w = xi / (1 + xi)
        if formula == 'book':
            return 1 / (1 + (1 + rho) * math.log(1 + xi) + r * w)
        return 1 / (1 + (1 + rho) * (math.log(1 + xi) + r * w))

    for z, y in zip(z_rows, targets):
        e = y - z @ theta
        g = C @ z
        xi = z @ g
        theta = theta + g * e / (1 + xi)
        if order == 'current':
            phi = factor(xi, nu, e ** 2 / Lam)
        eps = phi - (1 - phi) / xi
        C = C - np.outer(g, g) / (1 / eps + xi)
        Lam = phi * (Lam + e ** 2 / (1 + xi))
        nu = phi * (nu + 1)
        if order == 'delayed':
            phi = factor(xi, nu, e ** 2 / Lam)
        out.append((theta.copy(), C.copy(), phi))
    return out


@pytest.mark.parametrize('order, formula', VARIANTS)
def test_matches_written_out_reference(order, formula):
    u = np.random.default_rng(50).standard_normal(400)
    y = simulate(u, 0.05, 51)
    est = make_estimator('awrls', STRUCTURE, p0=100.0, adf_order=order, adf_formula=formula)
    z_rows, targets, got = [], [], []
    for ui, yi in zip(u, y):
        z = est.regressor()
        upd = est.update(ui, yi)
        if upd is not None:
            z_rows.append(z)
            targets.append(yi)
            got.append((upd.theta, est.P.copy(), upd.lam))
    ref = reference_awrls(np.array(z_rows), targets, 100.0, order, formula)
    for (theta, C, phi), (theta_r, C_r, phi_r) in zip(got, ref):
        np.testing.assert_allclose(theta, theta_r, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(C, C_r, rtol=1e-8, atol=1e-10 * np.abs(C_r).max())
        assert phi == pytest.approx(phi_r, rel=1e-9)


@pytest.mark.parametrize('order', ['delayed', 'current'])
def test_information_form_identity(order):
    """C_k^-1 = C_{k-1}^-1 + eps z z' with eps = phi - (1 - phi) / xi of the phi applied."""
    u = np.random.default_rng(52).standard_normal(600)
    y = simulate(u, 0.01, 53)
    est = make_estimator('awrls', STRUCTURE, p0=100.0, adf_order=order)
    phi_prev = 1.0
    worst = 0.0
    for ui, yi in zip(u, y):
        z = est.regressor()
        C_prev = est.P.copy()
        upd = est.update(ui, yi)
        if upd is None:
            continue
        phi_applied = phi_prev if order == 'delayed' else upd.lam
        xi = z @ C_prev @ z
        eps = phi_applied - (1.0 - phi_applied) / xi
        expected = np.linalg.inv(C_prev) + eps * np.outer(z, z)
        worst = max(worst, np.linalg.norm(np.linalg.inv(est.P) - expected)
                    / np.linalg.norm(expected))
        phi_prev = upd.lam
    assert worst < 1e-9


@pytest.mark.parametrize('order', ['delayed', 'current'])
def test_phi_frozen_at_one_is_exactly_rls(order):
    u = np.random.default_rng(54).standard_normal(5000)
    y = simulate(u, 0.05, 55)
    adf = make_estimator('awrls', STRUCTURE, p0=1e3, adf_order=order, phi_min=1.0)
    rls = make_estimator('rls', STRUCTURE, p0=1e3, lam=1.0)
    ta, tr = run_batch(adf, u, y), run_batch(rls, u, y)
    assert np.all(ta.lam == 1.0)
    np.testing.assert_array_equal(ta.theta, tr.theta)
    np.testing.assert_array_equal(ta.error, tr.error)
    np.testing.assert_array_equal(adf.P, rls.P)


def check_invariants(est, trace):
    assert np.all(trace.lam > 0.0) and np.all(trace.lam <= 1.0)
    C = est.P
    np.linalg.cholesky(C)                                   # positive definite
    assert np.abs(C - C.T).max() <= 1e-14 * np.abs(C).max()
    assert est.Lam > 0.0 and est.nu >= 0.0


@pytest.mark.slow
def test_million_updates_poor_excitation_and_recovery():
    """10^6 updates, 600 000 of them with a constant input: C stays SPD, no wind-up."""
    n_samples = 1_000_000
    u, y = poor_excitation(n_samples, seed=60)
    est = make_estimator('awrls', STRUCTURE, p0=1e3)
    errors, max_trace, phi_min = [], 0.0, 1.0
    for start in range(0, n_samples, 10_000):
        trace = run_batch(est, u[start:start + 10_000], y[start:start + 10_000])
        check_invariants(est, trace)
        errors.append(np.median(np.linalg.norm(trace.theta - THETA1, axis=1)))
        max_trace = max(max_trace, est.trace)
        phi_min = min(phi_min, trace.lam.min())
    assert est.n_updates == n_samples - 3 and est.n_rejected == 0
    print(f'\nAWRLS 1e6: min phi {phi_min:.4f}, max trace(C) {max_trace:.1f}, median |err| '
          f'before {errors[19]:.4f}, constant input {max(errors[20:80]):.3f}, '
          f'after {errors[-1]:.4f}')
    assert max_trace < 1e4                                  # C0 = 1e3 I: no wind-up
    assert max(errors[20:80]) > 0.1                         # the stretch really was poor
    assert errors[19] < 0.05 and errors[-1] < 0.05          # and the estimate recovers


@pytest.mark.parametrize('order, formula', VARIANTS)
def test_variants_keep_invariants_under_poor_excitation(order, formula):
    u, y = poor_excitation(50_000, seed=61)
    est = make_estimator('awrls', STRUCTURE, p0=1e3, adf_order=order, adf_formula=formula)
    for start in range(0, 50_000, 5_000):
        trace = run_batch(est, u[start:start + 5_000], y[start:start + 5_000])
        check_invariants(est, trace)
    assert np.median(np.linalg.norm(trace.theta - THETA1, axis=1)) < 0.05


def samples_to_reconverge(trace, jump_at, tol):
    """Return how many samples after the jump the error first stays below tol for good."""
    after = trace.k >= jump_at
    err = np.linalg.norm(trace.theta[after] - THETA2, axis=1)
    bad = np.nonzero(err >= tol)[0]
    return int(bad[-1] + 1) if bad.size else 0


def test_reconverges_faster_than_rls_after_a_parameter_jump():
    rng = np.random.default_rng(40)
    jump_at, n_samples = 2000, 42_000
    u = rng.standard_normal(n_samples)
    e = 1e-3 * rng.standard_normal(n_samples)
    y = np.zeros(n_samples)
    for t in range(n_samples):                      # the ARX equation, switching at jump_at
        a, b = (A1, B1) if t < jump_at else (A2, B2)
        y[t] = e[t] + sum(-a[i] * y[t - i] + b[i] * u[t - i] for i in range(1, 4) if t >= i)
    tol = 0.3 * np.linalg.norm(THETA2 - THETA1)
    adf = run_batch(make_estimator('awrls', STRUCTURE, p0=1e3), u, y)
    rls = run_batch(make_estimator('rls', STRUCTURE, p0=1e3, lam=1.0), u, y)
    n_adf = samples_to_reconverge(adf, jump_at, tol)
    n_rls = samples_to_reconverge(rls, jump_at, tol)
    print(f'\nsamples to reconverge (|err| < {tol:.3f} for good): AWRLS {n_adf}, '
          f'RLS lambda=1 {n_rls} (of {n_samples - jump_at})')
    assert n_rls < n_samples - jump_at                      # measured, not censored
    assert n_adf < 0.5 * n_rls


@pytest.mark.parametrize('kwargs, reason', [
    ({'rho': 0.0}, r'rho must be in \(0, inf\]'),
    ({'adf_order': 'later'}, "adf_order must be one of 'delayed', 'current'"),
    ({'adf_formula': 'paper'}, "adf_formula must be one of 'book', 'kulhavy'"),
    ({'phi_min': 1e-9}, r'phi_min must be in \[1e-08, 1\]'),
    ({'phi_min': 1.1}, r'phi_min must be in \[1e-08, 1\]'),
    ({'xi_min': -1.0}, r'xi_min must be in \[0, inf\]'),
    ({'Lam0': 0.0}, r'Lam0 must be in \(0, inf\]'),
    ({'nu0': -1e-6}, r'nu0 must be in \[0, inf\]'),
    ({'lam_init': 0.9}, "option 'lam_init' does not apply to method 'awrls'"),
])
def test_invalid_arguments(kwargs, reason):
    with pytest.raises(ValueError, match=reason):
        make_estimator('awrls', STRUCTURE, **kwargs)


def test_zero_regressor_skips_covariance_update():
    est = AWRLS(ArxStructure(na=1, nb=1), p0=10.0)
    before = est.P.copy()
    lam, error = est.step([0.0, 0.0], 0.5)
    assert error == 0.5 and lam == 1.0                  # xi = 0: phi = 1, nothing to forget
    np.testing.assert_array_equal(est.P, before)
    np.testing.assert_array_equal(est.theta, [0.0, 0.0])


def test_zero_eps_keeps_covariance():
    """With xi = (1 - phi) / phi, eps = 0: theta moves, no information is added or lost."""
    est = AWRLS(ArxStructure(na=1, nb=1), p0=1.0)
    state = est.state_dict()
    state['method_state'] = {'phi': 0.5, 'Lam': 0.001, 'nu': 1e-6}
    est.load_state(state)
    lam, error = est.step([1.0, 0.0], 1.0)                # xi = 1
    assert error == 1.0
    np.testing.assert_array_equal(est.theta, [0.5, 0.0])  # g e / (1 + xi)
    np.testing.assert_array_equal(est.P, np.eye(2))
