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
The closed loop of an identified model and a design, predicted cheaply (docs/tuning.md, cost).

With the plant ``A y = z^-d B u`` and the controller ``(1 - z^-1) R~ u = Q (r - y)`` the
characteristic polynomial is ``P = A (1 - z^-1) R~ + z^-d B Q``; its coefficient array in
ascending powers of ``z^-1`` read in descending powers of ``z`` has the closed-loop poles as
roots. Degree 5 to 8 for the models here: the companion-matrix eigenvalues
(:func:`~servo_ident.control.polynomials.poly_roots`) cost some 15-30 us and the
Schur-Cohn-Jury recursion of :func:`jury_stable` a few us, against 1-20 ms for building the
loop in python-control (the oracle in the tests).
"""

import math
from typing import Sequence

import numpy as np

from servo_ident.control.design import Design
from servo_ident.control.model import ArxModel
from servo_ident.control.polynomials import poly_add, poly_roots


def characteristic_polynomial(model: ArxModel, q: Sequence[float],
                              r: Sequence[float] = (1.0,)) -> np.ndarray:
    """
    Return ``A (1 - z^-1) R~ + z^-d B Q`` (ascending powers of ``z^-1``).

    A controller without integral action has ``Q(1) = 0``, i.e. ``Q = (1 - z^-1) Q'``; the
    common factor is cancelled and ``A R~ + z^-d B Q'`` returned. The cancelled root
    ``z = 1`` is the constant offset of a velocity-form P or PD controller's output, a mode
    that never grows; counting it would put every such controller on the unit circle.
    """
    q = np.asarray(q, dtype=float)
    r = np.asarray(r, dtype=float)
    qs = q.ravel().tolist()              # a few coefficients: Python sums (numpy: rounding only)
    if q.size > 1 and abs(sum(qs)) <= 1e-12 * sum(map(abs, qs)):
        ar = np.convolve(model.a, r)
        bq = np.convolve(model.bd, np.cumsum(q)[:-1])
    else:
        ar = (model.a_delta if r.size == 1 and r[0] == 1.0
              else np.convolve(model.a_delta, r))
        bq = np.convolve(model.bd, q)
    return poly_add(ar, bq)


def design_polynomial(model: ArxModel, design: Design) -> np.ndarray:
    """Return the characteristic polynomial of ``design`` on ``model``."""
    return characteristic_polynomial(model, design.q, design.r)


def closed_loop_poles(model: ArxModel, design: Design) -> np.ndarray:
    """Return the closed-loop poles (z-plane) of ``design`` with ``model``."""
    return poly_roots(design_polynomial(model, design))


def spectral_radius(model: ArxModel, design: Design) -> float:
    """Return the largest closed-loop pole modulus (``inf`` if the polynomial degenerates)."""
    p = design_polynomial(model, design)
    if p[0] == 0.0 or not all(map(math.isfinite, p.tolist())):
        return math.inf
    roots = poly_roots(p)
    return max(map(abs, roots.tolist())) if roots.size else 0.0


def jury_stable(poly: Sequence[float], radius: float = 1.0) -> bool:
    """
    Return True when every root of ``poly`` lies strictly inside ``|z| < radius``.

    ``poly`` holds coefficients in descending powers of ``z`` (which is the ascending
    ``z^-1`` array of a characteristic polynomial). Schur-Cohn-Jury recursion on
    ``p(radius w)``: with ``k = a_n / a_0``, all roots are inside the unit circle if and only
    if ``|k| < 1`` and the polynomial ``(a_i - k a_(n-i))``, ``i < n``, has all roots inside.
    """
    a = [float(c) for c in poly]
    while a and a[-1] == 0.0:            # roots at the origin are inside any radius > 0
        a.pop()
    if not a or a[0] == 0.0 or not all(math.isfinite(c) for c in a):
        return False
    if radius != 1.0:
        a = [c / radius ** i for i, c in enumerate(a)]
    while len(a) > 1:
        n = len(a) - 1
        k = a[n] / a[0]
        if not abs(k) < 1.0:
            return False
        a = [a[i] - k * a[n - i] for i in range(n)]
    return True
