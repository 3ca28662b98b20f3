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
The MIAC's reference and dither: one object over :mod:`servo_ident.signals` (no ROS imports).

The position reference is the paper's sine, or a step, square wave or multisine, around an
offset (mid-stroke for the cylinder). The dither is a small signal added to the valve command
for persistent excitation while the loop is closed (docs/plant.md, "Excitation": a sine alone
excites order 2, the ARX(3) has six parameters): a PRBS whose clock is a few samples, so that
its power sits in the band of the loop and of the hydraulic resonance rather than above it,
or uniform white noise.

Both are pure functions of the sample instant, so a run is reproducible and the demo can
regenerate the reference it compares against.
"""

import math
from typing import Optional, Sequence

from servo_ident.signals import Multisine, Noise, Prbs, Signal, Sine, Square, Step

SHAPES = ('sine', 'step', 'square', 'multisine')
"""Reference shapes."""
DITHERS = ('none', 'prbs', 'noise')
"""Dither kinds."""

#: Register length of the dither PRBS: period (2^15 - 1) clocks, longer than any run here.
PRBS_ORDER = 15


def _check(name: str, value: float, positive: bool = False) -> float:
    value = float(value)
    if not math.isfinite(value) or (positive and value <= 0.0):
        raise ValueError(f'{name} must be {"positive" if positive else "finite"}, got {value!r}')
    return value


def reference_signal(shape: str = 'sine', *, offset: float = 0.0, amplitude: float = 1.0,
                     frequency: float = 1.0, frequencies: Sequence[float] = (0.5, 1.0, 2.0),
                     start_time: float = 0.0, seed: int = 0) -> Signal:
    """
    Return the reference of ``shape`` as a :class:`~servo_ident.signals.Signal`.

    ``sine``: ``offset + amplitude sin(2 pi frequency t)``; ``square``: +-``amplitude`` at
    ``frequency``; ``step``: ``offset`` before ``start_time``, ``offset + amplitude`` after;
    ``multisine``: Schroeder-phased lines at ``frequencies`` with ``|r - offset| <=
    amplitude``. ValueError names the argument that is wrong.
    """
    offset = _check('offset', offset)
    amplitude = _check('amplitude', amplitude)
    if shape == 'sine':
        return Sine(amplitude=amplitude, frequency=_check('frequency', frequency, True),
                    offset=offset)
    if shape == 'square':
        return Square(amplitude=amplitude, frequency=_check('frequency', frequency, True),
                      offset=offset)
    if shape == 'step':
        return Step(amplitude=amplitude, time=_check('start_time', start_time), offset=offset)
    if shape == 'multisine':
        freqs = tuple(_check('frequencies', f, True) for f in frequencies)
        if not freqs:
            raise ValueError('frequencies must hold at least one frequency for a multisine')
        return Multisine(amplitude=amplitude, frequencies=freqs, offset=offset, seed=seed)
    raise ValueError(f'shape must be one of {", ".join(SHAPES)}, got {shape!r}')


def dither_signal(kind: str = 'prbs', *, amplitude: float = 0.0, clock: float = 1e-3,
                  seed: int = 0) -> Optional[Signal]:
    """
    Return the dither signal, or None for ``kind='none'`` or a zero amplitude.

    ``prbs``: ``+-amplitude`` with bit time ``clock``; ``noise``: uniform in
    ``+-amplitude``, held over ``clock``.
    """
    amplitude = _check('dither amplitude', amplitude)
    if amplitude < 0.0:
        raise ValueError(f'dither amplitude must be >= 0, got {amplitude!r}')
    clock = _check('dither clock', clock, True)
    if kind not in DITHERS:
        raise ValueError(f'dither must be one of {", ".join(DITHERS)}, got {kind!r}')
    if kind == 'none' or amplitude == 0.0:
        return None
    if kind == 'prbs':
        return Prbs(amplitude=amplitude, clock=clock, order=PRBS_ORDER, seed=seed)
    return Noise(amplitude=amplitude, sample_time=clock, seed=seed)


class ReferenceGenerator:
    """
    Reference ``r(t)`` and command dither ``w(t)`` of the MIAC (module docstring).

    Parameters
    ----------
    shape, offset, amplitude, frequency, frequencies, start_time
        The reference (:func:`reference_signal`); units of the controlled quantity
        (metres of piston position in closed loop, normalised command in open loop).
    dither, dither_amplitude, dither_clock
        The dither (:func:`dither_signal`), in normalised command units.
    seed : int
        Seed of the multisine phases (random), the PRBS phase and the noise.

    Examples
    --------
    >>> g = ReferenceGenerator('sine', offset=0.1, amplitude=0.03, frequency=0.5,
    ...                        dither='prbs', dither_amplitude=0.02, dither_clock=0.005)
    >>> round(g.reference(0.5), 4), abs(g.dither(0.0))
    (0.13, 0.02)

    """

    def __init__(self, shape: str = 'sine', *, offset: float = 0.0, amplitude: float = 1.0,
                 frequency: float = 1.0, frequencies: Sequence[float] = (0.5, 1.0, 2.0),
                 start_time: float = 0.0, dither: str = 'none', dither_amplitude: float = 0.0,
                 dither_clock: float = 1e-3, seed: int = 0) -> None:
        self.shape = shape
        self._reference = reference_signal(shape, offset=offset, amplitude=amplitude,
                                           frequency=frequency, frequencies=frequencies,
                                           start_time=start_time, seed=seed)
        self._dither = dither_signal(dither, amplitude=dither_amplitude, clock=dither_clock,
                                     seed=seed)

    @property
    def reference_signal(self) -> Signal:
        """Return the reference as a vectorised signal (for plots and summaries)."""
        return self._reference

    @property
    def dither_signal(self) -> Optional[Signal]:
        """Return the dither signal, or None when there is none."""
        return self._dither

    def reference(self, t: float) -> float:
        """Return ``r(t)``."""
        return float(self._reference(t))

    def dither(self, t: float) -> float:
        """Return ``w(t)`` (0 without dither)."""
        return 0.0 if self._dither is None else float(self._dither(t))
