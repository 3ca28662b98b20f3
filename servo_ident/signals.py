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
Reference and excitation signals: sine, multisine, chirp, PRBS, step, square, noise.

Every generator is a small frozen object and a pure function of time: ``g(t)`` evaluates at
a float (returns a float) or, vectorised, at an array of instants; ``g.sample(n, ts)`` is
``g(k * ts)`` for ``k = 0..n-1``. Generators add: ``Sine(...) + Prbs(...)`` is a reference
with dither. Random ones (multisine phases, PRBS register, noise) take a ``seed`` and are
reproducible; none keeps state, so two evaluations at the same instant agree.

Persistent excitation (docs/plant.md "Excitation"): a sine excites order 2 only; a multisine of
``n`` lines excites order ``2 n``, a PRBS of register length ``r`` is rich up to its
period ``(2^r - 1)`` clocks.

Piecewise-constant signals (PRBS, step, square, noise) switch *at* their edges: an instant
within 1e-9 of a period of an edge counts as after it, so sample instants ``k * ts``
computed in floating point land on the intended side.
"""

from dataclasses import dataclass, field
import math
from typing import Sequence, Tuple, Union

import numpy as np

Time = Union[float, np.ndarray]

#: Relative tolerance for "at the edge" (see the module docstring).
EDGE_EPS = 1e-9

#: Feedback taps of maximum-length Fibonacci LFSRs, register length -> tap positions.
LFSR_TAPS = {
    2: (2, 1), 3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4),
    9: (9, 5), 10: (10, 7), 11: (11, 9), 12: (12, 11, 10, 4), 13: (13, 12, 11, 8),
    14: (14, 13, 12, 2), 15: (15, 14), 16: (16, 15, 13, 4), 17: (17, 14), 18: (18, 11),
    19: (19, 18, 17, 14), 20: (20, 17),
}


def _finite(name: str, value: float) -> float:
    """Return ``value`` as a float, or raise ValueError unless it is finite."""
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{name} must be finite, got {value!r}')
    return value


def _positive(name: str, value: float) -> float:
    """Return ``value`` as a float, or raise ValueError unless it is finite and > 0."""
    value = _finite(name, value)
    if value <= 0.0:
        raise ValueError(f'{name} must be positive, got {value!r}')
    return value


def _seed(value: int) -> int:
    """Return a validated non-negative integer seed."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f'seed must be a non-negative integer, got {value!r}')
    return int(value)


def _out(values: np.ndarray, scalar: bool) -> Time:
    """Return a float for scalar input, else the array."""
    return float(values) if scalar else values


class Signal:
    """Base of the generators: argument checks, vectorised evaluation, sampling, addition."""

    #: Fields that must be finite numbers, and those that must also be positive.
    FINITE: Tuple[str, ...] = ()
    POSITIVE: Tuple[str, ...] = ()

    def __post_init__(self) -> None:
        """Check the fields named in FINITE and POSITIVE (ValueError with the name)."""
        for name in self.FINITE:
            _finite(name, getattr(self, name))
        for name in self.POSITIVE:
            _positive(name, getattr(self, name))

    def value(self, t: np.ndarray) -> np.ndarray:
        """Return the signal at the instants ``t`` (an array) [override]."""
        raise NotImplementedError

    def __call__(self, t: Time) -> Time:
        """Return the signal at ``t`` (a float gives a float, an array an array)."""
        arr = np.asarray(t, dtype=float)
        return _out(self.value(arr), arr.ndim == 0)

    def sample(self, n: int, ts: float, t0: float = 0.0) -> np.ndarray:
        """Return ``self(t0 + k * ts)`` for ``k = 0..n-1``."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f'n must be a non-negative integer, got {n!r}')
        return np.asarray(self.value(t0 + np.arange(n) * _positive('ts', ts)), dtype=float)

    def __add__(self, other: 'Signal') -> 'Sum':
        """Return the sum of two signals."""
        if not isinstance(other, Signal):
            return NotImplemented
        return Sum((self, other))


@dataclass(frozen=True)
class Sum(Signal):
    """The sum of several signals."""

    parts: Tuple[Signal, ...]

    def __post_init__(self) -> None:
        """Flatten nested sums and check the parts."""
        flat = []
        for part in self.parts:
            if not isinstance(part, Signal):
                raise ValueError(f'Sum parts must be signals, got {type(part).__name__}')
            flat.extend(part.parts if isinstance(part, Sum) else (part,))
        object.__setattr__(self, 'parts', tuple(flat))

    def value(self, t: np.ndarray) -> np.ndarray:
        """Return the sum of the parts at ``t``."""
        total = np.zeros(np.shape(t))
        for part in self.parts:
            total = total + part.value(t)
        return total


@dataclass(frozen=True)
class Sine(Signal):
    """``offset + amplitude sin(2 pi frequency t + phase)``; phase in rad."""

    amplitude: float = 1.0
    frequency: float = 1.0
    phase: float = 0.0
    offset: float = 0.0
    FINITE = ('amplitude', 'phase', 'offset')
    POSITIVE = ('frequency',)

    def value(self, t: np.ndarray) -> np.ndarray:
        """Return the sine at ``t``."""
        return self.offset + self.amplitude * np.sin(2.0 * np.pi * self.frequency * t
                                                     + self.phase)


@dataclass(frozen=True)
class Multisine(Signal):
    """
    A sum of sines at ``frequencies``, each of amplitude ``amplitude / n``.

    So ``|g(t) - offset| <= amplitude`` always. Phases are Schroeder's
    (``-pi k (k - 1) / n``, low crest factor) or, with ``phases='random'``, uniform from
    ``seed``.
    """

    amplitude: float = 1.0
    frequencies: Sequence[float] = (1.0, 2.0, 5.0)
    offset: float = 0.0
    phases: str = 'schroeder'
    seed: int = 0
    _phi: np.ndarray = field(init=False, repr=False, compare=False)
    FINITE = ('amplitude', 'offset')

    def __post_init__(self) -> None:
        """Check the arguments and fix the phases."""
        super().__post_init__()
        freqs = tuple(_positive('frequency', f) for f in self.frequencies)
        if not freqs:
            raise ValueError('a multisine needs at least one frequency')
        object.__setattr__(self, 'frequencies', freqs)
        n = len(freqs)
        if self.phases == 'schroeder':
            k = np.arange(1, n + 1)
            phi = -np.pi * k * (k - 1) / n
        elif self.phases == 'random':
            phi = np.random.default_rng(_seed(self.seed)).uniform(0.0, 2.0 * np.pi, n)
        else:
            raise ValueError(f"phases must be 'schroeder' or 'random', got {self.phases!r}")
        object.__setattr__(self, '_phi', phi)

    def value(self, t: np.ndarray) -> np.ndarray:
        """Return the multisine at ``t``."""
        total = np.zeros(np.shape(t))
        for f, phi in zip(self.frequencies, self._phi):
            total = total + np.sin(2.0 * np.pi * f * t + phi)
        return self.offset + self.amplitude / len(self.frequencies) * total


@dataclass(frozen=True)
class Chirp(Signal):
    """
    A sweep from ``f0`` to ``f1`` over ``duration``, repeated; linear or logarithmic.

    Instantaneous frequency ``f0 + (f1 - f0) tau / T`` (linear) or ``f0 (f1 / f0)^(tau / T)``
    (logarithmic), ``tau = t mod T``; the phase starts at ``phase`` each sweep.
    """

    amplitude: float = 1.0
    f0: float = 0.1
    f1: float = 10.0
    duration: float = 10.0
    method: str = 'linear'
    phase: float = 0.0
    offset: float = 0.0
    FINITE = ('amplitude', 'phase', 'offset')
    POSITIVE = ('f0', 'f1', 'duration')

    def __post_init__(self) -> None:
        """Check the arguments."""
        super().__post_init__()
        if self.method not in ('linear', 'logarithmic'):
            raise ValueError(f"method must be 'linear' or 'logarithmic', got {self.method!r}")

    def value(self, t: np.ndarray) -> np.ndarray:
        """Return the chirp at ``t``."""
        T = self.duration
        tau = np.mod(t, T)
        if self.method == 'linear':
            cycles = self.f0 * tau + 0.5 * (self.f1 - self.f0) * tau ** 2 / T
        elif self.f1 == self.f0:
            cycles = self.f0 * tau
        else:
            k = math.log(self.f1 / self.f0) / T
            cycles = self.f0 * np.expm1(k * tau) / k
        return self.offset + self.amplitude * np.sin(2.0 * np.pi * cycles + self.phase)


def lfsr_sequence(order: int, state: int = 1) -> np.ndarray:
    """
    Return one period (``2^order - 1`` bits, 0/1) of the maximum-length LFSR of ``order``.

    Fibonacci form with the taps of :data:`LFSR_TAPS`; ``state`` is the non-zero initial
    register.
    """
    if order not in LFSR_TAPS:
        raise ValueError(f'PRBS order must be in [{min(LFSR_TAPS)}, {max(LFSR_TAPS)}], '
                         f'got {order!r}')
    n = 2 ** order - 1
    if not 1 <= state <= n:
        raise ValueError(f'LFSR state must be in [1, {n}], got {state!r}')
    shifts = [order - tap for tap in LFSR_TAPS[order]]
    bits = np.empty(n, dtype=np.int8)
    reg = state
    for i in range(n):
        bits[i] = reg & 1
        fb = 0
        for s in shifts:
            fb ^= (reg >> s) & 1
        reg = (reg >> 1) | (fb << (order - 1))
    return bits


@dataclass(frozen=True)
class Prbs(Signal):
    """
    A maximum-length pseudo-random binary sequence: ``offset +- amplitude``.

    One bit per ``clock`` seconds from an LFSR of register length ``order`` (period
    ``(2^order - 1) clock``); ``seed`` picks the initial register, i.e. the phase of the
    sequence.
    """

    amplitude: float = 1.0
    clock: float = 1e-3
    order: int = 10
    offset: float = 0.0
    seed: int = 0
    _bits: np.ndarray = field(init=False, repr=False, compare=False)
    FINITE = ('amplitude', 'offset')
    POSITIVE = ('clock',)

    def __post_init__(self) -> None:
        """Check the arguments and generate one period."""
        super().__post_init__()
        n = 2 ** self.order - 1 if self.order in LFSR_TAPS else 1
        bits = lfsr_sequence(self.order, _seed(self.seed) % n + 1)
        object.__setattr__(self, '_bits', bits)

    @property
    def period(self) -> float:
        """Return the period of the sequence [s]."""
        return self._bits.size * self.clock

    def value(self, t: np.ndarray) -> np.ndarray:
        """Return the PRBS at ``t``."""
        k = np.floor(np.asarray(t) / self.clock + EDGE_EPS).astype(np.int64)
        bits = self._bits[np.mod(k, self._bits.size)]
        return self.offset + self.amplitude * (2.0 * bits - 1.0)


@dataclass(frozen=True)
class Step(Signal):
    """``offset`` before ``time``, ``offset + amplitude`` from ``time`` on."""

    amplitude: float = 1.0
    time: float = 0.0
    offset: float = 0.0
    FINITE = ('amplitude', 'time', 'offset')

    def value(self, t: np.ndarray) -> np.ndarray:
        """Return the step at ``t``."""
        edge = self.time - EDGE_EPS * max(abs(self.time), 1.0)
        return self.offset + self.amplitude * (np.asarray(t) >= edge)


@dataclass(frozen=True)
class Square(Signal):
    """
    ``offset + amplitude`` for the first ``duty`` of each period, ``offset - amplitude`` after.

    ``phase`` shifts the wave by that fraction of a period (0..1).
    """

    amplitude: float = 1.0
    frequency: float = 1.0
    duty: float = 0.5
    phase: float = 0.0
    offset: float = 0.0
    FINITE = ('amplitude', 'phase', 'offset')
    POSITIVE = ('frequency',)

    def __post_init__(self) -> None:
        """Check the arguments."""
        super().__post_init__()
        if not 0.0 < self.duty < 1.0:
            raise ValueError(f'duty must be in (0, 1), got {self.duty!r}')

    def value(self, t: np.ndarray) -> np.ndarray:
        """Return the square wave at ``t``."""
        cycles = np.asarray(t) * self.frequency + self.phase + EDGE_EPS
        frac = cycles - np.floor(cycles)
        return self.offset + self.amplitude * np.where(frac < self.duty, 1.0, -1.0)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """Return the splitmix64 hash of unsigned 64-bit integers (a counter-based generator)."""
    with np.errstate(over='ignore'):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


@dataclass(frozen=True)
class Noise(Signal):
    """
    Uniform white noise in ``offset +- amplitude``, one value per ``sample_time``.

    Counter-based (splitmix64 of the seed and the sample index), so it is a pure function of
    time like the other generators: a small dither for identification.
    """

    amplitude: float = 1.0
    sample_time: float = 1e-3
    offset: float = 0.0
    seed: int = 0
    FINITE = ('amplitude', 'offset')
    POSITIVE = ('sample_time',)

    def __post_init__(self) -> None:
        """Check the arguments."""
        super().__post_init__()
        _seed(self.seed)

    def value(self, t: np.ndarray) -> np.ndarray:
        """Return the noise at ``t``."""
        k = np.floor(np.asarray(t) / self.sample_time + EDGE_EPS).astype(np.int64)
        with np.errstate(over='ignore'):
            stream = np.uint64(self.seed) * np.uint64(0x2545F4914F6CDD1D)
            key = _splitmix64(stream + k.astype(np.uint64))
        unit = (_splitmix64(key) >> np.uint64(11)).astype(np.float64) / float(2 ** 53)
        return self.offset + self.amplitude * (2.0 * unit - 1.0)
