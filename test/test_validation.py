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
Model validation (``docs/estimators.md``) against independent oracles.

The oracles are written here from the model equation with explicit loops: least squares with
``np.linalg.lstsq`` on a regressor built sample by sample, prediction and simulation by the
difference equation, correlations with ``np.correlate``.
"""

import math

from conftest import SHARED_DATA
import numpy as np
import pytest

from servo_ident.estimation.regressor import ArxStructure
from servo_ident.estimation.validation import (
    aic, arx_least_squares, autocorrelation, compare_orders, cross_correlation, fit_percent,
    fpe, one_step_prediction, rms, simulate, validate_model, Z99)

DATA = SHARED_DATA / 'hydraulic_actuator.csv'


def _z(u, y, t, na, nb, d):
    """Return the regressor z_t written out from docs/estimators.md section 1."""
    return np.array([-y[t - i] for i in range(1, na + 1)]
                    + [u[t - d - j] for j in range(1, nb + 1)])


def _oracle_ls(u, y, na, nb, d, t0, t1):
    z = np.array([_z(u, y, t, na, nb, d) for t in range(t0, t1)])
    return np.linalg.lstsq(z, y[t0:t1], rcond=None)[0]


def _oracle_sim(u, y, theta, na, nb, d, t0, t1):
    ys = np.array(y, dtype=float)       # measured values before t0 are the initial conditions
    for t in range(t0, t1):
        ys[t] = _z(u, ys, t, na, nb, d) @ theta
    return ys[t0:t1]


def _arx_data(a, b, d, n, noise, seed):
    """Simulate y_t = -sum a_i y_{t-i} + sum b_j u_{t-d-j} + e_t with white u and e."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    e = noise * rng.standard_normal(n)
    y = np.zeros(n)
    for t in range(n):
        acc = e[t]
        for i, ai in enumerate(a, start=1):
            if t - i >= 0:
                acc -= ai * y[t - i]
        for j, bj in enumerate(b, start=1):
            if t - d - j >= 0:
                acc += bj * u[t - d - j]
        y[t] = acc
    return u, y


@pytest.fixture(scope='module')
def hydraulic():
    table = np.loadtxt(DATA, delimiter=',', skiprows=1)
    assert table.shape == (1024, 4)
    return table[:, 1], table[:, 2]


def test_real_data_reproduces_reference_ls_fit(hydraulic):
    """Issue 2: ARX(3,2) with b1 z^-1 (d = 0, MATLAB nk = 1) on samples 0-511, u -> p."""
    u, y = hydraulic
    s = ArxStructure(na=3, nb=2, d=0)
    theta = arx_least_squares(u, y, s, stop=512)
    oracle = _oracle_ls(u, y, 3, 2, 0, 3, 512)
    np.testing.assert_allclose(theta, oracle, rtol=1e-10, atol=0)
    np.testing.assert_allclose(theta, [-1.627939, 0.482985, 0.204824, -0.676455, 0.577403],
                               atol=1e-6)
    val = validate_model(u, y, theta, s, start=512)
    pred = np.array([_z(u, y, t, 3, 2, 0) @ oracle for t in range(512, 1024)])
    one_step_rms = math.sqrt(np.mean((y[512:] - pred) ** 2))
    sim_rms = math.sqrt(np.mean((y[512:] - _oracle_sim(u, y, oracle, 3, 2, 0, 512, 1024)) ** 2))
    assert val.rms_one_step == pytest.approx(one_step_rms, rel=1e-10)
    assert val.rms_simulation == pytest.approx(sim_rms, rel=1e-9)
    assert val.rms_one_step == pytest.approx(0.112, abs=5e-4)
    assert val.rms_simulation == pytest.approx(1.013, abs=5e-4)
    assert (val.start, val.stop, val.residuals.size) == (512, 1024, 512)


def test_extra_delay_is_not_the_reference_structure(hydraulic):
    """With d = 1 (b1 z^-2) the fit differs: the reference ARX(3,2,1) is nk = 1, i.e. d = 0."""
    u, y = hydraulic
    theta = arx_least_squares(u, y, ArxStructure(na=3, nb=2, d=1), stop=512)
    np.testing.assert_allclose(theta, _oracle_ls(u, y, 3, 2, 1, 3, 512), rtol=1e-10)
    assert abs(theta[3] - (-0.676455)) > 0.1


def test_prediction_and_simulation_match_difference_equation():
    rng = np.random.default_rng(7)
    u = rng.standard_normal(300)
    y = rng.standard_normal(300)
    theta = np.array([-0.5, 0.2, 1.0, -0.3, 0.25])
    s = ArxStructure(na=2, nb=3, d=2)
    assert s.first_update == 5
    pred = one_step_prediction(u, y, theta, s, start=40, stop=250)
    oracle = np.array([_z(u, y, t, 2, 3, 2) @ theta for t in range(40, 250)])
    np.testing.assert_allclose(pred, oracle, rtol=1e-13, atol=1e-13)
    sim = simulate(u, y, theta, s, start=40, stop=250)
    np.testing.assert_allclose(sim, _oracle_sim(u, y, theta, 2, 3, 2, 40, 250),
                               rtol=1e-10, atol=1e-12)
    # defaults: start at the first full regressor, stop at the end
    assert one_step_prediction(u, y, theta, s).size == 300 - 5


def test_noise_free_model_simulates_and_predicts_exactly():
    a, b = [-1.2, 0.5], [0.3, 0.2]
    u, y = _arx_data(a, b, 1, 400, 0.0, seed=3)
    s = ArxStructure(na=2, nb=2, d=1)
    theta = np.array(a + b)
    np.testing.assert_allclose(arx_least_squares(u, y, s), theta, rtol=1e-10)
    val = validate_model(u, y, theta, s, start=200)
    np.testing.assert_allclose(val.simulation, y[200:], atol=1e-12)
    assert val.rms_one_step < 1e-12
    assert val.fit_simulation == pytest.approx(100.0, abs=1e-9)


def test_autocorrelation_against_numpy_and_bounds():
    rng = np.random.default_rng(11)
    e = rng.standard_normal(2000)
    test = autocorrelation(e, max_lag=30)
    full = np.correlate(e, e, mode='full')[e.size - 1:] / np.dot(e, e)
    np.testing.assert_allclose(test.r, full[:31], rtol=1e-12, atol=1e-15)
    assert test.r[0] == 1.0
    assert test.bound == pytest.approx(Z99 / math.sqrt(2000))
    assert test.tested.sum() == 30 and not test.tested[0]
    assert test.passed
    # AR(1) noise with pole 0.5 is clearly coloured
    c = np.zeros_like(e)
    for t in range(1, e.size):
        c[t] = 0.5 * c[t - 1] + e[t]
    coloured = autocorrelation(c, max_lag=30)
    assert not coloured.passed
    assert coloured.r[1] == pytest.approx(0.5, abs=0.05)


def test_whiteness_threshold_counts_lags_outside():
    e = np.zeros(400)
    e[::2] = 1.0                       # R(tau) = 1 at even lags, about 0 at odd lags
    e[1::2] = -1e-3
    t = autocorrelation(e, max_lag=10, threshold=0.5)
    assert t.fraction_outside == pytest.approx(0.5)
    assert t.passed                   # 5 of 10 lags outside: exactly at the threshold
    assert not autocorrelation(e, max_lag=10, threshold=0.49).passed
    assert t.as_dict()['n_outside'] == 5


def test_white_noise_passes_at_the_nominal_rate():
    """Over many seeded white sequences the 99 % bounds hold for about 99 % of the lags."""
    rng = np.random.default_rng(5)
    fractions = [autocorrelation(rng.standard_normal(1000)).fraction_outside
                 for _ in range(200)]
    assert np.mean(fractions) == pytest.approx(0.01, abs=0.006)


def test_cross_correlation_against_numpy_and_delay_detection():
    rng = np.random.default_rng(21)
    u = rng.standard_normal(1500)
    e = rng.standard_normal(1500)
    test = cross_correlation(u, e, max_lag=20)
    scale = math.sqrt(np.dot(u, u) * np.dot(e, e))
    full = np.correlate(e, u, mode='full') / scale     # index N-1+tau <-> sum e_t u_{t-tau}
    np.testing.assert_allclose(test.r, full[1500 - 1 - 20:1500 + 20], rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(test.lags, np.arange(-20, 21))
    assert test.passed
    leaky = e + 0.5 * np.concatenate((np.zeros(3), u[:-3]))     # e_t contains u_{t-3}
    bad = cross_correlation(u, leaky, max_lag=20)
    assert not bad.passed
    assert bad.lags[np.argmax(np.abs(bad.r))] == 3


def test_rms_fit_aic_fpe_closed_forms():
    e = np.array([1.0, -2.0, 2.0, -1.0, 0.0, 3.0])
    v = np.mean(e ** 2)
    assert rms(e) == pytest.approx(math.sqrt(v))
    assert aic(e, 2) == pytest.approx(6 * math.log(v) + 4)
    assert fpe(e, 2) == pytest.approx(v * (1 + 2 / 6) / (1 - 2 / 6))
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert fit_percent(y, y) == 100.0
    assert fit_percent(y, np.full(4, 2.5)) == pytest.approx(0.0)
    assert fit_percent(y, y + 1.0) == pytest.approx(100 * (1 - 2 / math.sqrt(5)))
    with pytest.raises(ValueError, match='more residuals than parameters'):
        fpe(e, 6)


def test_compare_orders_finds_the_true_order():
    u, y = _arx_data([-1.5, 0.7], [1.0, 0.5], 0, 3000, 0.1, seed=42)
    rows = compare_orders(u, y, split=1500, orders=range(1, 5), max_lag=25)
    assert [r.order for r in rows] == [1, 2, 3, 4]
    by_n = {r.order: r for r in rows}
    assert not by_n[1].validation.whiteness.passed
    assert all(by_n[n].validation.whiteness.passed for n in (2, 3, 4))
    assert min(rows, key=lambda r: r.aic).order in (2, 3)
    assert by_n[2].aic < by_n[1].aic - 100
    np.testing.assert_allclose(by_n[2].theta, [-1.5, 0.7, 1.0, 0.5], atol=0.02)
    np.testing.assert_allclose(by_n[2].theta, _oracle_ls(u, y, 2, 2, 0, 2, 1500), rtol=1e-10)
    assert by_n[2].validation.rms_one_step == pytest.approx(0.1, rel=0.1)
    summary = by_n[3].as_dict()
    assert summary['n_params'] == 6
    assert set(summary['theta']) == {'a1', 'a2', 'a3', 'b1', 'b2', 'b3'}


def test_compare_orders_on_hydraulic_data(hydraulic):
    u, y = hydraulic
    rows = compare_orders(u, y, split=512, orders=(1, 2, 3, 4))
    # n = 3 with nb = 3 is a different model from ARX(3,2); check against the oracle
    np.testing.assert_allclose(rows[2].theta, _oracle_ls(u, y, 3, 3, 0, 3, 512), rtol=1e-10)
    for r in rows:
        # "a linear model's free-run error on that half stays near 1.0 whatever its order"
        assert 0.9 < r.validation.rms_simulation < 1.6
    assert rows[1].validation.rms_one_step < rows[0].validation.rms_one_step


@pytest.mark.parametrize('call, reason', [
    (lambda u, y, s: arx_least_squares(u, y, s, stop=6), 'too few samples'),
    (lambda u, y, s: arx_least_squares(np.ones(50), y, s), 'linearly dependent'),
    (lambda u, y, s: one_step_prediction(u, y, [1.0, 2.0], s), 'theta has 2 elements'),
    (lambda u, y, s: simulate(u, y, np.zeros(4), s, start=1), 'before the first sample'),
    (lambda u, y, s: one_step_prediction(u, y[:-1], np.zeros(4), s), 'differ in length'),
    (lambda u, y, s: arx_least_squares(np.r_[u[:-1], np.nan], y, s), 'non-finite'),
    (lambda u, y, s: autocorrelation(u[:10], max_lag=10), 'more residuals than lags'),
    (lambda u, y, s: autocorrelation(u, max_lag=0), 'max_lag'),
    (lambda u, y, s: autocorrelation(np.zeros(50)), 'all zero'),
    (lambda u, y, s: cross_correlation(u, y, threshold=1.0), 'threshold'),
    (lambda u, y, s: compare_orders(u, y, split=50), 'split'),
])
def test_bad_arguments_raise_clear_value_errors(call, reason):
    rng = np.random.default_rng(0)
    u, y = rng.standard_normal(50), rng.standard_normal(50)
    with pytest.raises(ValueError, match=reason):
        call(u, y, ArxStructure(na=2, nb=2, d=0))
