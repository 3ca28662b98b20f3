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

"""Tests of the on-line health measures (excitation, sliding residual whiteness)."""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from scipy.signal import lfilter

from servo_ident.estimation.health import Excitation, ResidualWindow
from servo_ident.estimation.regressor import ArxStructure, regression_matrix
from servo_ident.estimation.validation import aic, autocorrelation


def weighted_oracle(zs, us, memory):
    """Return the weighted mean of z z' and the weighted variance of u, computed directly."""
    a = 1.0 - 1.0 / memory
    t = len(zs)
    w = a ** np.arange(t - 1, -1, -1)
    w = w / w.sum()
    info = np.einsum('k,ki,kj->ij', w, zs, zs)
    mean = np.dot(w, us)
    return info, float(np.dot(w, (us - mean) ** 2))


def arx_record(u, theta, na, noise, rng):
    a = np.concatenate(([1.0], theta[:na]))
    b = np.concatenate(([0.0], theta[na:]))
    return lfilter(b, a, u) + noise * rng.standard_normal(u.size)


def test_information_matrix_and_input_variance_match_the_weighted_sums():
    rng = np.random.default_rng(3)
    zs = rng.standard_normal((300, 4)) * [1.0, 2.0, 0.1, 5.0]
    us = rng.standard_normal(300) + 0.5
    exc = Excitation(4, memory=50)
    for z, u in zip(zs, us):
        exc.update(z, u)
    info, var = weighted_oracle(zs, us, 50)
    assert_allclose(exc.information, info, rtol=1e-12, atol=1e-14)
    eig = np.linalg.eigvalsh(info)
    assert exc.min_eig() == pytest.approx(eig[0], rel=1e-10)
    assert exc.condition() == pytest.approx(eig[-1] / eig[0], rel=1e-10)
    assert exc.input_variance() == pytest.approx(var, rel=1e-10)
    assert exc.count == 300


def test_a_single_sinusoid_does_not_excite_an_arx3_model():
    rng = np.random.default_rng(4)
    s = ArxStructure(3, 3, 0)
    theta = np.array([-2.3, 1.8, -0.5, 0.05, 0.04, 0.03])
    t = np.arange(4000)
    results = {}
    for name, u in (('sine', np.sin(2 * np.pi * 0.01 * t)),
                    ('noise', rng.standard_normal(t.size))):
        y = arx_record(u, theta, 3, 0.0, rng)
        z, _ = regression_matrix(s, u, y)
        exc = Excitation(6, memory=500)
        for row, uk in zip(z, u[3:]):
            exc.update(row, uk)
        results[name] = (exc.min_eig(), exc.condition())
    assert results['sine'][0] < 1e-9 * results['noise'][0]
    assert results['sine'][1] > 1e8 > results['noise'][1]


def test_excitation_before_any_sample_and_after_reset():
    exc = Excitation(2, memory=10)
    assert exc.information is None
    assert exc.min_eig() == 0.0 and exc.condition() == math.inf
    assert exc.input_variance() == 0.0
    exc.update(np.array([1.0, 0.0]), 1.0)
    assert exc.condition() == math.inf  # rank one
    exc.reset()
    assert exc.information is None and exc.count == 0


def test_residual_window_keeps_the_newest_in_order():
    w = ResidualWindow(5)
    for v in range(3):
        w.push(float(v))
    assert_allclose(w.values(), [0.0, 1.0, 2.0])
    assert not w.full and w.mse() == pytest.approx(5.0 / 3.0)
    for v in range(3, 12):
        w.push(float(v))
    assert w.full and w.count == 5
    assert_allclose(w.values(), [7.0, 8.0, 9.0, 10.0, 11.0])
    assert w.mse() == pytest.approx(np.mean(np.arange(7.0, 12.0) ** 2))
    w.reset()
    assert w.count == 0 and math.isnan(w.mse())


def test_sliding_whiteness_and_aic_equal_the_batch_tests_on_the_window():
    rng = np.random.default_rng(5)
    white = rng.standard_normal(1700)
    coloured = lfilter([1.0], [1.0, -0.6], rng.standard_normal(1700))
    for e, passed in ((white, True), (coloured, False)):
        w = ResidualWindow(600)
        for v in e:
            w.push(v)
        test = w.whiteness(max_lag=20, threshold=0.05)
        ref = autocorrelation(e[-600:], 20, 0.05)
        assert_allclose(test.r, ref.r, rtol=1e-12)
        assert test.passed is ref.passed is passed
        assert w.aic(6) == pytest.approx(aic(e[-600:], 6), rel=1e-12)


def test_whiteness_is_none_while_the_window_is_too_short_or_zero():
    w = ResidualWindow(1000)
    for v in np.random.default_rng(6).standard_normal(100):
        w.push(v)
    assert w.whiteness(max_lag=25) is None
    assert w.whiteness(max_lag=20) is not None
    z = ResidualWindow(200)
    for _ in range(200):
        z.push(0.0)
    assert z.whiteness(max_lag=10) is None
    assert math.isnan(ResidualWindow(10).aic(6))


@pytest.mark.parametrize('build, reason', [
    (lambda: Excitation(0), 'n_params must be an integer >= 1'),
    (lambda: Excitation(3, memory=1), 'memory must be an integer >= 2'),
    (lambda: Excitation(3, memory=2.5), 'memory must be an integer >= 2'),
    (lambda: ResidualWindow(1), 'size must be an integer >= 2'),
    (lambda: ResidualWindow(True), 'size must be an integer >= 2'),
])
def test_constructors_validate(build, reason):
    with pytest.raises(ValueError, match=reason):
        build()
