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
The three ways of writing the same discrete PID (docs/tuning.md, PID forms).

- velocity (incremental) form ``du(k) = q0 e(k) + q1 e(k-1) + q2 e(k-2)``;
- ideal form ``u = K_P [e + (1/T_I) int e + T_D de/dt]``, discretised with the backward
  rectangle and the backward difference:
  ``q0 = K_P (1 + T0/T_I + T_D/T0)``, ``q1 = -K_P (1 + 2 T_D/T0)``, ``q2 = K_P T_D/T0``;
- parallel gains ``kp = K_P``, ``ki = K_P/T_I``, ``kd = K_P T_D``.

The parallel form is the well-conditioned one (a P or PD controller has ``ki = 0`` where
``T_I`` is infinite), so the other two are converted through it. The general link is the
expansion of ``Q(z^-1)`` in powers of the backward difference ``delta = 1 - z^-1``:
``Q = g0 + g1 delta + g2 delta^2 + ..`` with ``g0 = ki T0``, ``g1 = kp``, ``g2 = kd/T0`` —
for a polynomial of any degree (:func:`delta_from_q`, :func:`q_from_delta`).
"""

from functools import lru_cache
import math
from operator import mul
from typing import Tuple

import numpy as np

Triple = Tuple[float, float, float]


def q_from_parallel(kp: float, ki: float, kd: float, T0: float) -> Triple:
    """Return ``(q0, q1, q2)`` of the parallel gains: ``q0 = kp + ki T0 + kd/T0`` etc."""
    return (kp + ki * T0 + kd / T0, -kp - 2.0 * kd / T0, kd / T0)


def parallel_from_q(q0: float, q1: float, q2: float, T0: float) -> Triple:
    """Return ``(kp, ki, kd)``: ``kp = -(q1 + 2 q2)``, ``ki = (q0+q1+q2)/T0``, ``kd = q2 T0``."""
    return (-(q1 + 2.0 * q2), (q0 + q1 + q2) / T0, q2 * T0)


def parallel_from_ideal(K_P: float, T_I: float, T_D: float) -> Triple:
    """Return ``(kp, ki, kd) = (K_P, K_P/T_I, K_P T_D)``; ``T_I = inf`` means no integral."""
    if not T_I > 0.0:
        raise ValueError(f'T_I must be > 0 (inf for no integral action), got {T_I!r}')
    return (K_P, K_P / T_I, K_P * T_D)


def ideal_from_parallel(kp: float, ki: float, kd: float) -> Triple:
    """
    Return ``(K_P, T_I, T_D) = (kp, kp/ki, kd/kp)``.

    ``T_I`` is ``inf`` when ``ki == 0``. Raises ValueError when ``kp == 0`` (the ideal form
    has no finite time constants then) or when ``kp`` and ``ki`` differ in sign.
    """
    if kp == 0.0:
        raise ValueError('the ideal form needs K_P != 0 (got kp = 0)')
    if ki == 0.0:
        return (kp, math.inf, kd / kp)
    T_I = kp / ki
    if T_I < 0.0:
        raise ValueError(f'kp = {kp:g} and ki = {ki:g} differ in sign: T_I would be negative')
    return (kp, T_I, kd / kp)


def q_from_ideal(K_P: float, T_I: float, T_D: float, T0: float) -> Triple:
    """Return ``(q0, q1, q2)`` of the ideal form (docs/tuning.md's mapping)."""
    return q_from_parallel(*parallel_from_ideal(K_P, T_I, T_D), T0)


def ideal_from_q(q0: float, q1: float, q2: float, T0: float) -> Triple:
    """Return ``(K_P, T_I, T_D)``: ``K_P = -(q1 + 2 q2)``, ``T_I = K_P T0/(q0 + q1 + q2)``."""
    return ideal_from_parallel(*parallel_from_q(q0, q1, q2, T0))


@lru_cache(maxsize=16)
def _binomial(n: int) -> np.ndarray:
    """Return the read-only (n, n) matrix ``C[i, j] = binom(j, i)``."""
    c = np.zeros((n, n))
    for j in range(n):
        for i in range(j + 1):
            c[i, j] = math.comb(j, i)
    c.setflags(write=False)
    return c


@lru_cache(maxsize=16)
def _signed_binomial_rows(n: int) -> tuple:
    """Return the rows of ``(-1)^i binom(j, i)`` as tuples of floats."""
    return tuple(tuple((-1.0) ** i * math.comb(j, i) for j in range(n)) for i in range(n))


def delta_list(q, n: int = 0) -> list:
    """
    Return :func:`delta_from_q` of ``q`` zero-padded to length ``n`` as a plain list.

    The per-cycle form (a few coefficients: Python arithmetic beats numpy's call overhead).
    """
    n = max(n, len(q))
    qq = [float(v) for v in q] + [0.0] * (n - len(q))
    return [sum(map(mul, row, qq)) for row in _signed_binomial_rows(n)]


def delta_from_q(q) -> np.ndarray:
    """
    Return ``g`` with ``Q(z^-1) = sum_i g_i (1 - z^-1)^i`` (same length as ``q``).

    With ``z^-1 = 1 - delta``: ``g_i = (-1)^i sum_j binom(j, i) q_j``. For three
    coefficients ``g = [ki T0, kp, kd/T0]``.
    """
    return np.array(delta_list(np.asarray(q, dtype=float).ravel().tolist()))


def q_from_delta(g) -> np.ndarray:
    """Return ``q`` of ``sum_i g_i (1 - z^-1)^i``: the inverse of :func:`delta_from_q`."""
    g = np.asarray(g, dtype=float)
    n = g.size
    sign = (-1.0) ** np.arange(n)
    return sign * (_binomial(n) @ g)
