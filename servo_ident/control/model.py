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
The identified ARX model as a value object (docs/estimators.md section 1).

``A(z^-1) y = z^-d B(z^-1) u`` with ``A = 1 + a1 z^-1 + .. + a_na z^-na`` and
``B = b1 z^-1 + .. + b_nb z^-nb``, ``theta = [a1..a_na, b1..b_nb]``, sample time ``T0``.

Polynomials in ``z^-1`` are stored as coefficient arrays in ascending powers of ``z^-1``
(``a = [1, a1, .., a_na]``). Read in descending powers of ``z`` the same array is
``z^na A(z^-1)``, so ``numpy.roots(a)`` returns the poles; the same holds for every
polynomial product built from these arrays, which is why the control modules never convert.
"""

import cmath
from itertools import accumulate
import math

import numpy as np

from servo_ident.control.polynomials import poly_roots
from servo_ident.estimation.base import check_float
from servo_ident.estimation.regressor import ArxStructure

_DIFF = np.array([1.0, -1.0])


class ArxModel:
    """
    Immutable ARX model ``A(z^-1) y = z^-d B(z^-1) u`` built from ``theta``.

    Parameters
    ----------
    theta : array_like
        ``[a1..a_na, b1..b_nb]`` (length ``na + nb``); must be finite.
    na, nb : int
        Orders of ``A`` and ``B`` (>= 1).
    d : int
        Extra input delay in samples (>= 0) on top of the one in ``b1 z^-1``.
    T0 : float
        Sample time in seconds (> 0).

    Attributes
    ----------
    a : numpy.ndarray
        ``[1, a1, .., a_na]``.
    b : numpy.ndarray
        ``[0, b1, .., b_nb]`` (``B(z^-1)``, the leading zero is the one-sample delay).
    bd : numpy.ndarray
        ``z^-d B(z^-1)``: ``[0]*(d + 1) + [b1, .., b_nb]``.

    Examples
    --------
    >>> m = ArxModel([-1.5, 0.5, 0.1, 0.05], na=2, nb=2, T0=0.01)
    >>> m.dc_gain, m.is_integrating()
    (inf, True)

    """

    __slots__ = ('structure', 'T0', 'theta', 'a', 'b', 'bd', '_poles', '_zeros', '_a_delta')

    def __init__(self, theta, na: int, nb: int, d: int = 0, T0: float = 1e-3) -> None:
        self._build(ArxStructure(na=na, nb=nb, d=d), check_float('T0', T0, low=0.0), theta)

    @classmethod
    def from_structure(cls, structure: ArxStructure, T0: float, theta) -> 'ArxModel':
        """
        Return the model of ``theta`` for an already validated structure and sample time.

        The per-cycle constructor: ``theta`` is still checked (length, finite), ``structure``
        and ``T0`` are taken as they are.
        """
        model = cls.__new__(cls)
        model._build(structure, T0, theta)
        return model

    def _build(self, structure: ArxStructure, T0: float, theta) -> None:
        na, nb, d = structure.na, structure.nb, structure.d
        th = np.array(theta, dtype=float).ravel()
        if th.size != na + nb:
            raise ValueError(f'theta must have na + nb = {na + nb} elements, got {th.size}')
        if not all(map(math.isfinite, th.tolist())):
            raise ValueError(f'theta must be finite, got {th.tolist()}')
        th.setflags(write=False)
        a = np.empty(na + 1)
        a[0] = 1.0
        a[1:] = th[:na]
        b = np.zeros(nb + 1)
        b[1:] = th[na:]
        bd = np.zeros(nb + d + 1)
        bd[d + 1:] = th[na:]
        for arr in (a, b, bd):
            arr.setflags(write=False)
        set_ = object.__setattr__
        set_(self, 'structure', structure)
        set_(self, 'T0', T0)
        set_(self, 'theta', th)
        set_(self, 'a', a)
        set_(self, 'b', b)
        set_(self, 'bd', bd)
        set_(self, '_poles', None)
        set_(self, '_zeros', None)
        set_(self, '_a_delta', None)

    def __setattr__(self, name, value):
        raise AttributeError(f'ArxModel is immutable (cannot set {name!r})')

    def __repr__(self) -> str:
        s = self.structure
        return (f'ArxModel(theta={self.theta.tolist()!r}, na={s.na}, nb={s.nb}, d={s.d}, '
                f'T0={self.T0!r})')

    @property
    def na(self) -> int:
        """Return the order of ``A``."""
        return self.structure.na

    @property
    def nb(self) -> int:
        """Return the number of ``b`` coefficients."""
        return self.structure.nb

    @property
    def d(self) -> int:
        """Return the extra input delay in samples."""
        return self.structure.d

    @property
    def poles(self) -> np.ndarray:
        """Return the roots of ``z^na A(z^-1)`` (computed once)."""
        if self._poles is None:
            object.__setattr__(self, '_poles', poly_roots(self.a))
        return self._poles

    @property
    def a_delta(self) -> np.ndarray:
        """Return ``A(z^-1) (1 - z^-1)`` (read-only, computed once): every design's loop has it."""
        if self._a_delta is None:
            ad = np.convolve(self.a, _DIFF)
            ad.setflags(write=False)
            object.__setattr__(self, '_a_delta', ad)
        return self._a_delta

    @property
    def zeros(self) -> np.ndarray:
        """Return the finite non-zero-delay zeros: roots of ``b1 z^(nb-1) + .. + b_nb``."""
        if self._zeros is None:
            object.__setattr__(self, '_zeros', poly_roots(self.b[1:]))
        return self._zeros

    @property
    def a_at_one(self) -> float:
        """Return ``A(1) = 1 + a1 + .. + a_na`` (zero for an integrating model)."""
        return float(self.a.sum())

    @property
    def b_at_one(self) -> float:
        """Return ``B(1) = b1 + .. + b_nb``; its sign is the sign of the process gain."""
        return float(self.b.sum())

    @property
    def dc_gain(self) -> float:
        """Return ``B(1)/A(1)``; ``+-inf`` when ``A(1) == 0`` exactly (integrator)."""
        a1 = self.a_at_one
        b1 = self.b_at_one
        if a1 == 0.0:
            return math.copysign(math.inf, b1) if b1 != 0.0 else math.nan
        return b1 / a1

    def integrator_split(self):
        """
        Divide ``A`` by ``(1 - z^-1)``: return ``(A~, A(1))``.

        ``A = (1 - z^-1) A~ + A(1) z^-na``; the quotient ``A~`` (degree ``na - 1``) is the
        cumulative sum of ``a`` without its last element. The model is integrating when the
        remainder ``A(1)`` vanishes (docs/tuning.md, SIMC: ``A = (1 - z^-1) A~``).
        """
        return np.cumsum(self.a)[:-1], self.a_at_one

    @property
    def integrating_measure(self) -> float:
        """
        Return ``|A(1)| / |A~(1)|``, about ``|1 - p|`` for the real pole ``p`` nearest 1.

        For ``A = (1 - p z^-1) A'`` it is ``|1 - p| |A'(1)| / |A~(1)|`` with ``A~ -> A'`` as
        ``p -> 1``, so it reads as ``T0 / tau`` of the slowest real pole: zero for an exact
        integrator, dimensionless and independent of how the rest of ``A`` is scaled.
        """
        a = self.a.tolist()
        if len(a) <= 8:                  # per-cycle path: numpy sums these sequentially too
            rem = sum(a)
            den = abs(sum(accumulate(a[:-1])))
        else:
            tilde, rem = self.integrator_split()
            den = abs(float(tilde.sum()))
        if den == 0.0:
            return 0.0 if rem == 0.0 else math.inf
        return abs(rem) / den

    def is_integrating(self, tol: float = 1e-2) -> bool:
        """Return True when :attr:`integrating_measure` <= ``tol`` (``A(1) ~ 0``)."""
        return self.integrating_measure <= tol

    def common_factor_distance(self, include_integrator: bool = False) -> float:
        """
        Return the smallest distance in the z-plane between a pole and a zero.

        With ``include_integrator`` the point ``z = 1`` counts as a pole (the integrator
        ``1 - z^-1`` of an integrating controller: ``A (1 - z^-1)`` and ``B`` share a root
        there exactly when ``B(1) = 0``). ``inf`` when there are no finite zeros.
        """
        poles = self.poles.tolist()
        if include_integrator:
            poles.append(1.0)
        zeros = self.zeros.tolist()
        return min((abs(p - z) for p in poles for z in zeros), default=math.inf)

    def pole_frequencies(self):
        """
        Return ``(omega, zeta)`` arrays of the poles with positive imaginary part.

        The continuous equivalent ``s = ln(p) / T0`` of each such pole gives the natural
        frequency ``omega = |s|`` [rad/s] and damping ``zeta = -Re(s) / |s|``.
        """
        pairs = self.pole_pairs()
        if not pairs:
            return np.empty(0), np.empty(0)
        omega, zeta = zip(*pairs)
        return np.array(omega), np.array(zeta)

    def pole_pairs(self):
        """
        Return :meth:`pole_frequencies` as a list of ``(omega, zeta)`` float pairs.

        The per-cycle form (plain floats, no small arrays), in the order of :attr:`poles`.
        """
        T0 = self.T0
        out = []
        for p in self.poles.tolist():
            if p.imag > 0.0:
                s = cmath.log(p) / T0
                omega = abs(s)
                out.append((omega, -s.real / omega))
        return out

    def frequency_response(self, omega) -> np.ndarray:
        """Return ``G(e^{j omega T0}) = z^-d B / A`` at the angular frequencies ``omega``."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        zinv = np.exp(-1j * w * self.T0)
        num = np.polyval(self.bd[::-1], zinv)
        den = np.polyval(self.a[::-1], zinv)
        return num / den

    def with_theta(self, theta) -> 'ArxModel':
        """Return a model of the same structure and sample time with new parameters."""
        return ArxModel.from_structure(self.structure, self.T0, theta)
