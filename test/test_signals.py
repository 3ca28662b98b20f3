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


"""The excitation generators: closed forms, LFSR truth tables, edges, seeds, validation."""

import math

import numpy as np
import pytest

from servo_ident.signals import (Chirp, lfsr_sequence, Multisine, Noise, Prbs, Signal, Sine,
                                 Square, Step, Sum)

T = np.arange(5000) * 1e-3


def test_sine_closed_form_scalar_and_vector():
    g = Sine(amplitude=2.0, frequency=3.0, phase=0.5, offset=0.1)
    np.testing.assert_allclose(g(T), 0.1 + 2.0 * np.sin(2 * np.pi * 3.0 * T + 0.5), atol=1e-15)
    assert isinstance(g(0.25), float)
    assert g(0.25) == pytest.approx(0.1 + 2.0 * math.sin(1.5 * math.pi + 0.5))
    np.testing.assert_array_equal(g.sample(100, 1e-3), g(T[:100]))


@pytest.mark.parametrize('phases', ['schroeder', 'random'])
def test_multisine_lines_and_bound(phases):
    freqs = (1.0, 7.0, 13.0, 40.0)
    g = Multisine(amplitude=1.5, frequencies=freqs, offset=0.2, phases=phases, seed=3)
    x = g.sample(10000, 1e-3)          # 10 s: every line has an integer number of periods
    assert np.max(np.abs(x - 0.2)) <= 1.5
    spectrum = np.abs(np.fft.rfft(x - 0.2)) / 5000
    lines = np.flatnonzero(spectrum > 1e-6)
    np.testing.assert_array_equal(lines, np.array(freqs) * 10)
    np.testing.assert_allclose(spectrum[lines], 1.5 / 4, rtol=1e-9)
    unit = Multisine(frequencies=freqs, phases=phases, seed=3)
    assert unit(0.123) == pytest.approx((g(0.123) - 0.2) / 1.5)


def test_multisine_random_phases_depend_on_the_seed():
    a = Multisine(frequencies=(1.0, 2.0), phases='random', seed=1)
    b = Multisine(frequencies=(1.0, 2.0), phases='random', seed=2)
    again = Multisine(frequencies=(1.0, 2.0), phases='random', seed=1)
    assert a(0.1) != b(0.1) and a(0.1) == again(0.1)


@pytest.mark.parametrize('method', ['linear', 'logarithmic'])
def test_chirp_instantaneous_frequency(method):
    g = Chirp(amplitude=1.0, f0=1.0, f1=50.0, duration=4.0, method=method)
    t = np.arange(400000) * 1e-5
    x = g(t)
    up = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))       # one upward crossing per cycle
    t_up = t[up]
    f_measured = 1.0 / np.diff(t_up)
    t_mid = 0.5 * (t_up[1:] + t_up[:-1])
    if method == 'linear':
        f_expected = 1.0 + 49.0 * t_mid / 4.0
    else:
        f_expected = 50.0 ** (t_mid / 4.0)
    np.testing.assert_allclose(f_measured, f_expected, rtol=0.02)
    assert g(4.0 + 0.3) == pytest.approx(g(0.3))             # repeats every duration


@pytest.mark.parametrize('order', sorted(set(range(2, 17))))
def test_lfsr_is_maximum_length(order):
    bits = lfsr_sequence(order)
    n = 2 ** order - 1
    assert bits.size == n and int(bits.sum()) == 2 ** (order - 1)
    # an m-sequence shows every non-zero order-bit word exactly once per period
    ext = np.r_[bits, bits[:order - 1]].astype(np.int64)
    words = sum(ext[i:i + n] << i for i in range(order))
    assert np.unique(words).size == n and words.min() >= 1


def test_prbs_levels_clock_period_and_seed():
    g = Prbs(amplitude=0.3, clock=5e-3, order=7, offset=0.1, seed=4)
    x = g(T)
    assert set(np.round(x, 12)) == {-0.2, 0.4}
    np.testing.assert_array_equal(x[:5], x[0])               # held over one clock (5 samples)
    changes = np.flatnonzero(np.diff(x)) + 1
    assert np.all(changes % 5 == 0)                          # switches only at clock edges
    assert g.period == pytest.approx(127 * 5e-3)
    np.testing.assert_array_equal(g(T + g.period), x)
    other = Prbs(amplitude=0.3, clock=5e-3, order=7, offset=0.1, seed=5)(T)
    assert not np.array_equal(x, other)
    # the autocorrelation of an m-sequence is two-valued: 1 at lag 0, -1/N elsewhere
    bits = 2.0 * lfsr_sequence(7) - 1.0
    r = np.array([np.dot(bits, np.roll(bits, k)) for k in range(127)]) / 127
    np.testing.assert_allclose(r[1:], -1.0 / 127, atol=1e-12)


def test_step_and_square_switch_at_sampled_edges():
    s = Step(amplitude=2.0, time=0.003, offset=-1.0)
    t = np.arange(6) * 1e-3      # 0.003 is 3 * 0.001 only up to floating-point error
    np.testing.assert_array_equal(s(t), [-1, -1, -1, 1, 1, 1])
    q = Square(amplitude=1.0, frequency=100.0, duty=0.3)
    x = q(np.arange(20) * 1e-3)
    np.testing.assert_array_equal(x, np.tile([1, 1, 1, -1, -1, -1, -1, -1, -1, -1], 2))
    assert q(np.array([0.0015])) == pytest.approx(1.0)


def test_noise_is_uniform_white_and_a_pure_function_of_time():
    g = Noise(amplitude=0.5, sample_time=1e-3, seed=9)
    x = g.sample(50000, 1e-3)
    assert np.max(np.abs(x)) <= 0.5
    assert np.var(x) == pytest.approx(0.25 / 3, rel=0.03)     # uniform on [-a, a]
    r1 = np.dot(x[1:], x[:-1]) / np.dot(x, x)
    assert abs(r1) < 3 / math.sqrt(x.size)
    assert g(0.0105) == x[10]                                  # held over its sample
    assert g(np.array([0.017]))[0] == x[17]
    assert Noise(seed=10)(0.0) != Noise(seed=9)(0.0)


def test_signals_add():
    g = Sine(amplitude=0.01, frequency=0.5) + Prbs(amplitude=0.001, seed=1) + Step(0.1)
    assert isinstance(g, Sum) and len(g.parts) == 3
    parts = (Sine(amplitude=0.01, frequency=0.5)(T) + Prbs(amplitude=0.001, seed=1)(T)
             + Step(0.1)(T))
    np.testing.assert_allclose(g(T), parts)
    assert isinstance(g, Signal) and isinstance(g(0.2), float)


@pytest.mark.parametrize('factory, fragment', [
    (lambda: Sine(frequency=0.0), 'frequency must be positive'),
    (lambda: Sine(amplitude=float('inf')), 'amplitude must be finite'),
    (lambda: Multisine(frequencies=()), 'at least one frequency'),
    (lambda: Multisine(phases='zero'), "phases must be 'schroeder' or 'random'"),
    (lambda: Chirp(method='cubic'), "method must be 'linear' or 'logarithmic'"),
    (lambda: Chirp(duration=-1.0), 'duration must be positive'),
    (lambda: Prbs(order=30), 'PRBS order must be in'),
    (lambda: Prbs(seed=-1), 'seed must be a non-negative integer'),
    (lambda: Square(duty=1.0), 'duty must be in'),
    (lambda: Noise(sample_time=0.0), 'sample_time must be positive'),
    (lambda: Sum((Sine(), 3.0)), 'Sum parts must be signals'),
    (lambda: Sine().sample(-1, 1e-3), 'n must be a non-negative integer'),
])
def test_invalid_arguments_are_refused(factory, fragment):
    with pytest.raises(ValueError, match=fragment):
        factory()
