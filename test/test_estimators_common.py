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

"""Shared-interface behaviour of all six estimators (``docs/estimators.md`` sections 5-6)."""

import json

import numpy as np
import pytest
from scipy.signal import lfilter

from servo_ident.estimation import (ArxStructure, AWRLS, Estimator, KalmanRW, make_estimator,
                                    method_options, METHODS, NormalisedGradient,
                                    regression_matrix, RLS, run_batch, WindowLS, WRLS)

STRUCTURE = ArxStructure(na=3, nb=3, d=0)
A_TRUE = np.poly([0.5, 0.3, -0.2])
B_TRUE = np.array([0.0, 1.0, -0.6, 0.3])
THETA_TRUE = np.r_[A_TRUE[1:], B_TRUE[1:]]
COVARIANCE_METHODS = ('rls', 'wrls', 'awrls', 'kalman')
OPTIONS = {'rls': {'lam': 0.99}, 'wrls': {}, 'awrls': {}, 'kalman': {'q': 1e-4},
           'ngrad': {}, 'window': {'window': 40}}


def data(n_samples, seed, noise=0.05):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n_samples)
    e = noise * rng.standard_normal(n_samples)
    return u, lfilter(B_TRUE, A_TRUE, u) + lfilter([1.0], A_TRUE, e)


def build(method, **extra):
    return make_estimator(method, STRUCTURE, p0=100.0, **{**OPTIONS[method], **extra})


def warm_twins(method, u, y, n_warm):
    """Return two estimators of ``method`` that have both seen the first n_warm samples."""
    pair = build(method), build(method)
    for est in pair:
        run_batch(est, u[:n_warm], y[:n_warm])
    return pair


def state_without_counters(est):
    state = est.state_dict()
    state.pop('counters')
    return json.dumps(state)


def assert_same_run(a, b):
    for name in ('k', 'theta', 'lam', 'error'):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_factory_contract():
    assert METHODS == ('rls', 'wrls', 'awrls', 'kalman', 'ngrad', 'window')
    classes = {'rls': RLS, 'wrls': WRLS, 'awrls': AWRLS, 'kalman': KalmanRW,
               'ngrad': NormalisedGradient, 'window': WindowLS}
    for method, cls in classes.items():
        est = make_estimator(method, STRUCTURE)
        assert type(est) is cls and isinstance(est, Estimator) and est.method == method
        np.testing.assert_array_equal(est.P, 1e6 * np.eye(6))
    assert method_options('rls') == {'lam': 1.0}
    assert method_options('wrls') == {'lam0': 0.99, 'lam_init': 0.95}
    assert method_options('awrls') == {'rho': 0.99, 'adf_order': 'delayed',
                                       'adf_formula': 'book', 'phi_min': 1e-8,
                                       'xi_min': 1e-12, 'Lam0': 0.001, 'nu0': 1e-6}
    assert method_options('kalman') == {'q': 1e-6, 'r2': 1.0}
    assert method_options('ngrad') == {'gamma': 0.5, 'bias': 1e-6}
    assert method_options('window') == {'window': 200}
    with pytest.raises(ValueError, match="unknown method 'lms'"):
        make_estimator('lms', STRUCTURE)
    with pytest.raises(ValueError, match='structure must be an ArxStructure'):
        make_estimator('rls', (3, 3, 0))


@pytest.mark.parametrize('method, kwargs, reason', [
    ('kalman', {'q': -1e-6}, r'q must be in \[0, inf\]'),
    ('kalman', {'q': [1e-6] * 5}, 'q must have length 6'),
    ('kalman', {'r2': 0.0}, r'r2 must be in \(0, inf\]'),
    ('ngrad', {'gamma': 2.0}, r'gamma must be in \(0, 2\)'),
    ('ngrad', {'gamma': 0.0}, r'gamma must be in \(0, 2\)'),
    ('ngrad', {'bias': 0.0}, r'bias must be in \(0, inf\]'),
    ('ngrad', {'trace_max': 10.0}, "trace_max does not apply to method 'ngrad'"),
    ('window', {'window': 5}, r'window must be >= n_params \(6\), got 5'),
    ('window', {'window': 20.5}, 'window must be an integer'),
    ('window', {'trace_max': 10.0}, "trace_max does not apply to method 'window'"),
    ('window', {'lam': 0.9}, "option 'lam' does not apply to method 'window'"),
])
def test_invalid_method_arguments(method, kwargs, reason):
    with pytest.raises(ValueError, match=reason):
        make_estimator(method, STRUCTURE, **kwargs)


@pytest.mark.parametrize('method', METHODS)
def test_first_update_index_and_run_batch_equals_update_loop(method):
    u, y = data(300, seed=1)
    est, twin = build(method), build(method)
    updates = [est.update(ui, yi) for ui, yi in zip(u, y)]
    assert all(upd is None for upd in updates[:3])
    updates = updates[3:]
    assert [upd.k for upd in updates] == list(range(3, 300))
    calls = []
    trace = run_batch(twin, u, y, progress=calls.append, progress_every=128)
    assert calls == [128, 256, 300]
    np.testing.assert_array_equal(trace.k, [upd.k for upd in updates])
    np.testing.assert_array_equal(trace.theta, np.array([upd.theta for upd in updates]))
    np.testing.assert_array_equal(trace.lam, [upd.lam for upd in updates])
    np.testing.assert_array_equal(trace.error, [upd.error for upd in updates])
    assert state_without_counters(est) == state_without_counters(twin)
    assert est.n_updates == 297 and est.n_rejected == 0


@pytest.mark.parametrize('method', METHODS)
def test_error_is_a_priori_and_step_equals_update(method):
    u, y = data(200, seed=2)
    est, twin = warm_twins(method, u, y, 100)
    for ui, yi in zip(u[100:], y[100:]):
        z = est.regressor()
        predicted = est.predict()
        assert predicted == est.predict(z) == pytest.approx(z @ est.theta, rel=1e-14)
        lam, error = twin.step(z, yi)
        upd = est.update(ui, yi)
        assert upd.error == error == yi - predicted and upd.lam == lam
        np.testing.assert_array_equal(upd.theta, twin.theta)


@pytest.mark.parametrize('method', METHODS)
def test_non_finite_samples_are_rejected_without_trace(method):
    u, y = data(400, seed=3)
    est, twin = warm_twins(method, u, y, 150)
    before = state_without_counters(est)
    k_before = est.k
    for bad in ((np.nan, 0.1), (0.2, np.inf), (-np.inf, np.nan), (0.3, -np.inf)):
        assert est.update(*bad) is None
    assert est.step([np.nan] + [0.0] * 5, 1.0) is None
    assert est.n_rejected == 5 and est.k == k_before
    assert state_without_counters(est) == before          # theta, P, method state, history
    assert_same_run(run_batch(est, u[150:], y[150:]), run_batch(twin, u[150:], y[150:]))


@pytest.mark.parametrize('method', METHODS)
def test_overflowing_update_is_rejected_and_the_sample_passes_through(method):
    u, y = data(200, seed=4)
    est = build(method)
    run_batch(est, u[:100], y[:100])
    assert est.update(1e200, y[100]) is not None          # its own regressor is still normal
    frozen_theta = est.theta.copy()
    frozen_P = est.P.copy()
    with np.errstate(over='ignore', invalid='ignore'):
        rejected = [est.update(ui, yi) for ui, yi in zip(u[101:104], y[101:104])]
    assert rejected == [None, None, None]                 # 1e200 sits in u_{t-1..t-3}
    assert est.n_rejected == 3 and est.k == 104
    np.testing.assert_array_equal(est.theta, frozen_theta)
    np.testing.assert_array_equal(est.P, frozen_P)
    upd = est.update(u[104], y[104])                      # the huge input has left z
    assert upd is not None and upd.k == 104 and np.all(np.isfinite(upd.theta))


@pytest.mark.parametrize('method', METHODS)
def test_freeze_keeps_estimate_and_reports(method):
    u, y = data(300, seed=5)
    est = build(method)
    run_batch(est, u[:150], y[:150])
    est.freeze()
    assert est.frozen
    frozen = state_without_counters(est)
    lam_now, n_updates = est.lam, est.n_updates
    for ui, yi in zip(u[150:200], y[150:200]):
        predicted = est.predict()
        upd = est.update(ui, yi)
        assert upd.error == yi - predicted and upd.lam == lam_now
    after = json.loads(state_without_counters(est))
    expected = json.loads(frozen)
    assert after.pop('history') != expected.pop('history')   # the history moved on
    assert after == expected and est.n_updates == n_updates
    est.unfreeze()
    run_batch(est, u[200:], y[200:])
    assert est.n_updates == n_updates + 100 and not est.frozen


@pytest.mark.parametrize('method', METHODS)
def test_reset_restores_initial_state(method):
    u, y = data(300, seed=6)
    theta0 = np.linspace(-0.5, 0.5, 6)
    est = build(method, theta0=theta0)
    first = run_batch(est, u, y)
    with np.errstate(invalid='ignore'):
        est.update(np.nan, 1.0)
    est.reset()
    np.testing.assert_array_equal(est.theta, theta0)
    np.testing.assert_allclose(est.P, 100.0 * np.eye(6), rtol=1e-15, atol=0)
    assert (est.k, est.n_updates, est.n_rejected, est.n_bound) == (0, 0, 0, 0)
    assert est.regressor() is None
    assert_same_run(run_batch(est, u, y), first)
    fresh = build(method, theta0=theta0)
    run_batch(fresh, u, y)
    assert est.state_dict() == fresh.state_dict()


@pytest.mark.parametrize('method', METHODS)
def test_restart_history_keeps_k_and_waits_for_a_full_regressor(method):
    u, y = data(120, seed=7)
    est = build(method)
    run_batch(est, u[:100], y[:100])
    theta = est.theta.copy()
    est.restart_history()
    assert est.regressor() is None
    trace = run_batch(est, u[100:], y[100:])
    assert trace.k[0] == 103 and est.k == 120
    z = np.r_[-y[102:99:-1], u[102:99:-1]]          # built from samples 100..102 only
    assert trace.error[0] == pytest.approx(y[103] - z @ theta, rel=1e-12)


@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('cut', [150, 151, 152])
def test_state_round_trip_continues_bit_identically(method, cut):
    u, y = data(400, seed=8)
    est = build(method)
    run_batch(est, u[:148], y[:148])
    est.restart_history()                      # also cover a partly filled history
    run_batch(est, u[148:cut], y[148:cut])
    if cut == 152:
        est.freeze()
    text = json.dumps(est.state_dict(), allow_nan=False)
    restored = Estimator.from_state(json.loads(text))
    assert type(restored) is type(est) and restored.options() == est.options()
    assert restored.frozen == est.frozen and restored.k == est.k
    assert restored.n_updates == est.n_updates
    assert_same_run(run_batch(restored, u[cut:], y[cut:]), run_batch(est, u[cut:], y[cut:]))
    assert restored.state_dict() == est.state_dict()
    other = build(method)
    other.load_state(json.loads(text))
    assert json.dumps(other.state_dict()) == text


@pytest.mark.parametrize('method', METHODS)
def test_load_state_refuses_mismatch_and_leaves_state(method):
    u, y = data(200, seed=9)
    source = build(method)
    run_batch(source, u, y)
    good = source.state_dict()
    est = build(method)
    run_batch(est, u[:50], y[:50])
    before = est.state_dict()
    other_structure = make_estimator(method, ArxStructure(na=3, nb=2, d=0), p0=100.0,
                                     **OPTIONS[method]).state_dict()
    other_method = build('rls' if method != 'rls' else 'kalman').state_dict()
    cases = {
        'does not match': other_structure,
        'state is for method': other_method,
        'theta must be 6 finite': {**good, 'theta': good['theta'][:5]},
        'P must be a finite': {**good, 'P': [[np.nan] * 6] * 6},
        'history': {**good, 'history': {**good['history'], 'z': [0.0]}},
        'counters must be': {**good, 'counters': {**good['counters'], 'k': -1}},
        'malformed estimator state': {key: v for key, v in good.items() if key != 'frozen'},
        'method state|state must': {**good, 'method_state': {'bogus': 1.0}},
    }
    for reason, state in cases.items():
        with pytest.raises(ValueError, match=reason):
            est.load_state(state)
        assert est.state_dict() == before
    with pytest.raises(ValueError, match='state must be a dict'):
        est.load_state([1, 2])
    if method == 'window':
        with pytest.raises(ValueError, match='window'):
            build(method, window=41).load_state(good)


@pytest.mark.parametrize('method', COVARIANCE_METHODS)
def test_trace_bound_acts_exactly_and_is_counted(method):
    """Compare each step with an unbounded twin loaded with the same state."""
    u, y = data(600, seed=10)
    u[300:] = 0.5                                          # poor excitation: P grows again
    trace_max = 40.0
    est = build(method, trace_max=trace_max)
    free = build(method)
    acted = idle = 0
    for ui, yi in zip(u, y):
        free.load_state(est.state_dict())                  # the twin keeps its own options
        n_bound = est.n_bound
        upd, upd_free = est.update(ui, yi), free.update(ui, yi)
        if upd is None:
            continue
        np.testing.assert_array_equal(upd.theta, upd_free.theta)
        tr = free.trace
        if tr > trace_max:
            acted += 1
            assert est.n_bound == n_bound + 1
            np.testing.assert_array_equal(est.P, free.P * (trace_max / tr))
        else:
            idle += 1
            assert est.n_bound == n_bound
            np.testing.assert_array_equal(est.P, free.P)
        assert est.trace <= trace_max * (1 + 1e-12)
    assert acted > 0 and idle > 0 and est.n_bound == acted


@pytest.mark.parametrize('method, tol', [('rls', 1e-5), ('wrls', 1e-6), ('awrls', 1e-10),
                                         ('kalman', 1e-5), ('ngrad', 1e-3), ('window', 1e-4)])
def test_converges_to_the_truth_without_noise(method, tol):
    u, y = data(20000, seed=11, noise=0.0)
    est = make_estimator(method, STRUCTURE)
    trace = run_batch(est, u, y)
    err = np.linalg.norm(trace.theta - THETA_TRUE, axis=1)
    assert err[0] > 0.5 and err[-1] < tol
    np.testing.assert_allclose(trace.error[-100:], 0.0, atol=10 * tol)


@pytest.mark.parametrize('method', ['kalman', 'ngrad', 'window'])
def test_tracks_with_low_noise(method):
    u, y = data(20000, seed=12, noise=0.01)
    options = {'window': 500} if method == 'window' else {}
    trace = run_batch(make_estimator(method, STRUCTURE, **options), u, y)
    assert np.median(np.linalg.norm(trace.theta[-2000:] - THETA_TRUE, axis=1)) < 0.02


def test_kalman_step_matches_formula():
    u, y = data(60, seed=13)
    q = np.linspace(1e-4, 6e-4, 6)
    est = make_estimator('kalman', STRUCTURE, p0=10.0, q=q, r2=0.3)
    theta, P = np.zeros(6), 10.0 * np.eye(6)
    Z, target = regression_matrix(STRUCTURE, u, y)
    for z, yt in zip(Z, target):
        upd = est.step(z, yt)
        K = P @ z / (0.3 + z @ P @ z)
        theta = theta + K * (yt - z @ theta)
        P = P - np.outer(K, z) @ P + np.diag(q)
        assert upd[0] == 1.0
    np.testing.assert_allclose(est.theta, theta, rtol=1e-12)
    np.testing.assert_allclose(est.P, P, rtol=1e-12, atol=1e-15)
    scalar = make_estimator('kalman', STRUCTURE, q=2e-4)
    vector = make_estimator('kalman', STRUCTURE, q=[2e-4] * 6)
    assert_same_run(run_batch(scalar, u, y), run_batch(vector, u, y))


def test_ngrad_step_matches_formula():
    u, y = data(60, seed=14)
    est = make_estimator('ngrad', STRUCTURE, gamma=0.7, bias=0.1)
    theta = np.zeros(6)
    Z, target = regression_matrix(STRUCTURE, u, y)
    for z, yt in zip(Z, target):
        est.step(z, yt)
        theta = theta + 0.7 * z * (yt - z @ theta) / (0.1 + z @ z)
    np.testing.assert_allclose(est.theta, theta, rtol=1e-13)
    np.testing.assert_array_equal(est.P, 1e6 * np.eye(6))       # no covariance is adapted


def test_window_equals_batch_lstsq_over_last_samples():
    u, y = data(700, seed=15)
    window, p0 = 50, 1e6
    theta0 = np.full(6, 0.1)
    est = make_estimator('window', STRUCTURE, window=window, p0=p0, theta0=theta0)
    trace = run_batch(est, u, y)
    # with a negligible prior the estimate is the plain least-squares fit of the window
    plain = run_batch(make_estimator('window', STRUCTURE, window=window, p0=1e12), u, y)
    Z, target = regression_matrix(STRUCTURE, u, y)
    prior = np.sqrt(1.0 / p0)
    for m in (10, 49, 50, 51, 99, 100, 101, 333, Z.shape[0]):
        rows = slice(max(0, m - window), m)
        M = np.vstack([Z[rows], prior * np.eye(6)])
        rhs = np.concatenate([target[rows], prior * theta0])
        theta_reg = np.linalg.lstsq(M, rhs, rcond=None)[0]
        np.testing.assert_allclose(trace.theta[m - 1], theta_reg, rtol=1e-9, atol=1e-12)
        theta_ls = np.linalg.lstsq(Z[rows], target[rows], rcond=None)[0]
        np.testing.assert_allclose(plain.theta[m - 1], theta_ls, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(est.P, np.linalg.inv(M.T @ M), rtol=1e-9)
