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
Small-polynomial helpers for the per-cycle path.

Arrays hold coefficients in ascending powers of ``z^-1``, which read in descending powers
of ``z`` give the roots directly (see :mod:`servo_ident.control.model`). :func:`poly_roots`
is ``numpy.roots`` without its generality: the companion matrix of a degree-3 to 8
polynomial is built from a cached shift matrix and handed straight to LAPACK's ``dgeev``
(the routine behind ``numpy.linalg.eigvals``, without its wrapper checks), about a quarter of
the cost of ``numpy.roots``.
"""

import cmath
from functools import lru_cache

import numpy as np
from scipy.linalg.lapack import dgeev


def poly_add(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Return ``p + q`` for coefficient arrays of possibly different length (ascending)."""
    if p.size < q.size:
        p, q = q, p
    out = p.copy()
    out[:q.size] += q
    return out


@lru_cache(maxsize=32)
def _shift(n: int) -> np.ndarray:
    s = np.asfortranarray(np.eye(n, k=-1))
    s.setflags(write=False)
    return s


def poly_roots(p) -> np.ndarray:
    """
    Return the roots of ``p[0] z^n + .. + p[n]`` (complex array), like ``numpy.roots``.

    Leading zeros lower the degree; trailing zeros are roots at the origin, returned
    exactly. A constant (or empty) polynomial has no roots.
    """
    p = np.asarray(p, dtype=float)
    if p.size and p[0] != 0.0 and p[-1] != 0.0:       # the common case: nothing to trim
        core, origin = p, 0
    else:
        nz = np.flatnonzero(p)
        if nz.size == 0:
            return np.empty(0, dtype=complex)
        first, last = nz[0], nz[-1]
        origin = p.size - 1 - last
        core = p[first:last + 1]
    n = core.size - 1
    if n == 0:
        return np.zeros(origin, dtype=complex)
    if n <= 2:
        roots = np.array(_small_roots(core.tolist()), dtype=complex)
        return np.concatenate([roots, np.zeros(origin, dtype=complex)]) if origin else roots
    c = _shift(n).copy(order='F')
    c[0] = core[1:] / -core[0]
    wr, wi, _, _, info = dgeev(c, compute_vl=0, compute_vr=0)
    if info == 0:
        roots = wr + 1j * wi
    else:                                           # let numpy raise its LinAlgError
        roots = np.linalg.eigvals(c).astype(complex, copy=False)
    if origin:
        roots = np.concatenate([roots, np.zeros(origin, dtype=complex)])
    return roots


def _small_roots(p):
    """Return the roots of a degree-1 or degree-2 polynomial ``p`` (list, p[0] != 0)."""
    if len(p) == 2:
        return [-p[1] / p[0]]
    a, b, c = p
    disc = cmath.sqrt(b * b - 4.0 * a * c)
    if b.real * disc.real + b.imag * disc.imag < 0.0:     # pick the sign that adds
        disc = -disc
    q = -0.5 * (b + disc)
    if q == 0:
        return [0j, 0j]
    return [q / a, c / q]
