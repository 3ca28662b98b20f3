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
The supervisor's per-cycle numerics as compiled scalar loops (tuning.md, cost).

The reference path (:mod:`~servo_ident.control.model`,
:mod:`~servo_ident.control.pole_placement`, :mod:`~servo_ident.control.closed_loop`,
:func:`~servo_ident.control.supervision.step_fraction`) spends its time in the call overhead
of numpy on arrays of three to ten elements and in LAPACK's general eigen-solver. The same
equations here, in plain float loops compiled by numba, for models with ``na <= 3``,
``nb <= 3``:

- :func:`analyse`: ``A``, ``A (1 - z^-1)``, ``z^-d B``, ``B(1)``, ``sum |b_i|``, the roots of
  ``A`` (closed form up to degree 2; a safeguarded Newton root and deflation for the cubic,
  each root polished by one Newton step) and of ``B``, the pole-zero distances with and
  without ``z = 1``, ``|A(1)/A~(1)|`` and the lightly damped pair of ``A``
  (:class:`~servo_ident.control.model.ArxModel`, same arithmetic);
- :func:`max_root_modulus`: the largest root modulus of a polynomial without its roots:
  bisection on the radius ``rho`` of the Schur-Cohn-Jury test of ``p(rho w)`` (every root of
  ``p`` inside ``|z| < rho`` if and only if every reflection coefficient has modulus < 1;
  the same recursion as :func:`~servo_ident.control.closed_loop.jury_stable`); degrees 1 and
  2 by the closed form of :func:`~servo_ident.control.polynomials.poly_roots`;
- :func:`radius`: the characteristic polynomial ``A (1 - z^-1) R~ + z^-d B Q`` (velocity P
  and PD cancelled as in :func:`~servo_ident.control.closed_loop.characteristic_polynomial`)
  and its :func:`max_root_modulus`;
- :func:`pole_place`: the exact (minimal-degree) pole-placement design: the desired
  polynomial, the column-scaled Sylvester system solved by LU with partial pivoting (as
  LAPACK's ``dgesv``), the candidate's radius, the rate-limit fraction and the rate-limited
  controller with its radius.

The condition test of the Sylvester matrix uses ``kappa_F = ||M||_F ||M^-1||_F``, which
bounds the 2-norm condition number of the reference (an SVD) by
``kappa_2 <= kappa_F <= n kappa_2``: ``kappa_F <= cond_max`` accepts exactly where the
reference accepts; otherwise :func:`pole_place` returns :data:`DESIGN_FALLBACK` and the caller
asks the reference implementation (also for every refusal, whose reason it words).

The kernels allocate nothing: every intermediate lives in the caller's scratch ``w`` (layout:
the ``W_*`` offsets), results go to ``out`` (the ``O_*`` offsets).
"""

import cmath
import math

import numpy as np

from servo_ident.compiled import compiled, inline

#: Largest ``na``, ``nb`` and ``d`` the kernels handle.
MAX_NA, MAX_NB, MAX_D = 3, 3, 4
#: Largest controller polynomial length the kernels take.
MAX_COEFFS = 12

# Scratch layout (float64 offsets into ``w``).
W_A, W_AD, W_BD = 0, 8, 16            # a, a (1 - z^-1), z^-d b
W_B1, W_SCALE, W_DIST, W_DIST1, W_MEASURE, W_NPAIR, W_OMEGA, W_ZETA = range(32, 40)
W_NPOLE, W_NZERO, W_HINT = 40, 41, 42
W_POLE, W_ZERO = 48, 56               # roots as (re, im) pairs
W_M = 64                              # Sylvester matrix, row-major, n <= 10
W_RHS, W_CS, W_X, W_ROW = 168, 184, 200, 216
W_P, W_Q, W_J = 240, 272, 304         # polynomial scratch, controller scratch, Jury scratch
W_CUR = 352                           # the running controller, packed
W_SIZE = 384
#: Size of :func:`pole_place`'s ``out``.
OUT_SIZE = 128

# Slots of pole_place's configuration ``cfg``.
(C_NA, C_NB, C_D, C_T0, C_OMEGA, C_RES_ZETA, C_D1, C_D2, C_CF_TOL, C_COND_MAX, C_PID,
 C_MAX_REL, C_MAX_FRACTION) = range(13)
C_SIZE = 13

# Slots of ``out``: the candidate and the rate-limited controller are packed like ``cur``,
# ``[nq, nr, q.., r~..]``, at O_CAND and O_LIMITED.
O_RADIUS, O_ALPHA, O_LIMITED_RADIUS, O_DROPPED, O_NPLACE, O_KAPPA, O_KEPT = range(7)
O_RESONANCE = 8                       # the placed resonance pair (re, im, re, im)
O_CAND, O_LIMITED = 16, 48

#: :func:`pole_place` results.
DESIGN_OK, DESIGN_FALLBACK = 0, 1
#: :func:`cycle` results: theta not finite; the model only; the model and the design.
CYCLE_UNUSABLE, CYCLE_MODEL, CYCLE_DESIGNED = 0, 1, 2
#: Where :func:`cycle` finds the running controller.
RUNNING_GIVEN, RUNNING_CANDIDATE, RUNNING_LIMITED = 0, 1, 2


@inline
def _small_roots_max(p0, p1, p2, deg):
    """Return the largest root modulus of a degree-1 or 2 polynomial (poly_roots' formula)."""
    if deg == 1:
        return abs(-p1 / p0)
    disc = cmath.sqrt(complex(p1 * p1 - 4.0 * p0 * p2, 0.0))
    if p1 * disc.real < 0.0:
        disc = -disc
    q = -0.5 * (p1 + disc)
    if q == 0:
        return 0.0
    return max(abs(q / p0), abs(p2 / q))


@inline
def _quadratic(p0, p1, p2, w, at):
    """Write the two roots of ``p0 z^2 + p1 z + p2`` (poly_roots' formula) to ``w[at:at+4]``."""
    disc = cmath.sqrt(complex(p1 * p1 - 4.0 * p0 * p2, 0.0))
    if p1 * disc.real < 0.0:
        disc = -disc
    q = -0.5 * (p1 + disc)
    if q == 0:
        r1 = 0j
        r2 = 0j
    else:
        r1 = q / p0
        r2 = p2 / q
    w[at] = r1.real
    w[at + 1] = r1.imag
    w[at + 2] = r2.real
    w[at + 3] = r2.imag


@inline
def _cubic_value(a1, a2, a3, z):
    """Return ``(p(z), p'(z))`` of the monic cubic ``z^3 + a1 z^2 + a2 z + a3``."""
    return ((z + a1) * z + a2) * z + a3, (3.0 * z + 2.0 * a1) * z + a2


@inline
def _polish(a1, a2, a3, z):
    """Return ``z`` after one Newton step on the cubic, if the step lowers ``|p(z)|``."""
    f, df = _cubic_value(a1, a2, a3, z)
    if df == 0:
        return z
    zn = z - f / df
    fn, _ = _cubic_value(a1, a2, a3, zn)
    return zn if abs(fn) < abs(f) else z


@inline
def _monic_cubic_roots(a1, a2, a3, w, at):
    """Write the roots of ``z^3 + a1 z^2 + a2 z + a3`` (``a3 != 0``) to ``w[at:at+6]``."""
    bound = 1.0 + max(abs(a1), max(abs(a2), abs(a3)))   # Cauchy: every root in [-b, b]
    lo, hi = -bound, bound                              # p(lo) < 0 < p(hi)
    x = 1.0                                             # sampled plants: a pole near 1
    for _ in range(200):                                # safeguarded Newton
        f, df = _cubic_value(a1, a2, a3, x)
        if f == 0.0:
            break
        if f < 0.0:
            lo = x
        else:
            hi = x
        xn = x - f / df if df != 0.0 else 0.5 * (lo + hi)
        if not (lo < xn < hi):
            xn = 0.5 * (lo + hi)
        if abs(xn - x) <= 2e-16 * abs(xn) or hi - lo <= 4e-16 * max(abs(lo), abs(hi)):
            x = xn
            break
        x = xn
    q1 = a1 + x                                         # z^3 + .. = (z - x)(z^2 + q1 z + q2)
    q2 = a2 + x * q1
    _quadratic(1.0, q1, q2, w, at + 2)
    w[at] = x
    w[at + 1] = 0.0
    for k in range(1, 3):
        z = _polish(a1, a2, a3, complex(w[at + 2 * k], w[at + 2 * k + 1]))
        w[at + 2 * k] = z.real
        w[at + 2 * k + 1] = z.imag


@inline
def _roots(p, lo, n, w, at):
    """
    Write the roots of ``p[lo] z^(n-1) + .. + p[lo+n-1]`` (degree <= 3) to ``w[at:]``.

    Leading zeros lower the degree, trailing zeros are roots at the origin (as poly_roots).
    Return the number of roots.
    """
    first = lo
    while first < lo + n and p[first] == 0.0:
        first += 1
    if first == lo + n:
        return 0
    last = lo + n - 1
    while p[last] == 0.0:
        last -= 1
    deg = last - first
    origin = lo + n - 1 - last
    if deg == 1:
        w[at] = -p[first + 1] / p[first]
        w[at + 1] = 0.0
    elif deg == 2:
        _quadratic(p[first], p[first + 1], p[first + 2], w, at)
    elif deg == 3:
        c = p[first]
        _monic_cubic_roots(p[first + 1] / c, p[first + 2] / c, p[first + 3] / c, w, at)
    for k in range(origin):
        w[at + 2 * (deg + k)] = 0.0
        w[at + 2 * (deg + k) + 1] = 0.0
    return deg + origin


@inline
def _distance(w, npole, nzero, with_one):
    """Return the smallest pole-zero distance (``inf`` without zeros)."""
    best = math.inf
    for j in range(nzero):
        z = complex(w[W_ZERO + 2 * j], w[W_ZERO + 2 * j + 1])
        for i in range(npole):
            best = min(best, abs(complex(w[W_POLE + 2 * i], w[W_POLE + 2 * i + 1]) - z))
        if with_one:
            best = min(best, abs(1.0 - z))
    return best


@compiled
def _analyse(theta, na, nb, d, T0, w):
    """Fill the model part of ``w`` from ``theta``; return False if it is not finite."""
    for i in range(na + nb):
        if not math.isfinite(theta[i]):
            return False
    w[W_A] = 1.0
    for i in range(na):
        w[W_A + 1 + i] = theta[i]
    w[W_AD] = 1.0
    for i in range(1, na + 1):
        w[W_AD + i] = w[W_A + i] - w[W_A + i - 1]
    w[W_AD + na + 1] = -w[W_A + na]
    for i in range(nb + d + 1):
        w[W_BD + i] = 0.0
    b1 = 0.0
    scale = 0.0
    for i in range(nb):
        w[W_BD + d + 1 + i] = theta[na + i]
        b1 += theta[na + i]
        scale += abs(theta[na + i])
    w[W_B1] = b1
    w[W_SCALE] = scale
    rem = 0.0                            # ArxModel.integrating_measure
    den = 0.0
    acc = 0.0
    for i in range(na + 1):
        rem += w[W_A + i]
        if i < na:
            acc += w[W_A + i]
            den += acc
    den = abs(den)
    if den == 0.0:
        w[W_MEASURE] = 0.0 if rem == 0.0 else math.inf
    else:
        w[W_MEASURE] = abs(rem) / den
    npole = _roots(w, W_A, na + 1, w, W_POLE)
    nzero = _roots(w, W_BD + d + 1, nb, w, W_ZERO)
    w[W_NPOLE] = npole
    w[W_NZERO] = nzero
    w[W_DIST] = _distance(w, npole, nzero, False)
    w[W_DIST1] = _distance(w, npole, nzero, True)
    npair = 0
    for i in range(npole):               # ArxModel.pole_pairs (at most one for na <= 3)
        if w[W_POLE + 2 * i + 1] > 0.0:
            s = cmath.log(complex(w[W_POLE + 2 * i], w[W_POLE + 2 * i + 1])) / T0
            omega = abs(s)
            w[W_OMEGA] = omega
            w[W_ZETA] = -s.real / omega
            npair += 1
    w[W_NPAIR] = npair
    return True


@inline
def _jury_stable(p, lo, n, rho, w):
    """Return True when every root of ``p[lo:lo+n+1]`` (degree n) has modulus < rho."""
    inv = 1.0 / rho
    scale = 1.0
    for i in range(n + 1):
        w[W_J + i] = p[lo + i] * scale
        scale *= inv
    m = n
    while m > 0:
        k = w[W_J + m] / w[W_J]
        if not abs(k) < 1.0:
            return False
        for i in range(m // 2 + 1):      # a_i - k a_(m-i), i < m, in place (pairs)
            j = m - i
            ai = w[W_J + i]
            aj = w[W_J + j]
            w[W_J + i] = ai - k * aj
            if i < j < m:
                w[W_J + j] = aj - k * ai
        m -= 1
    return True


@compiled
def _max_root_modulus(p, lo, n, w, hint):
    """
    Return the largest root modulus of ``p[lo:lo+n]`` (``p[lo] != 0``; inf if not finite).

    ``hint > 0``, a guess of the result (the previous cycle's, the placed poles'), first
    brackets it within ``1e-10`` or ``1e-6`` relative when it is that close: a few tests
    instead of some forty bisection steps to the final ``1e-12``.
    """
    for i in range(n):
        if not math.isfinite(p[lo + i]):
            return math.inf
    if p[lo] == 0.0:
        return math.inf
    last = lo + n - 1
    while last > lo and p[last] == 0.0:
        last -= 1
    deg = last - lo
    if deg == 0:
        return 0.0
    if deg <= 2:
        return _small_roots_max(p[lo], p[lo + 1], p[lo + 2] if deg == 2 else 0.0, deg)
    c = abs(p[lo])
    low = (abs(p[last]) / c) ** (1.0 / deg)      # geometric mean of the moduli
    low = max(low, abs(p[lo + 1]) / c / deg)     # mean of the roots
    high = 0.0                                   # Fujiwara's bound
    for i in range(1, deg + 1):
        v = abs(p[lo + i]) / c
        if i == deg:
            v *= 0.5
        high = max(high, v ** (1.0 / i))
    high *= 2.0
    low = min(low, high)
    if not _jury_stable(p, lo, deg, high, w):    # rounding at the bound: widen it
        high *= 2.0
    for tol in (1e-10, 1e-6):                    # bracket the hint, tight then loose
        if not low < hint < high or high - low <= 2.5 * tol * hint:
            break
        above = hint * (1.0 + tol)
        if above < high:
            if _jury_stable(p, lo, deg, above, w):
                high = above
            else:
                low = above
                continue
        below = hint * (1.0 - tol)
        if below > low:
            if _jury_stable(p, lo, deg, below, w):
                high = below
            else:
                low = below
    for _ in range(200):
        if high - low <= 1e-12 * high:
            break
        mid = math.sqrt(low * high) if high > 4.0 * low else 0.5 * (low + high)
        if mid <= low or mid >= high:
            break
        if _jury_stable(p, lo, deg, mid, w):
            high = mid
        else:
            low = mid
    return 0.5 * (low + high)


@compiled
def _radius(w, na, nb, d, coef, q_at, nq, r_at, nr, hint):
    """Return the closed-loop radius of ``Q = coef[q_at:][:nq]``, ``R~ = coef[r_at:][:nr]``."""
    qsum = 0.0
    qabs = 0.0
    for i in range(nq):
        qsum += coef[q_at + i]
        qabs += abs(coef[q_at + i])
    nbd = nb + d + 1
    cancel = nq > 1 and abs(qsum) <= 1e-12 * qabs
    if cancel:                           # A R~ + z^-d B Q', Q = (1 - z^-1) Q'
        na_ = na + 1
        nqq = nq - 1
        acc = 0.0
        for i in range(nqq):
            acc += coef[q_at + i]
            w[W_Q + i] = acc
    else:                                # A (1 - z^-1) R~ + z^-d B Q
        na_ = na + 2
        nqq = nq
        for i in range(nq):
            w[W_Q + i] = coef[q_at + i]
    na_off = W_A if cancel else W_AD
    nar = na_ + nr - 1
    nbq = nbd + nqq - 1
    n = max(nar, nbq)
    for i in range(n):
        w[W_P + i] = 0.0
    for i in range(na_):
        for j in range(nr):
            w[W_P + i + j] += w[na_off + i] * coef[r_at + j]
    for i in range(nbd):
        for j in range(nqq):
            w[W_P + i + j] += w[W_BD + i] * w[W_Q + j]
    return _max_root_modulus(w, W_P, n, w, hint)


@inline
def _delta_norms(coef, at, n, m, w, out_at):
    """
    Write delta_list(coef[at:at+n], m) to ``w[out_at:]`` (pid_forms.delta_list).

    ``g_i = (-1)^i sum_j binom(j, i) q_j``, summed over ``j`` in order.
    """
    for i in range(m):
        s = 0.0
        sign = 1.0 if i % 2 == 0 else -1.0
        c = 0.0
        for j in range(m):
            qj = coef[at + j] if j < n else 0.0
            if j < i:
                c = 0.0
            elif j == i:
                c = 1.0
            else:
                c = c * j / (j - i)
            s += (sign * c) * qj
        w[out_at + i] = s


@inline
def _lu_substitute(w, ncol, n):
    """Solve ``L U x = b`` in place in ``w[W_X:W_X + n]`` (b there on entry; L, U in W_M)."""
    for i in range(n):
        s = w[W_X + i]
        for j in range(i):
            s -= w[W_M + i * ncol + j] * w[W_X + j]
        w[W_X + i] = s
    for i in range(n - 1, -1, -1):
        s = w[W_X + i]
        for j in range(i + 1, n):
            s -= w[W_M + i * ncol + j] * w[W_X + j]
        w[W_X + i] = s / w[W_M + i * ncol + i]


@inline
def _fraction(old, old_at, new, new_at, n, max_rel):
    """Return min(1, max_rel base / change) for one coefficient vector (step_fraction)."""
    base = 0.0
    change = 0.0
    for i in range(n):
        base += old[old_at + i] * old[old_at + i]
        diff = old[old_at + i] - new[new_at + i]
        change += diff * diff
    base = math.sqrt(base)
    change = math.sqrt(change)
    if base > 0.0 and change > max_rel * base:
        return max_rel * base / change
    return 1.0


def _pole_place(w, cfg, cur, out):
    """
    Design, guard and rate-limit the exact pole-placement controller (module docstring).

    ``cur`` is the running controller ``[nq, nr, q.., r~..]``. Return :data:`DESIGN_OK`
    with ``out`` filled, or :data:`DESIGN_FALLBACK`.
    """
    na = int(cfg[C_NA])
    nb = int(cfg[C_NB])
    d = int(cfg[C_D])
    T0 = cfg[C_T0]
    if not w[W_DIST1] >= cfg[C_CF_TOL]:
        return DESIGN_FALLBACK
    n = na + nb + d
    nr = nb + d - 1
    nq = na
    # the desired polynomial: the dominant pair, then the fast pair of A (if it fits)
    dp = W_ROW
    w[dp] = 1.0
    w[dp + 1] = cfg[C_D1]
    w[dp + 2] = cfg[C_D2]
    dsize = 3
    dropped = 0
    hint = math.sqrt(cfg[C_D2])          # the placed poles' largest modulus
    out[O_KEPT] = 0.0
    res_zeta = cfg[C_RES_ZETA]
    omega = cfg[C_OMEGA]
    if not math.isnan(res_zeta) and w[W_NPAIR] > 0 and w[W_OMEGA] > omega:
        if dsize - 1 + 2 <= n:
            wp = w[W_OMEGA]
            zn = max(w[W_ZETA], res_zeta)
            rad = math.exp(-zn * wp * T0)
            if zn * zn <= 1.0:
                c = math.cos(wp * T0 * math.sqrt(1.0 - zn * zn))
            else:
                c = math.cosh(wp * T0 * math.sqrt(zn * zn - 1.0))
            e1 = -2.0 * rad * c
            e2 = rad * rad
            hint = max(hint, rad)
            d0, d1, d2 = w[dp], w[dp + 1], w[dp + 2]
            w[dp + 1] = d1 + d0 * e1
            w[dp + 2] = d2 + d1 * e1 + d0 * e2
            w[dp + 3] = d2 * e1 + d1 * e2
            w[dp + 4] = d2 * e2
            dsize = 5
            out[O_KEPT] = 1.0
            root = cmath.sqrt(complex(zn * zn - 1.0, 0.0))
            p1 = cmath.exp(T0 * wp * (-zn + root))
            p2 = cmath.exp(T0 * wp * (-zn - root))
            out[O_RESONANCE] = p1.real
            out[O_RESONANCE + 1] = p1.imag
            out[O_RESONANCE + 2] = p2.real
            out[O_RESONANCE + 3] = p2.imag
        else:
            dropped = 1
    out[O_NPLACE] = n
    out[O_DROPPED] = dropped
    # rhs = rows 1..n of D - A (1 - z^-1)
    for i in range(n):
        k = i + 1
        dv = w[dp + k] if k < dsize else 0.0
        av = w[W_AD + k] if k < na + 2 else 0.0
        w[W_RHS + i] = dv - av
    # M: columns z^-j A (1 - z^-1), j = 1..nr, then z^-i z^-d B, i = 0..nq; rows z^-1..z^-n
    ncol = nr + nq + 1
    for i in range(n * ncol):
        w[W_M + i] = 0.0
    for col in range(ncol):
        if col < nr:
            off, size, shift = W_AD, na + 2, col + 1
        else:
            off, size, shift = W_BD, nb + d + 1, col - nr
        for k in range(size):
            row = shift + k - 1
            if 0 <= row < n:
                w[W_M + row * ncol + col] = w[off + k]
    for col in range(ncol):              # column scaling
        s = 0.0
        for row in range(n):
            v = w[W_M + row * ncol + col]
            s += v * v
        s = math.sqrt(s)
        if not s > 0.0:
            return DESIGN_FALLBACK
        w[W_CS + col] = s
        for row in range(n):
            w[W_M + row * ncol + col] /= s
    # LU with partial pivoting (dgetrf's choice: the first largest pivot); permutation in
    # W_ROW + 8.. as floats
    piv = W_ROW + 8
    for i in range(n):
        w[piv + i] = i
    for k in range(n):
        best = k
        big = abs(w[W_M + k * ncol + k])
        for i in range(k + 1, n):
            v = abs(w[W_M + i * ncol + k])
            if v > big:
                big = v
                best = i
        if big == 0.0:
            return DESIGN_FALLBACK
        if best != k:
            for j in range(n):
                t = w[W_M + k * ncol + j]
                w[W_M + k * ncol + j] = w[W_M + best * ncol + j]
                w[W_M + best * ncol + j] = t
            t = w[W_RHS + k]
            w[W_RHS + k] = w[W_RHS + best]
            w[W_RHS + best] = t
            t = w[piv + k]
            w[piv + k] = w[piv + best]
            w[piv + best] = t
        inv = w[W_M + k * ncol + k]
        for i in range(k + 1, n):
            f = w[W_M + i * ncol + k] / inv
            w[W_M + i * ncol + k] = f
            for j in range(k + 1, n):
                w[W_M + i * ncol + j] -= f * w[W_M + k * ncol + j]
    # ||M^-1||_F: solve M X = P^T e_c for every unit vector (forward, back substitution)
    inv_f2 = 0.0
    for c in range(n):
        for i in range(n):
            w[W_X + i] = 1.0 if w[piv + i] == c else 0.0
        _lu_substitute(w, ncol, n)
        for i in range(n - 1, -1, -1):
            inv_f2 += w[W_X + i] * w[W_X + i]
    kappa = math.sqrt(n * inv_f2)        # ||M||_F = sqrt(n): unit columns
    out[O_KAPPA] = kappa
    if not kappa <= cfg[C_COND_MAX]:
        return DESIGN_FALLBACK
    for i in range(n):                   # the solution
        w[W_X + i] = w[W_RHS + i]
    _lu_substitute(w, ncol, n)
    for i in range(n):
        w[W_X + i] /= w[W_CS + i]
        if not math.isfinite(w[W_X + i]):
            return DESIGN_FALLBACK
    pid = cfg[C_PID] != 0.0
    nrr = max(2 if pid else 0, nr + 1)
    nqq = max(3 if pid else 0, nq + 1)
    qa = O_CAND + 2
    ra = qa + nqq
    out[O_CAND] = nqq
    out[O_CAND + 1] = nrr
    for i in range(nqq):
        out[qa + i] = w[W_X + nr + i] if i < nq + 1 else 0.0
    out[ra] = 1.0
    for i in range(1, nrr):
        out[ra + i] = w[W_X + i - 1] if i - 1 < nr else 0.0
    out[O_RADIUS] = _radius(w, na, nb, d, out, qa, nqq, ra, nrr, hint)
    # rate limit (supervision.step_fraction, blend)
    cq = int(cur[0])
    cr = int(cur[1])
    mq = max(cq, nqq)
    mr = max(cr, nrr)
    max_rel = cfg[C_MAX_REL]
    alpha = cfg[C_MAX_FRACTION]        # the gain filter's step (1: none)
    if not math.isinf(max_rel):
        _delta_norms(cur, 2, cq, mq, w, W_RHS)
        _delta_norms(out, qa, nqq, mq, w, W_RHS + mq)
        alpha = min(alpha, _fraction(w, W_RHS, w, W_RHS + mq, mq, max_rel))
        for i in range(mr):
            w[W_CS + i] = cur[2 + cq + i] if i < cr else 0.0
            w[W_CS + mr + i] = out[ra + i] if i < nrr else 0.0
        alpha = min(alpha, _fraction(w, W_CS, w, W_CS + mr, mr, max_rel))
    out[O_ALPHA] = alpha
    out[O_LIMITED_RADIUS] = math.nan
    if alpha < 1.0:
        lq = O_LIMITED + 2
        lr = lq + mq
        out[O_LIMITED] = mq
        out[O_LIMITED + 1] = mr
        for i in range(mq):
            q0 = cur[2 + i] if i < cq else 0.0
            q1 = out[qa + i] if i < nqq else 0.0
            out[lq + i] = q0 + alpha * (q1 - q0)
        for i in range(mr):
            r0 = cur[2 + cq + i] if i < cr else 0.0
            r1 = out[ra + i] if i < nrr else 0.0
            out[lr + i] = r0 + alpha * (r1 - r0)
        out[lr] = 1.0
        out[O_LIMITED_RADIUS] = _radius(w, na, nb, d, out, lq, mq, lr, mr, w[W_HINT])
        w[W_HINT] = out[O_LIMITED_RADIUS]   # the next cycle's limited step is close
    return DESIGN_OK


def _cycle(theta, na, nb, d, T0, w, cfg, cur, out, design, running):
    """
    Return :data:`CYCLE_UNUSABLE`, :data:`CYCLE_MODEL` or :data:`CYCLE_DESIGNED`.

    :func:`_analyse`, then, if ``design`` and the model is finite, :func:`_pole_place` (one
    call for the supervisor's common cycle) for the running controller ``running``:
    :data:`RUNNING_GIVEN` (packed in ``cur``), :data:`RUNNING_CANDIDATE` or
    :data:`RUNNING_LIMITED` (the previous call's candidate or rate-limited controller, still
    in ``out``).
    """
    if not _analyse(theta, na, nb, d, T0, w):
        return CYCLE_UNUSABLE
    if not design:
        return CYCLE_MODEL
    src = cur
    at = 0
    if running == RUNNING_CANDIDATE:
        src = out
        at = O_CAND
    elif running == RUNNING_LIMITED:
        src = out
        at = O_LIMITED
    size = 2 + int(src[at]) + int(src[at + 1])
    for i in range(size):
        w[W_CUR + i] = src[at + i]
    if pole_place(w, cfg, w[W_CUR:W_CUR + size], out) == DESIGN_OK:
        return CYCLE_DESIGNED
    return CYCLE_MODEL


def _analyse_entry(theta, na, nb, d, T0, w):
    """Return :func:`_analyse` as an integer (1: finite model)."""
    return 1 if _analyse(theta, na, nb, d, T0, w) else 0


def _radius_entry(w, na, nb, d, coef, hint):
    """Return :func:`_radius` of the packed controller ``[nq, nr, q.., r~..]``."""
    nq = int(coef[0])
    nr = int(coef[1])
    return _radius(w, na, nb, d, coef, 2, nq, 2 + nq, nr, hint)


def _schur_cohn_stable_entry(p, rho, w):
    """Return True when every root of ``p`` (descending powers, ``p[0] != 0``) is < rho."""
    for i in range(p.size):
        if not math.isfinite(p[i]):
            return False
    if p[0] == 0.0:
        return False
    return _jury_stable(p, 0, p.size - 1, rho, w)


def _max_root_modulus_entry(p, w, hint):
    """Return the largest root modulus of ``p`` (descending powers of z; hint 0: none)."""
    return _max_root_modulus(p, 0, p.size, w, hint)


#: Design + guard + rate limit of the exact pole-placement controller.
pole_place = compiled(_pole_place)
#: The model of ``theta`` in ``w`` and, if asked, the design: :data:`CYCLE_DESIGNED` etc.
cycle = compiled(_cycle)
#: Fill the scratch ``w`` with the model of ``theta`` (1) or find it not finite (0).
analyse = compiled(_analyse_entry)
#: Closed-loop radius of a packed controller with the model in ``w``.
radius = compiled(_radius_entry)
#: Schur-Cohn-Jury test of a polynomial against a radius (``w``: scratch).
schur_cohn_stable = compiled(_schur_cohn_stable_entry)
#: Largest root modulus of a polynomial (``w``: scratch of :data:`W_SIZE`).
max_root_modulus = compiled(_max_root_modulus_entry)


def scratch() -> np.ndarray:
    """Return a scratch array for the kernels."""
    return np.zeros(W_SIZE)
