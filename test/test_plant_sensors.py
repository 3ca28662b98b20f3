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


"""The converters and transducers: saturation, quantisation steps, noise statistics."""

import numpy as np
import pytest

from servo_ident.plant import dac_output, PlantParams, quantise, Transducer


def test_dac_saturates_and_rounds_to_16_bit_codes():
    lsb = 2.0 / 2 ** 16  # normalised: 20 V over 65536 codes, 10 V = 1
    assert dac_output(0.0, 16) == 0.0
    assert dac_output(5.0, 16) == 1.0 - lsb       # largest code of a bipolar converter
    assert dac_output(-5.0, 16) == -1.0           # smallest code
    assert dac_output(0.01, 16) == pytest.approx(round(0.01 / lsb) * lsb, abs=0)
    u = np.random.default_rng(1).uniform(-1.0, 1.0, 1000)
    out = dac_output(u, 16)
    assert np.max(np.abs(out - u)) <= lsb / 2 + 1e-15
    np.testing.assert_allclose(out / lsb, np.rint(out / lsb), atol=1e-9)  # on the code grid
    assert [dac_output(float(v), 16) for v in u[:20]] == list(out[:20])   # scalar path agrees


def test_quantise_at_8_bit_by_hand():
    lsb = 20.0 / 256
    assert quantise(0.5 * lsb, 8) == 0.0          # half a step rounds to even
    assert quantise(1.5 * lsb, 8) == pytest.approx(2 * lsb)
    assert quantise(100.0, 8) == pytest.approx(127 * lsb)
    assert quantise(-100.0, 8) == pytest.approx(-128 * lsb)


def test_position_transducer_resolution_matches_the_spec():
    p = PlantParams()
    position = Transducer(p.position_range, 0.0, p.adc_bits)
    # docs/plant.md: 10 V over 225 mm, 16 bit over +-10 V: 6.9 um per LSB
    assert position.resolution == pytest.approx(6.87e-6, rel=1e-3)
    force = Transducer(p.force_range, 0.0, p.adc_bits)
    assert force.resolution == pytest.approx(20e3 / 2 ** 16)   # 0.305 N
    x = np.linspace(0.0, 0.2, 777)
    err = position.convert(x) - x
    assert np.max(np.abs(err)) <= position.resolution / 2 + 1e-15


def test_transducer_noise_has_the_configured_sigma():
    rng = np.random.default_rng(3)
    sensor = Transducer(span=1e4, sigma=5.0, bits=16)
    readings = sensor.read(np.full(20000, 1234.5), rng)
    # quantisation adds lsb^2 / 12 (0.0078 N^2) to 25 N^2: negligible at this tolerance
    assert np.std(readings) == pytest.approx(5.0, rel=0.03)
    assert np.mean(readings) == pytest.approx(1234.5, abs=0.2)
    assert isinstance(sensor.read(1.0, rng), float)


def test_transducer_saturates_at_the_converter_range():
    sensor = Transducer(span=0.225, sigma=0.0, bits=16)
    assert sensor.convert(1.0) == pytest.approx(0.225 * (1 - 2 ** -15))


@pytest.mark.parametrize('kwargs, fragment', [
    ({'span': 0.0, 'sigma': 1.0, 'bits': 16}, 'span must be positive'),
    ({'span': 1.0, 'sigma': -1.0, 'bits': 16}, 'noise sigma must be >= 0'),
    ({'span': 1.0, 'sigma': 1.0, 'bits': 0}, 'bits must be in'),
])
def test_transducer_refuses_nonsense(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        Transducer(**kwargs)
