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

"""The MIAC's reference and dither generator against closed forms."""

import math

import numpy as np
import pytest

from servo_ident.reference import dither_signal, reference_signal, ReferenceGenerator

T = np.arange(2000) * 1e-3


def test_shapes_against_closed_forms():
    sine = reference_signal('sine', offset=0.1, amplitude=0.03, frequency=0.5)
    np.testing.assert_allclose(sine(T), 0.1 + 0.03 * np.sin(np.pi * T), rtol=0, atol=1e-15)
    step = reference_signal('step', offset=0.1, amplitude=0.02, start_time=0.5)
    np.testing.assert_allclose(step(T), np.where(T >= 0.5 - 1e-12, 0.12, 0.1), rtol=0,
                               atol=1e-15)
    square = reference_signal('square', offset=0.0, amplitude=1.0, frequency=2.0)
    assert square(0.1) == 1.0 and square(0.3) == -1.0
    multi = reference_signal('multisine', offset=0.1, amplitude=0.03,
                             frequencies=(0.5, 1.0, 2.0))
    assert np.max(np.abs(multi(T) - 0.1)) <= 0.03 + 1e-15
    spectrum = np.abs(np.fft.rfft(multi(T) - 0.1))      # 2 s: bins every 0.5 Hz
    assert set(np.argsort(spectrum)[-3:]) == {1, 2, 4}


def test_dither_prbs_noise_and_none():
    prbs = dither_signal('prbs', amplitude=0.02, clock=0.005, seed=1)
    values = prbs(T)
    assert set(np.round(values, 12)) == {-0.02, 0.02}
    held = values.reshape(-1, 5)                       # one bit per 5 samples
    assert np.all(held == held[:, :1])
    noise = dither_signal('noise', amplitude=0.01, clock=0.001, seed=2)(T)
    assert np.max(np.abs(noise)) <= 0.01 and abs(np.mean(noise)) < 1e-3
    assert dither_signal('none', amplitude=0.5) is None
    assert dither_signal('prbs', amplitude=0.0) is None


def test_generator_is_a_pure_function_of_time():
    g = ReferenceGenerator('sine', offset=0.1, amplitude=0.03, frequency=0.5, dither='prbs',
                           dither_amplitude=0.02, dither_clock=0.005, seed=4)
    first = [(g.reference(t), g.dither(t)) for t in T[:50]]
    again = [(g.reference(t), g.dither(t)) for t in T[:50]]
    assert first == again
    assert g.reference(0.5) == pytest.approx(0.13, abs=1e-15)
    assert ReferenceGenerator('step').dither(0.3) == 0.0


@pytest.mark.parametrize('kwargs, words', [
    ({'shape': 'ramp'}, 'shape must be one of'),
    ({'shape': 'sine', 'frequency': 0.0}, 'frequency must be positive'),
    ({'shape': 'multisine', 'frequencies': ()}, 'at least one frequency'),
    ({'shape': 'sine', 'offset': math.nan}, 'offset must be finite'),
    ({'dither': 'chirp'}, 'dither must be one of'),
    ({'dither': 'prbs', 'dither_amplitude': -0.1}, 'dither amplitude must be >= 0'),
    ({'dither': 'prbs', 'dither_amplitude': 0.1, 'dither_clock': 0.0}, 'dither clock'),
])
def test_invalid_arguments_raise_with_the_reason(kwargs, words):
    with pytest.raises(ValueError, match=words):
        ReferenceGenerator(**kwargs)
