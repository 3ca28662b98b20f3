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
Unit tests of the ROS-free identifier core (servo_ident.loop.identifier), no ROS.

The oracles are independent of the estimator classes: the closed-form (exponentially
weighted, regularised) least-squares solution on regressors built here from the ARX
definition of docs/estimators.md section 1, a plain RLS recursion written out below, and a
closed-form EWMA for the error trend.
"""

import math

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from scipy.signal import lfilter

from servo_ident.loop.estimate import from_fields, to_fields
from servo_ident.loop.identifier import DEFAULTS, IdentifierCore

T = 1_000_000                     # 1 ms in ns (sample_time 0.001)
T0 = 5_000 * 1_000_000_000
THETA = np.array([-2.55, 2.2, -0.64, 0.02, 0.015, 0.01])   # stable ARX(3)


def arx_record(n, seed, sigma=0.001):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    a = np.concatenate(([1.0], THETA[:3]))
    b = np.concatenate(([0.0], THETA[3:]))
    return u, lfilter(b, a, u) + lfilter([1.0], a, sigma * rng.standard_normal(n))


def regressor(u, y, t, na=3, nb=3, d=0):
    """Return z_t = [-y_{t-1}..-y_{t-na}, u_{t-1-d}..u_{t-nb-d}] (estimators.md section 1)."""
    return np.array([-y[t - i] for i in range(1, na + 1)]
                    + [u[t - d - i] for i in range(1, nb + 1)])


def weighted_ls(u, y, ts, lam, p0, na=3, nb=3):
    """Return the closed form of RLS with forgetting lam, P0 = p0 I, theta0 = 0, targets ts."""
    n = na + nb
    k = len(ts)
    w = lam ** np.arange(k - 1, -1, -1)
    Z = np.array([regressor(u, y, t, na, nb) for t in ts])
    Y = np.array([y[t] for t in ts])
    info = lam ** k * np.eye(n) / p0 + (Z * w[:, None]).T @ Z
    return np.linalg.solve(info, (Z * w[:, None]).T @ Y)


def plain_rls(u, y, ts, lam, p0, n=6):
    """Run the textbook RLS recursion; return (thetas, a-priori errors) after each target."""
    theta, P = np.zeros(n), p0 * np.eye(n)
    thetas, errors = [], []
    for t in ts:
        z = regressor(u, y, t)
        e = y[t] - z @ theta
        g = P @ z / (lam + z @ P @ z)
        theta = theta + g * e
        P = (P - np.outer(g, z @ P)) / lam
        thetas.append(theta)
        errors.append(e)
    return np.array(thetas), np.array(errors)


def feed(core, u, y, first=0, order='uy'):
    """Offer samples first, first+1, ... in stamp order; return the steps."""
    steps = []
    for i, (ui, yi) in enumerate(zip(u, y)):
        stamp = T0 + (first + i) * T
        for side in order:
            steps += core.offer_u(stamp, ui) if side == 'u' else core.offer_y(stamp, yi)
    return steps


def thetas_of(steps):
    return np.array([s.estimate.theta for s in steps])


def stamps_of(steps):
    return [s.estimate.stamp_ns for s in steps]


# ------------------------------------------------------------------------- estimates
@pytest.mark.parametrize('lam', [1.0, 0.98])
def test_estimates_equal_weighted_least_squares_and_a_plain_rls(lam):
    n = 400
    u, y = arx_record(n, seed=1)
    core = IdentifierCore({'method': 'rls', 'lambda': lam, 'p0': 1e4})
    steps = feed(core, u, y)
    ts = list(range(3, n))
    assert stamps_of(steps) == [T0 + t * T for t in ts]      # stamp = the sample's stamp
    thetas = thetas_of(steps)
    for k in (0, 5, 50, len(ts) - 1):
        assert_allclose(thetas[k], weighted_ls(u, y, ts[:k + 1], lam, 1e4),
                        rtol=0, atol=1e-9)
    ref_thetas, ref_errors = plain_rls(u, y, ts, lam, 1e4)
    assert_allclose(thetas, ref_thetas, rtol=0, atol=1e-9)
    assert_allclose([s.error for s in steps], ref_errors, rtol=1e-9, atol=1e-12)
    assert np.max(np.abs(thetas[-1] - THETA)) < 0.01
    est = steps[-1].estimate
    assert (est.na, est.nb, est.delay) == (3, 3, 0)
    assert est.lam == lam and est.trace_p == pytest.approx(np.trace(core.estimator.P))
    # the wire form round-trips
    back, reason = from_fields(est.stamp_ns, *to_fields(est))
    assert reason == '' and back.stamp_ns == est.stamp_ns
    assert_array_equal(back.theta, est.theta)


def test_pairing_is_by_stamp_whatever_the_arrival_order():
    n = 300
    u, y = arx_record(n, seed=2)
    ref = feed(IdentifierCore({'method': 'rls'}), u, y)
    rng = np.random.default_rng(2)
    msgs = [(side, i) for i in range(n) for side in 'uy']
    order = np.argsort(np.arange(len(msgs)) + rng.uniform(0, 30, len(msgs)))  # < 15 periods
    core = IdentifierCore({'method': 'rls'})
    steps = []
    for j in order:
        side, i = msgs[j]
        stamp = T0 + i * T
        steps += core.offer_u(stamp, u[i]) if side == 'u' else core.offer_y(stamp, y[i])
    assert core.pairer.n_out_of_order > 50 and core.pairer.n_gaps == 0
    assert stamps_of(steps) == stamps_of(ref)
    assert_array_equal(thetas_of(steps), thetas_of(ref))


def test_a_gap_restarts_the_regressor_history():
    n, hole = 300, 150
    u, y = arx_record(n, seed=3)
    core = IdentifierCore({'method': 'rls', 'lambda': 1.0, 'p0': 1e4, 'buffer': 5})
    keep = [i for i in range(n) if i != hole]
    steps = []
    for i in keep:
        steps += [*core.offer_u(T0 + i * T, u[i]), *core.offer_y(T0 + i * T, y[i])]
    # targets: 3..149, then the history refills over 151..153, first new target 154
    ts = list(range(3, hole)) + list(range(hole + 4, n))
    assert stamps_of(steps) == [T0 + t * T for t in ts]
    assert core.pairer.n_gaps == 1 and core.pairer.n_missing == 1
    assert_allclose(thetas_of(steps)[-1], weighted_ls(u, y, ts, 1.0, 1e4), rtol=0, atol=1e-9)


def test_non_finite_samples_are_dropped_counted_and_leave_theta_alone():
    n = 200
    u, y = arx_record(n, seed=4)
    core = IdentifierCore({'method': 'rls', 'p0': 1e4})
    steps = feed(core, u[:100], y[:100])
    theta, P = core.estimator.theta.copy(), core.estimator.P.copy()
    assert not core.offer_u(T0 + 100 * T, math.nan)
    assert not core.offer_y(T0 + 100 * T, y[100])
    assert not core.offer_u(T0 + 101 * T, u[101])
    assert not core.offer_y(T0 + 101 * T, math.inf)
    assert core.n_nonfinite == 2 and core.estimator.n_rejected == 0
    assert_array_equal(core.estimator.theta, theta)
    assert_array_equal(core.estimator.P, P)
    steps += feed(core, u[102:], y[102:], first=102)
    ts = list(range(3, 100)) + list(range(105, n))     # the history restarts at 102
    assert stamps_of(steps) == [T0 + t * T for t in ts]
    assert_allclose(thetas_of(steps)[-1], weighted_ls(u, y, ts, 1.0, 1e4), rtol=0, atol=1e-9)


def ewma(p, m):
    """Return M_t = M_{t-1} + max(1/m, 1/t) (p_t - M_{t-1}), M_0 = 0, in closed form."""
    p = np.asarray(p)
    out = np.empty(len(p))
    k = min(m, len(p))
    out[:k] = np.cumsum(p[:k]) / np.arange(1, k + 1)          # a plain mean while t <= m
    a = 1.0 - 1.0 / m
    for t in range(k, len(p)):                                # t is 0-based: sample t + 1
        j = np.arange(k, t + 1)
        out[t] = a ** (t + 1 - k) * out[k - 1] + np.sum(a ** (t - j) * p[j]) / m
    return out


def test_error_trend_is_the_ratio_of_two_closed_form_ewmas():
    n = 500
    u, y = arx_record(n, seed=5)
    core = IdentifierCore({'method': 'awrls', 'error_fast': 7, 'error_slow': 60})
    steps = feed(core, u, y)
    p = np.square([s.error for s in steps])
    expected = ewma(p, 7) / ewma(p, 60)
    assert_allclose([s.estimate.error_trend for s in steps], expected, rtol=1e-10)
    assert steps[0].estimate.error_trend == 1.0
    # a jump in the noise level shows as a trend above 1 at once
    y2 = y.copy()
    y2[400:] += 0.05 * np.random.default_rng(5).standard_normal(100)
    jumped = feed(IdentifierCore({'method': 'awrls', 'error_fast': 7, 'error_slow': 60}),
                  u, y2)
    assert jumped[410].estimate.error_trend > 3.0 > max(
        s.estimate.error_trend for s in steps[300:390])


# ------------------------------------------------------------------------- health and reports
def test_reports_fall_due_on_sample_time_and_refresh_the_health():
    n = 700
    u, y = arx_record(n, seed=6)
    core = IdentifierCore({'method': 'rls', 'diagnostics_period': 0.05,
                           'whiteness_window': 200, 'whiteness_lags': 10})
    steps = feed(core, u, y)
    reports = core.pop_reports()
    # the first pair (stamp T0) arms the schedule; then one report per 50 sample periods
    assert [r.stamp_ns for r in reports] == [T0 + k * 50 * T for k in range(1, 14)]
    assert core.pop_reports() == []
    by_stamp = {s.estimate.stamp_ns: s.estimate for s in steps}
    assert math.isnan(by_stamp[T0 + 49 * T].excitation)          # before the first report
    fields = reports[0].statuses[0].fields
    assert by_stamp[T0 + 50 * T].excitation == fields['excitation_min_eig'] > 0.0
    assert by_stamp[T0 + 99 * T].excitation == fields['excitation_min_eig']
    # white_fraction: NaN until the 200-error window is full (update 200 = sample 202)
    assert math.isnan(by_stamp[T0 + 200 * T].white_fraction)
    last = reports[-1].statuses[0].fields
    assert by_stamp[T0 + 650 * T].white_fraction == pytest.approx(
        1.0 - last['whiteness_fraction_outside'])
    assert last['whiteness'] == 'white' and reports[-1].statuses[0].message == 'identifying'
    assert last['pairs'] == 651 and last['method'] == 'rls'
    assert last['trace_P'] == pytest.approx(by_stamp[T0 + 650 * T].trace_p)
    # no new pairs since the last report: an on-demand report says so
    assert core.report().statuses[0].message == 'identifying'       # pairs 651..699
    status = core.report().statuses[0]
    assert status.level == 1 and status.message == 'no samples'


def test_order_bank_reports_the_true_order():
    u, y = arx_record(800, seed=1)
    core = IdentifierCore({'method': 'rls', 'orders': [1, 2, 3, 4], 'diagnostics_period': 0.1})
    feed(core, u, y)
    reports = core.pop_reports()
    assert reports[-1].best_order == 3
    bank = reports[-1].statuses[1]
    assert bank.fields['best_order'] == 3 and bank.message == 'best order 3'


# ------------------------------------------------------------------------- control
def test_structure_change_reinitialises_and_bad_changes_are_refused():
    u, y = arx_record(300, seed=7)
    logs = []
    core = IdentifierCore({'method': 'rls'}, log=lambda level, text: logs.append(text))
    feed(core, u[:100], y[:100])
    theta = core.estimator.theta.copy()
    for changes, reason in [({'theta0': [0.0] * 4}, 'theta0 has 4 elements but na + nb = 6'),
                            ({'whiteness_lags': 200}, 'whiteness_window (500) must be > 4'),
                            ({'error_slow': 10}, 'error_slow (10) must be longer'),
                            ({'method': 'lms'}, 'method must be one of'),
                            ({'nonsense': 1}, "unknown identifier setting 'nonsense'")]:
        assert reason in core.reconfigure(changes)
        assert_array_equal(core.estimator.theta, theta)
    assert core.n_reinit == 0
    # a forgetting change keeps the estimate
    assert core.reconfigure({'lambda': 0.99}) is None
    assert_array_equal(core.estimator.theta, theta)
    assert core.estimator.options()['lam'] == 0.99
    assert core.reconfigure({'order': 2}) is None
    assert core.n_reinit == 1 and any('re-initialised the estimator (order changed)' in t
                                      for t in logs)
    assert_array_equal(core.estimator.theta, np.zeros(4))
    steps = feed(core, u[100:], y[100:], first=100)
    est = steps[-1].estimate
    assert (est.na, est.nb, len(est.theta)) == (2, 2, 4)
    assert stamps_of(steps)[0] == T0 + 102 * T             # ARX(2): first target t0 + 2


def test_freeze_keeps_theta_and_still_predicts_and_reset_goes_back_to_theta0():
    u, y = arx_record(300, seed=8)
    core = IdentifierCore({'method': 'rls', 'p0': 1e4})
    feed(core, u[:150], y[:150])
    theta = core.estimator.theta.copy()
    core.enable(False)
    steps = feed(core, u[150:200], y[150:200], first=150)
    assert core.estimator.frozen and core.report().statuses[0].message.endswith('frozen')
    assert_array_equal(thetas_of(steps), np.tile(theta, (50, 1)))
    assert_allclose([s.error for s in steps],
                    [y[t] - regressor(u, y, t) @ theta for t in range(150, 200)], atol=1e-12)
    assert core.reconfigure({'enabled': True}) is None
    feed(core, u[200:], y[200:], first=200)
    assert not np.array_equal(core.estimator.theta, theta)
    core.reset()
    assert_array_equal(core.estimator.theta, np.zeros(6))
    assert core.estimator.n_updates == 0


def test_state_file_round_trip_and_a_mismatch_is_set_aside(tmp_path):
    path = str(tmp_path / 'ident.json')
    u, y = arx_record(300, seed=9)
    core = IdentifierCore({'method': 'rls', 'state_file': path})
    feed(core, u[:150], y[:150])
    assert core.save()
    again = IdentifierCore({'method': 'rls', 'state_file': path, 'enabled': True})
    assert again.restore()
    assert_array_equal(again.estimator.theta, core.estimator.theta)
    assert_array_equal(again.estimator.P, core.estimator.P)
    # the restored history is restarted: the next update needs 3 new samples
    steps = feed(again, u[150:], y[150:], first=150)
    assert stamps_of(steps)[0] == T0 + 153 * T
    logs = []
    other = IdentifierCore({'method': 'awrls', 'state_file': path},
                           log=lambda level, text: logs.append((level, text)))
    assert not other.restore()
    assert_array_equal(other.estimator.theta, np.zeros(6))
    assert (tmp_path / 'ident.json.rejected').exists() and not (tmp_path / 'ident.json').exists()
    assert logs[0][0] == 'warning' and 'state file ignored' in logs[0][1]


def test_defaults_match_the_shipped_yaml():
    import yaml
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    shipped = yaml.safe_load((root / 'config' / 'identifier.yaml').read_text())
    params = shipped['identifier']['ros__parameters']
    node_only = ('record', 'publish_decimation')   # the node's, not the core's
    assert params['sample_time'] == 0.016          # the processes layout's 62.5 Hz
    params['sample_time'] = DEFAULTS['sample_time']
    assert {k: v for k, v in params.items() if k not in node_only} == DEFAULTS


def test_the_core_imports_no_ros():
    import subprocess
    import sys
    code = ('import sys, servo_ident.loop.identifier; '
            'assert not [m for m in sys.modules if m.startswith("rclpy")], "rclpy imported"')
    subprocess.run([sys.executable, '-c', code], check=True, timeout=60)
