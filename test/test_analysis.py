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
Loop analysis (control.analysis) against closed forms and hand-written recurrences.

Oracles: the first-order loop ``K b / (z + a)`` has its margins in closed form; a gain
margin is checked by scaling the loop gain by it and finding a closed-loop pole on the unit
circle (companion-matrix roots, no python-control); a delay margin by adding whole samples
of delay; the step response by the difference equations of plant and controller.
"""

import math

import numpy as np
import pytest

from servo_ident.control.analysis import (bode_data, closed_loop_step, frequency_grid,
                                          stability_margins)
from servo_ident.control.closed_loop import spectral_radius
from servo_ident.control.design import Design
from servo_ident.control.model import ArxModel
from servo_ident.control.pole_placement import pole_placement


def _p_design(k, T0):
    """Return a pure P controller in velocity form: (1 - z^-1) u = K (1 - z^-1) e."""
    return Design(rule='p', q=(k, -k), T0=T0)


@pytest.mark.parametrize('a, b, k', [(-0.9, 0.1, 5.0), (-0.5, 0.2, 3.0), (0.3, 0.5, 1.5)])
def test_first_order_margins_closed_form(a, b, k):
    T0 = 0.01
    model = ArxModel([a, b], na=1, nb=1, T0=T0)
    m = stability_margins(model, _p_design(k, T0))
    # L(z) = K b / (z + a): the phase reaches -180 deg only at z = -1, L(-1) = K b / (a - 1).
    assert m.gain_margin == pytest.approx((1.0 - a) / (k * b), rel=1e-12)
    assert m.phase_crossover == pytest.approx(math.pi / T0, rel=1e-12)
    # |L| = 1: K^2 b^2 = 1 + a^2 + 2 a cos(w T0)
    w = math.acos((k * k * b * b - 1.0 - a * a) / (2.0 * a))
    pm = 180.0 - math.degrees(math.atan2(math.sin(w), math.cos(w) + a))
    assert m.gain_crossover == pytest.approx(w / T0, rel=1e-9)
    assert m.phase_margin == pytest.approx(pm, rel=1e-9)
    assert m.delay_margin == pytest.approx(math.radians(pm) / (w / T0), rel=1e-9)
    assert m.delay_margin_samples == pytest.approx(m.delay_margin / T0, rel=1e-12)
    assert m.stable == (abs(a + k * b) < 1.0)
    assert m.spectral_radius == pytest.approx(abs(-a - k * b), rel=1e-12)
    assert m.gain_margin_db == pytest.approx(20.0 * math.log10(m.gain_margin), rel=1e-12)


def _cylinder(T0=1e-3):
    """ZOH-like ARX(3, 3) of an integrator plus a lightly damped pair (about 59 Hz)."""
    w, zeta = 2 * math.pi * 59.0, 0.05
    r = math.exp(-zeta * w * T0)
    c = math.cos(w * T0 * math.sqrt(1 - zeta ** 2))
    a = np.convolve([1.0, -1.0], [1.0, -2.0 * r * c, r * r])
    return ArxModel(list(a[1:]) + [2e-4, 6e-4, 1.5e-4], na=3, nb=3, T0=T0)


def test_gain_margin_puts_a_pole_on_the_unit_circle():
    model = _cylinder()
    design = pole_placement(model, omega=40.0, zeta=0.9)
    m = stability_margins(model, design)
    assert m.stable and 1.0 < m.gain_margin < 1e3
    scaled = Design(rule='x', q=tuple(m.gain_margin * q for q in design.q), r=design.r,
                    T0=design.T0)
    assert spectral_radius(model, scaled) == pytest.approx(1.0, abs=1e-7)
    below = Design(rule='x', q=tuple(0.98 * m.gain_margin * q for q in design.q),
                   r=design.r, T0=design.T0)
    assert spectral_radius(model, below) < 1.0


def test_delay_margin_counts_the_samples_of_delay_the_loop_tolerates():
    model = _cylinder()
    design = pole_placement(model, omega=40.0, zeta=0.9)
    m = stability_margins(model, design)
    samples = m.delay_margin_samples
    assert 1.0 < samples < 500.0
    ok, bad = int(math.floor(samples)), int(math.ceil(samples))
    theta = model.theta
    delayed = [ArxModel(theta, na=3, nb=3, d=d, T0=model.T0) for d in (ok, bad)]
    assert spectral_radius(delayed[0], design) < 1.0
    assert spectral_radius(delayed[1], design) > 1.0


def test_step_response_matches_the_difference_equations():
    model = _cylinder()
    design = pole_placement(model, omega=40.0, zeta=0.9)
    t, y = closed_loop_step(model, design, 0.3)
    n = t.size
    assert n == 301 and t[-1] == pytest.approx(0.3)
    a, bd = model.a, model.bd
    r_full = np.convolve([1.0, -1.0], design.r)
    q = np.array(design.q)
    ys, us = np.zeros(n), np.zeros(n)
    for k in range(n):
        acc = sum(bd[i] * us[k - i] for i in range(1, bd.size) if k - i >= 0)
        acc -= sum(a[i] * ys[k - i] for i in range(1, a.size) if k - i >= 0)
        ys[k] = acc
        e = [1.0 - ys[k - i] if k - i >= 0 else 0.0 for i in range(q.size)]
        uk = float(np.dot(q, e))
        uk -= sum(r_full[i] * us[k - i] for i in range(1, r_full.size) if k - i >= 0)
        us[k] = uk
    np.testing.assert_allclose(y, ys, rtol=0, atol=1e-9)
    assert y[-1] == pytest.approx(1.0, abs=1e-3)     # integral action: no offset


def test_bode_data_evaluates_the_model_polynomials():
    model = _cylinder()
    f, mag, phase = bode_data(model, 0.1, 100.0, n=50)
    np.testing.assert_allclose(f, frequency_grid(0.1, 100.0, 50), rtol=1e-15)
    zinv = np.exp(-2j * np.pi * f * model.T0)
    g = np.polyval(model.bd[::-1], zinv) / np.polyval(model.a[::-1], zinv)
    np.testing.assert_allclose(mag, np.abs(g), rtol=1e-9)
    wrapped = np.angle(np.exp(1j * np.radians(phase)))
    np.testing.assert_allclose(wrapped, np.angle(g), atol=1e-9)
    assert np.all(np.abs(np.diff(phase)) < 180.0)    # unwrapped
    assert phase[0] == pytest.approx(-90.0, abs=1.0)  # the integrator at low frequency
    f_def, _, _ = bode_data(model, n=3)
    assert f_def[-1] == pytest.approx(450.0)


def test_margins_serialise_and_bad_arguments_are_rejected():
    model = ArxModel([-0.9, 0.1], na=1, nb=1, T0=0.01)
    d = stability_margins(model, _p_design(1.0, 0.01)).as_dict()
    assert d['stable'] is True and isinstance(d['phase_margin'], float)
    with pytest.raises(ValueError, match='T0'):
        stability_margins(model, _p_design(1.0, 0.02))
    with pytest.raises(ValueError, match='duration'):
        closed_loop_step(model, _p_design(1.0, 0.01), 0.0)
    with pytest.raises(ValueError, match='f_min'):
        frequency_grid(10.0, 1.0)
