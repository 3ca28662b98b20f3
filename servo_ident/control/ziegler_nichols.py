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
Ziegler-Nichols from the identified model (docs/tuning.md, rules).

The ultimate gain ``K_u`` and period ``T_u`` are those of the identified loop under a
proportional controller: the smallest gain at which a closed-loop pole reaches ``|z| = 1``
(the gain margin) and the period ``2 pi / omega_u`` of the phase crossover.

They are computed without a frequency grid. On the unit circle
``N(e^{-jt}) D(e^{jt}) = sum_m c_m e^{-jmt}`` with ``c`` the cross-correlation of the
coefficients of ``N = z^-d B`` and ``D = A``, so ``Im G = 0`` where
``sum_{m>0} (c_m - c_{-m}) sin(m t) = sin(t) sum_m (c_m - c_{-m}) U_{m-1}(cos t) = 0``
(``U`` the Chebyshev polynomials of the second kind): a real polynomial in ``x = cos t`` of
degree ``na + nb + d - 1``, solved with ``numpy.roots``. Each real root in ``[-1, 1]`` with
``Re G < 0`` (and ``t = pi``, and ``t = 0`` for a non-integrating model) is a crossing of the
negative real axis at the gain ``-1 / Re G``. Tens of microseconds per call.

Rules: classic ``K_P = 0.6 K_u``, ``T_I = T_u/2``, ``T_D = T_u/8``; discrete (Takahashi)
``K_P = 0.6 K_u (1 - T0/T_u)``, ``ki T0 = 1.2 K_u T0/T_u``, ``kd/T0 = 3 K_u T_u/(40 T0)``.
"""

import cmath
from functools import lru_cache
import math
from typing import NamedTuple

import numpy as np

from servo_ident.control.closed_loop import jury_stable
from servo_ident.control.design import Design, DesignRejected
from servo_ident.control.model import ArxModel
from servo_ident.control.pid_forms import parallel_from_ideal
from servo_ident.control.polynomials import poly_add, poly_roots

RULE_CLASSIC = 'ziegler_nichols'
RULE_DISCRETE = 'ziegler_nichols_discrete'


class UltimatePoint(NamedTuple):
    """Ultimate gain and period of the proportional loop."""

    K_u: float
    """Gain margin: smallest proportional gain with a closed-loop pole on ``|z| = 1``."""
    T_u: float
    """Period of the oscillation at ``K_u`` [s], ``2 pi / omega_u``."""
    omega_u: float
    """Phase-crossover frequency [rad/s]."""


@lru_cache(maxsize=16)
def _chebyshev_u(n: int) -> np.ndarray:
    """Return the (n, n) matrix whose row k holds U_k in ascending powers of x."""
    u = np.zeros((max(n, 2), max(n, 2) + 1))
    u[0, 0] = 1.0
    u[1, 1] = 2.0
    for k in range(2, n):
        u[k, 1:] = 2.0 * u[k - 1, :-1]
        u[k] -= u[k - 2]
    out = u[:n, :n].copy()
    out.setflags(write=False)
    return out


def phase_crossings(model: ArxModel) -> np.ndarray:
    """Return the angles ``t = omega T0`` in ``[0, pi]`` where ``G(e^{jt})`` is real."""
    num, den = model.bd, model.a
    zero = den.size - 1
    m_max = max(num.size - 1, zero)
    c = np.zeros(2 * m_max + 1)                  # c_m at index m + m_max
    c[m_max - zero:m_max - zero + num.size + zero] = np.convolve(num, den[::-1])
    s = c[m_max + 1:] - c[m_max - 1::-1]          # c_m - c_-m, m = 1..m_max
    poly = s @ _chebyshev_u(m_max)              # ascending powers of x = cos t
    t = [math.pi]
    if model.a_at_one != 0.0:
        t.append(0.0)
    nz = np.flatnonzero(poly)
    if nz.size and nz[-1] > 0:
        roots = poly_roots(poly[nz[-1]::-1])
        for x in roots.tolist():
            if abs(x.imag) <= 1e-9 * max(1.0, abs(x.real)) and abs(x.real) < 1.0:
                t.append(math.acos(x.real))
    return np.array(sorted(t))


def _response(num, den, t: float) -> complex:
    """Return ``N(e^{-jt}) / D(e^{-jt})`` by Horner's rule (complex inf where D = 0)."""
    z = cmath.exp(-1j * t)
    n = 0j
    for c in reversed(num):
        n = n * z + c
    d = 0j
    for c in reversed(den):
        d = d * z + c
    return n / d if d != 0 else complex(math.inf, 0.0)


def ultimate_point(model: ArxModel, rule: str = RULE_CLASSIC) -> UltimatePoint:
    """
    Return ``(K_u, T_u, omega_u)`` of the identified loop with a proportional controller.

    The crossing gains split ``K > 0`` into intervals of constant stability; ``K_u`` is the
    upper end of the first stable one (checked at its midpoint with :func:`jury_stable`), so
    an integrator identified a hair outside ``z = 1`` (stable from a gain of ~1e-12 on) still
    gets its ultimate gain. Raises :class:`DesignRejected` (for ``rule``) when the negative
    real axis is never crossed (infinite gain margin), when no gain stabilises the
    proportional loop (unstable or sign-flipped model), or when stability is lost at the
    real crossing ``z = 1`` (no oscillation, no period).
    """
    num, den = model.bd.tolist(), model.a.tolist()
    crossings = []
    for t in phase_crossings(model).tolist():
        g = _response(num, den, t).real
        if g < 0.0:
            crossings.append((-1.0 / g, t))
    if not crossings:
        raise DesignRejected(rule, 'no crossing of the negative real axis: infinite gain '
                                   'margin, no ultimate gain')
    crossings.sort()
    low = 0.0
    for K, t_u in crossings:
        if jury_stable(poly_add(model.a, 0.5 * (low + K) * model.bd)):
            if t_u == 0.0:
                raise DesignRejected(rule, f'stability is lost at K = {K:.4g} through z = 1: '
                                           'no oscillation, no ultimate period')
            omega_u = t_u / model.T0
            return UltimatePoint(K, 2.0 * math.pi / omega_u, omega_u)
        low = K
    raise DesignRejected(rule, 'no proportional gain below the last crossing stabilises the '
                               'loop (unstable or sign-flipped model): no ultimate gain')


def ziegler_nichols(model: ArxModel) -> Design:
    """Return the classic Ziegler-Nichols PID: ``K_P = 0.6 K_u``, ``T_I = T_u/2``, ``T_u/8``."""
    K_u, T_u, _ = ultimate_point(model, RULE_CLASSIC)
    kp, ki, kd = parallel_from_ideal(0.6 * K_u, T_u / 2.0, T_u / 8.0)
    return Design.from_gains(kp, ki, kd, model.T0, rule=RULE_CLASSIC,
                             targets={'K_u': K_u, 'T_u': T_u})


def ziegler_nichols_discrete(model: ArxModel) -> Design:
    """
    Return Takahashi's discrete Ziegler-Nichols PID.

    ``kp = 0.6 K_u (1 - T0/T_u)``, ``ki = 1.2 K_u / T_u``, ``kd = 3 K_u T_u / 40``.
    """
    K_u, T_u, _ = ultimate_point(model, RULE_DISCRETE)
    T0 = model.T0
    kp = 0.6 * K_u * (1.0 - T0 / T_u)
    ki = 1.2 * K_u * T0 / T_u / T0
    kd = 3.0 * K_u * T_u / (40.0 * T0) * T0
    return Design.from_gains(kp, ki, kd, T0, rule=RULE_DISCRETE,
                             targets={'K_u': K_u, 'T_u': T_u})
