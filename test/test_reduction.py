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
Reduction of the plant to the ARX structure and the model error (control.reduction).

Oracles: a system that is exactly ARX (an ``ArxModel``, and the ZOH of ``K / (tau s + 1)``,
whose ARX(1, 1) is ``b = K (1 - e^{-T0/tau})``, ``a = -e^{-T0/tau}``) is recovered to 1e-9;
the model error of the true model is 0 and of a gain error of 10 % is exactly 0.1; the
ZOH of the stand's linearisation equals scipy's discretisation (``LinearModel.discretise``).
"""

import math

import control
import numpy as np
import pytest

from servo_ident.control.model import ArxModel
from servo_ident.control.reduction import (band_grid, frequency_response, model_error,
                                           reduce_to_arx, sampled_plant)
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.plant.linearise import linearise
from servo_ident.plant.params import PlantParams

T0 = 1e-3


@pytest.mark.parametrize('na, nb, d, theta', [
    (3, 2, 1, [-2.2, 1.7, -0.5, 0.02, 0.015]),
    (3, 3, 0, [-2.5, 2.1, -0.58, 1e-3, 2e-3, -5e-4]),
    (2, 2, 2, [-1.5, 0.56, 0.3, -0.1]),
])
def test_exact_arx_is_recovered(na, nb, d, theta):
    s = ArxStructure(na=na, nb=nb, d=d)
    model = ArxModel(theta, na=na, nb=nb, d=d, T0=T0)
    np.testing.assert_allclose(reduce_to_arx(model, s, T0), theta, rtol=0, atol=1e-9)
    for norm in ('relative', 'absolute'):                # rounding only (poles near z = 1)
        assert model_error(theta, s, T0, model, norm=norm) < 1e-11


def test_first_order_continuous_plant_is_exactly_arx_1_1():
    k, tau = 2.5, 0.02
    plant = control.tf([k], [tau, 1.0])
    a = -math.exp(-T0 / tau)
    theta = [a, k * (1.0 + a)]
    s = ArxStructure(na=1, nb=1, d=0)
    np.testing.assert_allclose(reduce_to_arx(plant, s, T0), theta, rtol=0, atol=1e-9)
    assert model_error(theta, s, T0, plant) < 1e-12
    # a 10 % gain error is a relative error of exactly 0.1 at every frequency
    for norm in ('relative', 'absolute'):
        assert model_error([a, 1.1 * theta[1]], s, T0, plant, norm=norm) == pytest.approx(
            0.1, rel=1e-9)


def test_model_error_norms_over_the_grid():
    s = ArxStructure(na=1, nb=1, d=0)
    true = ArxModel([-0.9, 0.1], na=1, nb=1, T0=T0)
    other = [-0.8, 0.2]
    w = 2 * np.pi * np.logspace(-1, math.log10(20.0), 200)
    np.testing.assert_allclose(band_grid(), w, rtol=1e-15)
    zinv = np.exp(-1j * w * T0)
    g_t = 0.1 * zinv / (1 - 0.9 * zinv)
    g_o = 0.2 * zinv / (1 - 0.8 * zinv)
    expected = np.sqrt(np.sum(np.abs(g_o - g_t) ** 2) / np.sum(np.abs(g_t) ** 2))
    assert model_error(other, s, T0, true, norm='absolute') == pytest.approx(expected,
                                                                             rel=1e-12)
    pointwise = np.sqrt(np.mean(np.abs(g_o / g_t - 1.0) ** 2))
    assert model_error(other, s, T0, true) == pytest.approx(pointwise, rel=1e-12)
    assert abs(pointwise - expected) > 0.02             # the two norms are not the same
    with pytest.raises(ValueError, match='norm'):
        model_error(other, s, T0, true, norm='max')


def test_stand_linearisation_zoh_and_its_reduction():
    lin = linearise(PlantParams())
    ad, bd, cd, dd = lin.discretise(T0)
    w = band_grid(n=50)
    zoh = control.ss(ad, bd, cd, dd, T0)
    np.testing.assert_allclose(frequency_response(lin, T0, w),
                               np.asarray(control.frequency_response(zoh, w).complex).ravel(),
                               rtol=1e-9)
    assert sampled_plant(lin, T0).dt == T0
    s = ArxStructure(na=3, nb=3, d=0)
    theta = reduce_to_arx(lin, s, T0)
    err = model_error(theta, s, T0, lin)
    assert err < 0.01                          # three poles are enough in 0.1-20 Hz ...
    s2 = ArxStructure(na=2, nb=2, d=0)         # ... two are not (docs/plant.md)
    assert model_error(reduce_to_arx(lin, s2, T0), s2, T0, lin) > 0.1
    # the fit is the best of its kind: perturbing any parameter makes the error larger
    for i in range(s.n_params):
        bumped = np.array(theta)
        bumped[i] *= 1.0 + 1e-4
        assert model_error(bumped, s, T0, lin) > err


def test_bad_plants_and_sample_times_are_rejected():
    s = ArxStructure(na=1, nb=1, d=0)
    with pytest.raises(ValueError, match='T0'):
        model_error([0.1, 0.1], s, 0.0, control.tf([1], [1, 1]))
    with pytest.raises(ValueError, match='dt'):
        model_error([0.1, 0.1], s, T0, control.tf([1], [1, 0.5], 0.01))
    with pytest.raises(ValueError, match='plant must be'):
        model_error([0.1, 0.1], s, T0, 'plant')
    with pytest.raises(ValueError, match='band'):
        band_grid((20.0, 0.1))
