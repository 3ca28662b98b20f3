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
The converters and transducers of the sampled interface (docs/plant.md "Sampled interface").

A bipolar converter over +-10 V with ``bits`` of resolution has ``2^bits`` codes of
``20 V / 2^bits`` (0.305 mV at 16 bit) from ``-2^(bits-1)`` to ``2^(bits-1) - 1``: the
D/A output saturates at +-10 V and rounds to the nearest code, as does the A/D input.
A transducer maps its ``span`` (the physical value that gives 10 V) onto that range and
adds Gaussian noise before conversion.
"""

from dataclasses import dataclass
import math

import numpy as np

from servo_ident.plant.params import FULL_SCALE_VOLTS


def quantise(volts, bits: int):
    """
    Return ``volts`` saturated and rounded to a ``bits``-bit bipolar +-10 V converter's codes.

    Works on scalars (a fast path in plain Python) and arrays; the result is the converter's
    output in volts. Rounding is half to even, like ``numpy.rint``.
    """
    lsb = 2.0 * FULL_SCALE_VOLTS / 2 ** bits
    if isinstance(volts, float) and math.isfinite(volts):
        return min(max(round(volts / lsb), -2 ** (bits - 1)), 2 ** (bits - 1) - 1) * lsb
    code = np.clip(np.rint(np.asarray(volts, dtype=float) / lsb),
                   -2 ** (bits - 1), 2 ** (bits - 1) - 1)
    out = code * lsb
    return float(out) if out.ndim == 0 else out


def dac_output(command, bits: int):
    """
    Return the normalised command the D/A really produces for a normalised ``command``.

    +-1 is +-10 V: saturation at the converter's range, then rounding to its codes (so +1
    becomes ``1 - 2^(1-bits)``, the largest code).
    """
    if isinstance(command, float):
        return quantise(command * FULL_SCALE_VOLTS, bits) / FULL_SCALE_VOLTS
    return quantise(np.asarray(command, dtype=float) * FULL_SCALE_VOLTS, bits) / FULL_SCALE_VOLTS


@dataclass(frozen=True)
class Transducer:
    """
    A transducer (``span`` gives 10 V, Gaussian noise ``sigma``) read by a ``bits``-bit A/D.

    ``read(value, rng)`` returns the value the A/D reports, in physical units: the true value
    plus noise, saturated at +-10 V and quantised to ``span / 10 V * 20 V / 2^bits``.
    """

    span: float
    sigma: float
    bits: int

    def __post_init__(self) -> None:
        """Check the span, the noise and the resolution."""
        if not self.span > 0.0:
            raise ValueError(f'transducer span must be positive, got {self.span!r}')
        if not self.sigma >= 0.0:
            raise ValueError(f'transducer noise sigma must be >= 0, got {self.sigma!r}')
        if not 1 <= self.bits <= 32:
            raise ValueError(f'A/D bits must be in [1, 32], got {self.bits!r}')

    @property
    def resolution(self) -> float:
        """Return one A/D step in physical units."""
        return self.span / FULL_SCALE_VOLTS * 2.0 * FULL_SCALE_VOLTS / 2 ** self.bits

    def convert(self, value):
        """Return the A/D reading of an already noisy ``value`` (scalar or array)."""
        if isinstance(value, float):
            return quantise(value * (FULL_SCALE_VOLTS / self.span), self.bits) * (
                self.span / FULL_SCALE_VOLTS)
        volts = np.asarray(value, dtype=float) * (FULL_SCALE_VOLTS / self.span)
        return quantise(volts, self.bits) * (self.span / FULL_SCALE_VOLTS)

    def read(self, value, rng: np.random.Generator):
        """Return the A/D reading of ``value`` (scalar or array) with noise drawn from ``rng``."""
        if isinstance(value, float):
            return self.convert(value + self.sigma * float(rng.standard_normal()))
        value = np.asarray(value, dtype=float)
        return self.convert(value + self.sigma * rng.standard_normal(value.shape))
