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
Compiled batch loop of the recursive estimators: the accelerator behind ``run_batch``.

The estimator classes (``rls.py``, ``wrls.py``, ``adf.py``, ``kalman.py``, ``ngrad.py`` on
``base.py``) are the reference. :func:`run_kernel` runs the same per-sample recursion over
a whole record as one numba-compiled loop (``numba.njit(cache=True)``: compiled once, then
loaded from the on-disk cache) for RLS (docs/estimators.md section 2), WRLS (section 3), AWRLS in
both orders and both factor formulas (section 4), the Kalman filter and the normalised
gradient (section 5), with the whole bookkeeping of
:class:`~servo_ident.estimation.base.Estimator`: rejection of non-finite samples (history
and index untouched) and of updates that would be non-finite (the pair still enters the
history), freeze, the trace bound, the ARX history with its delay line, the counters and
the forgetting state. :func:`run_compiled` takes the state with ``state_dict()`` and puts
the final state back with ``load_state()``, so afterwards the estimator is exactly where
the same ``update()`` calls would have left it.

Same bits as the reference
--------------------------
The recursion is ill-conditioned at the start (``P0 = 1e6 I``) and AWRLS re-weights every
sample, so a different rounding anywhere shows up as relative differences of 1e-10 in
theta. The loop therefore performs the reference's floating-point operations in the
reference's order:

- every element-wise step is the reference's expression, evaluated as numpy does it, one
  rounding per operation (``theta - (a g) c``, ``(P - (g g') c) / lam``, the factor of
  section 4 term by term; numba without ``fastmath`` fuses nothing);
- the reductions numpy does itself, the finiteness check ``sum([theta; P])`` and
  ``trace(P)``, follow numpy's pairwise summation (:func:`_pairwise_sum`);
- the products numpy hands to BLAS, ``[theta; P] z`` (``dgemv``) and ``z' g`` (``ddot``),
  follow the order of OpenBLAS's x86-64 kernels used on AVX2 / AVX-512 machines (Haswell
  family: four fused multiply-add lanes per row in blocks of four, two- and one-row
  kernels without fusing, fused scalar tails; :func:`_gemv_row`, :func:`_ddot`).

The BLAS order depends on the library and the CPU it detects, so it is not assumed:
:func:`dot_order` compares the emulated products with numpy's on random data for the
parameter count at hand, once per process, and uses them only when they agree bit for bit;
otherwise (another BLAS or CPU, or 16 and more parameters) the loop sums sequentially and
the results agree to rounding only. ``test_kernels`` checks both.
"""

from fractions import Fraction
import math
from typing import Callable, Dict, Optional

import numpy as np

from servo_ident.compiled import compiled, HAVE_NUMBA, inline, intrinsic, ir, numba, types
from servo_ident.estimation.adf import AWRLS, LAM_FLOOR
from servo_ident.estimation.base import Estimator
from servo_ident.estimation.kalman import KalmanRW
from servo_ident.estimation.ngrad import NormalisedGradient
from servo_ident.estimation.result import BatchResult
from servo_ident.estimation.rls import RLS
from servo_ident.estimation.wrls import WRLS

# Method codes.
_RLS, _WRLS, _AWRLS, _KALMAN, _NGRAD = range(5)
#: Estimator classes the compiled loop implements, with their codes (exact types: a
#: subclass may change the math, so it runs on the reference path).
METHOD_CODES = {RLS: _RLS, WRLS: _WRLS, AWRLS: _AWRLS, KalmanRW: _KALMAN,
                NormalisedGradient: _NGRAD}
#: Summation orders of the BLAS products (see the module docstring).
ORDER_SEQUENTIAL, ORDER_OPENBLAS = 0, 1
#: Largest parameter count for which the OpenBLAS order is emulated (ddot switches to a
#: blocked kernel at 16 elements).
OPENBLAS_MAX_PARAMS = 15

# Slots of the integer configuration ``flags``.
_F_METHOD, _F_FROZEN, _F_BOUNDED, _F_DELAYED, _F_BOOK, _F_NEED, _F_NA, _F_D, _F_ORDER = \
    range(9)
# Slots of the parameters ``prm``.
(_P_LAM, _P_LAM0, _P_RHO, _P_PHI_MIN, _P_XI_MIN, _P_R2, _P_GAMMA, _P_BIAS,
 _P_TRACE_MAX) = range(9)
# Slots of the integer state ``ist`` (history fill, delay line, counters).
_S_COUNT, _S_HEAD, _S_LEN, _S_K, _S_UPDATES, _S_REJECTED, _S_BOUND = range(7)
# Slots of the method state ``fst``: WRLS deficit 1 - lambda; AWRLS phi, Lam, nu.
_X_DEFICIT = 0
_X_PHI, _X_LAMBDA, _X_NU = range(3)
_LEAF = 128     # numpy's pairwise-summation block (PW_BLOCKSIZE)
_STACK = 64     # depth of the explicit recursion stack of _pairwise_sum


if numba is not None:
    @intrinsic
    def _fma(typingctx, a, b, c):
        """Return ``a * b + c`` with one rounding (LLVM's ``llvm.fma.f64``)."""
        sig = types.float64(types.float64, types.float64, types.float64)

        def codegen(context, builder, signature, args):
            dbl = ir.DoubleType()
            fn = builder.module.declare_intrinsic('llvm.fma', [dbl],
                                                  ir.FunctionType(dbl, [dbl, dbl, dbl]))
            return builder.call(fn, args)
        return sig, codegen
else:  # pragma: no cover - numba is a declared dependency
    def _fma(a, b, c):
        """Return ``a * b + c`` with one rounding (exact rational arithmetic)."""
        return float(Fraction(a) * Fraction(b) + Fraction(c))


# ---------------------------------------------------------------------------- reductions

@inline
def _pairwise_leaf(a, lo, n, stride):
    """Return ``sum(a[lo::stride][:n])``, ``n <= 128``, in numpy's pairwise order."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i * stride]
        return res
    r0 = a[lo]
    r1 = a[lo + stride]
    r2 = a[lo + 2 * stride]
    r3 = a[lo + 3 * stride]
    r4 = a[lo + 4 * stride]
    r5 = a[lo + 5 * stride]
    r6 = a[lo + 6 * stride]
    r7 = a[lo + 7 * stride]
    i = 8
    stop = n - n % 8
    while i < stop:
        p = lo + i * stride
        r0 += a[p]
        r1 += a[p + stride]
        r2 += a[p + 2 * stride]
        r3 += a[p + 3 * stride]
        r4 += a[p + 4 * stride]
        r5 += a[p + 5 * stride]
        r6 += a[p + 6 * stride]
        r7 += a[p + 7 * stride]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i * stride]
        i += 1
    return res


def _pairwise_split(a, lo, n, stride, stk, stv):
    """Return :func:`_pairwise_sum` for ``n > 128`` (the recursive split)."""
    # frame f: start stk[0, f], length stk[1, f], stage stk[2, f] (0: split pending,
    # 1: left half running, 2: right half running, left sum in stv[f])
    stk[0, 0] = lo
    stk[1, 0] = n
    stk[2, 0] = 0
    sp = 1
    total = 0.0
    while sp > 0:
        top = sp - 1
        m = stk[1, top]
        if m > _LEAF and stk[2, top] < 2:
            half = m // 2
            half -= half % 8
            start = stk[0, top]
            if stk[2, top] == 1:
                start += half * stride
                half = m - half
            stk[2, top] += 1
            stk[0, sp] = start
            stk[1, sp] = half
            stk[2, sp] = 0
            sp += 1
            continue
        value = _pairwise_leaf(a, stk[0, top], m, stride)
        sp -= 1
        while sp > 0:            # hand the value up the stack
            parent = sp - 1
            if stk[2, parent] == 1:
                stv[parent] = value
                break
            value = stv[parent] + value
            sp -= 1
        if sp == 0:
            total = value
    return total


# not inlined: the loop rarely needs it (from 11 parameters on)
_pairwise_split = compiled(_pairwise_split, cache=False)


@inline
def _pairwise_sum(a, lo, n, stride, stk, stv):
    """
    Return ``np.add.reduce`` of ``a[lo::stride][:n]`` bit for bit.

    numpy sums blocks of at most 128 elements with eight interleaved partial sums and
    splits longer ranges at ``n // 2`` rounded down to a multiple of 8, recursively; the
    recursion runs on the explicit stack ``stk`` (int64, 3 x 64) with the left sums in
    ``stv`` (float64, 64).
    """
    if n <= _LEAF:
        return _pairwise_leaf(a, lo, n, stride)
    return _pairwise_split(a, lo, n, stride, stk, stv)


# ---------------------------------------------------------------------------- BLAS products

@inline
def _gemv_row(S, r, rows, z, m, order):
    """
    Return row ``r`` of ``S z``, ``S`` the flat ``rows x m`` buffer ``[theta; P]``.

    ``ORDER_OPENBLAS`` reproduces ``np.dot(S, z)`` on OpenBLAS's Haswell-family
    ``dgemv_t``: the first ``m & -4`` columns go to a four-row kernel with four fused lanes
    (rows in groups of four), the two-row kernel (two unfused lanes) or the one-row kernel
    (four unfused lanes), by the row's place in ``rows``; the last ``m & 3`` columns are
    added by the fused scalar tail.
    """
    base = r * m
    if order == ORDER_SEQUENTIAL:
        s = 0.0
        for j in range(m):
            s += S[base + j] * z[j]
        return s
    m1 = m & -4
    m3 = m & 3
    acc = 0.0
    if m1 > 0:
        four = 4 * (rows >> 2)
        if r < four:
            a0 = 0.0
            a1 = 0.0
            a2 = 0.0
            a3 = 0.0
            for i in range(0, m1, 4):
                a0 = _fma(S[base + i], z[i], a0)
                a1 = _fma(S[base + i + 1], z[i + 1], a1)
                a2 = _fma(S[base + i + 2], z[i + 2], a2)
                a3 = _fma(S[base + i + 3], z[i + 3], a3)
            acc = (a0 + a2) + (a1 + a3)
        elif (rows & 2) != 0 and r < four + 2:
            a0 = 0.0
            a1 = 0.0
            for i in range(0, m1, 2):
                a0 = a0 + S[base + i] * z[i]
                a1 = a1 + S[base + i + 1] * z[i + 1]
            acc = a0 + a1
        else:
            a0 = 0.0
            a1 = 0.0
            a2 = 0.0
            a3 = 0.0
            for i in range(0, m1, 4):
                a0 = a0 + S[base + i] * z[i]
                a1 = a1 + S[base + i + 1] * z[i + 1]
                a2 = a2 + S[base + i + 2] * z[i + 2]
                a3 = a3 + S[base + i + 3] * z[i + 3]
            acc = (a0 + a2) + (a1 + a3)
        acc = 0.0 + acc
    if m3 == 1:
        acc = _fma(S[base + m1], z[m1], acc)
    elif m3 == 2:
        acc = acc + _fma(S[base + m1], z[m1], S[base + m1 + 1] * z[m1 + 1])
    elif m3 == 3:
        acc = acc + _fma(S[base + m1 + 2], z[m1 + 2],
                         _fma(S[base + m1], z[m1], S[base + m1 + 1] * z[m1 + 1]))
    return acc


@inline
def _ddot(x, xo, y, yo, m, order):
    """Return ``x[xo:xo + m] . y[yo:yo + m]`` (``ORDER_OPENBLAS``: ``ddot``, m < 16)."""
    s = 0.0
    if order == ORDER_SEQUENTIAL:
        for j in range(m):
            s += x[xo + j] * y[yo + j]
    else:
        for j in range(m):
            s = _fma(y[yo + j], x[xo + j], s)
    return s


@inline
def _products(S, z, h, n, order):
    """Set ``h = [theta; P] z``, i.e. ``[z' theta; g]`` with ``g = P z``."""
    rows = n + 1
    for r in range(rows):
        h[r] = _gemv_row(S, r, rows, z, n, order)


@inline
def _project(S, z, h, n, order):
    """Set ``h = [z' theta; P z]``; return ``xi = z' g`` with ``g = h[1:]``."""
    _products(S, z, h, n, order)
    return _ddot(z, 0, h, 1, n, order)


@compiled
def _reduce(a, lo, n, stride, stk, stv):
    """Return :func:`_pairwise_sum` of ``a[lo::stride][:n]`` (compiled, for tests)."""
    return _pairwise_sum(a, lo, n, stride, stk, stv)


def pairwise_sum(a: np.ndarray, stride: int = 1) -> float:
    """Return the loop's ``np.add.reduce(a[::stride])`` of a flat float64 array."""
    n = (a.size + stride - 1) // stride
    return _reduce(a, 0, n, stride, np.zeros((3, _STACK), dtype=np.int64), np.zeros(_STACK))


@compiled
def blas_products(S, z, h, n, order):
    """Return ``xi`` and set ``h`` as the loop does (for :func:`dot_order`'s comparison)."""
    return _project(S, z, h, n, order)


# ---------------------------------------------------------------------------- steps

@inline
def _push(z, ring, ist, na, d, need, u, y):
    """Append ``(u, y)`` to the ARX history (``ArxHistory.push``)."""
    n = z.size
    if d > 0:
        length = ist[_S_LEN]
        head = ist[_S_HEAD]
        if length == d:         # append, then the oldest pending input leaves the line
            u_out = ring[head]
            ring[head] = u
            head += 1
            if head == d:
                head = 0
            ist[_S_HEAD] = head
        else:
            slot = head + length
            if slot >= d:
                slot -= d
            ring[slot] = u
            ist[_S_LEN] = length + 1
            u_out = 0.0
    else:
        u_out = u
    for j in range(n - 1, 0, -1):
        z[j] = z[j - 1]
    z[0] = -y
    z[na] = u_out
    if ist[_S_COUNT] < need:
        ist[_S_COUNT] += 1


@inline
def _take_if_finite(S, W, size, stk, stv):
    """Copy ``W[:size]`` to ``S`` when its pairwise sum is finite; return whether it was."""
    if not math.isfinite(_pairwise_sum(W, 0, size, 1, stk, stv)):
        return False
    for m in range(size):
        S[m] = W[m]
    return True


@inline
def _commit(S, W, h, n, s, c, lam, q, add_q, stk, stv):
    """
    Form ``theta + s g`` and ``(P - c g g') / lam (+ Q)``, check and commit (``_commit``).

    ``h`` holds ``[z' theta; g]``. ``c == 0`` keeps P. As in the reference, with
    ``a = -s / c`` the candidate is ``[theta; P] - ([a; g] g') c``, and it is refused
    (False, state untouched) when the pairwise sum of its elements is not finite.
    """
    size = n + n * n
    if c != 0.0:
        a = -s / c
        if not math.isfinite(a):
            return False
        h[0] = a
        for r in range(n + 1):
            hr = h[r]
            base = r * n
            for j in range(n):
                W[base + j] = S[base + j] - (hr * h[1 + j]) * c
        if lam != 1.0:
            for m in range(n, size):
                W[m] = W[m] / lam
    else:
        for j in range(n):
            W[j] = h[1 + j] * s + S[j]
        for m in range(n, size):
            W[m] = S[m]
    if add_q:
        for i in range(n):
            W[n + i * n + i] += q[i]
    return _take_if_finite(S, W, size, stk, stv)


@inline
def _adf_factor(xi, opx, nu, eta, rho, book, phi_min):
    """Return ``phi`` of section 4 step 6 clamped to ``[phi_min, 1]`` (``AWRLS._factor``)."""
    if eta <= 1e300:
        r = (nu + 1.0) * eta / (opx + eta) - 1.0
    else:
        r = nu
    rw = r * (xi / opx)
    if book:
        inv_phi = 1.0 + (1.0 + rho) * math.log1p(xi) + rw
    else:
        inv_phi = 1.0 + (1.0 + rho) * (math.log1p(xi) + rw)
    phi = 1.0 / inv_phi
    if phi > 1.0:
        return 1.0
    if phi < phi_min:
        return phi_min
    return phi


@inline
def _awrls_gain(flags, prm, fst, xi, e):
    """
    Return AWRLS's ``(ok, s, c, Lam, nu, phi)`` for the step (``AWRLS._adapt``).

    ``theta += s g`` and ``C -= c g g'`` (``c == 0``: no directional update); ``Lam``,
    ``nu`` and ``phi`` are the new forgetting state, stored once the step is committed.
    """
    if not (math.isfinite(xi) and math.isfinite(e) and xi >= 0.0):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    opx = 1.0 + xi
    e2 = e * e
    delayed = flags[_F_DELAYED] != 0
    book = flags[_F_BOOK] != 0
    rho = prm[_P_RHO]
    phi_min = prm[_P_PHI_MIN]
    if delayed:
        phi_c = fst[_X_PHI]
    else:
        phi_c = _adf_factor(xi, opx, fst[_X_NU], e2 / fst[_X_LAMBDA], rho, book, phi_min)
    c = 0.0
    if xi > prm[_P_XI_MIN]:
        eps = phi_c - (1.0 - phi_c) / xi
        c = eps / (phi_c * opx)
    lam_acc = phi_c * (fst[_X_LAMBDA] + e2 / opx)
    if lam_acc < LAM_FLOOR:
        lam_acc = LAM_FLOOR
    nu = phi_c * (fst[_X_NU] + 1.0)
    if delayed:
        phi = _adf_factor(xi, opx, nu, e2 / lam_acc, rho, book, phi_min)
    else:
        phi = phi_c
    if not (math.isfinite(lam_acc) and math.isfinite(phi)):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    return True, e / opx, c, lam_acc, nu, phi


@inline
def _ngrad_step(prm, S, W, z, e, n, order, stk, stv):
    """Apply the normalised-gradient step (``NormalisedGradient._adapt``); return ok."""
    zz = _ddot(z, 0, z, 0, n, order)
    if not (math.isfinite(e) and math.isfinite(zz)):
        return False
    f = prm[_P_GAMMA] * e / (prm[_P_BIAS] + zz)
    for j in range(n):
        W[j] = z[j] * f + S[j]
    return _take_if_finite(S, W, n, stk, stv)


@inline
def _adapt(method, flags, prm, q, S, W, h, fst, z, y, n, order, stk, stv):
    """
    Run the method's update with ``(z, y)``; return ``(ok, lam, e)`` (``_adapt``).

    One call site each for the products, the commit and the checks (the compiled size,
    and so the compile time, grows with every inlined copy).
    """
    _products(S, z, h, n, order)
    e = y - h[0]
    if method == _NGRAD:
        return _ngrad_step(prm, S, W, z, e, n, order, stk, stv), 1.0, e
    xi = _ddot(z, 0, h, 1, n, order)
    lam_acc = 0.0
    nu = 0.0
    if method == _AWRLS:
        ok, s, c, lam_acc, nu, lam = _awrls_gain(flags, prm, fst, xi, e)
        div = 1.0
        add_q = False
    else:
        if method == _KALMAN:
            div = 1.0
            den = prm[_P_R2] + xi
        elif method == _WRLS:
            div = 1.0 - prm[_P_LAM0] * fst[_X_DEFICIT]
            den = div + xi
        else:
            div = prm[_P_LAM]
            den = div + xi
        lam = div
        add_q = method == _KALMAN
        ok = math.isfinite(xi) and math.isfinite(e) and den > 0.0
        s = 0.0
        c = 0.0
        if ok:
            s = e / den
            c = 1.0 / den
    if not (ok and _commit(S, W, h, n, s, c, div, q, add_q, stk, stv)):
        return False, lam, e
    if method == _AWRLS:
        fst[_X_LAMBDA] = lam_acc
        fst[_X_NU] = nu
        fst[_X_PHI] = lam
    elif method == _WRLS:
        fst[_X_DEFICIT] *= prm[_P_LAM0]
    return True, lam, e


@inline
def _current_lam(method, prm, fst):
    """Return the factor a frozen update reports (``_current_lam``)."""
    if method == _RLS:
        return prm[_P_LAM]
    if method == _WRLS:
        return 1.0 - fst[_X_DEFICIT]
    if method == _AWRLS:
        return fst[_X_PHI]
    return 1.0


@compiled
def run_kernel(u, y, i0, i1, flags, prm, q, S, z, ring, ist, fst, h, W, stk, stv,
               k_out, theta_out, lam_out, err_out, row):
    """
    Feed the samples ``[i0, i1)`` of ``u``, ``y``; append one output row per update.

    The loop of ``Estimator._advance`` and ``_step``. ``S`` is the flat state buffer
    ``[theta; P]``, ``z``, ``ring`` and ``ist`` the history and counters, ``fst`` the
    forgetting state, all updated in place; ``h``, ``W``, ``stk``, ``stv`` are scratch.
    Return the number of output rows written so far (``row`` on entry).
    """
    method = flags[_F_METHOD]
    frozen = flags[_F_FROZEN] != 0
    bounded = flags[_F_BOUNDED] != 0
    need = flags[_F_NEED]
    na = flags[_F_NA]
    d = flags[_F_D]
    order = flags[_F_ORDER]
    n = z.size
    trace_max = prm[_P_TRACE_MAX]
    for i in range(i0, i1):
        ui = u[i]
        yi = y[i]
        if not (math.isfinite(ui) and math.isfinite(yi)):
            ist[_S_REJECTED] += 1
            continue
        if ist[_S_COUNT] < need:
            _push(z, ring, ist, na, d, need, ui, yi)
            ist[_S_K] += 1
            continue
        if frozen:
            _products(S, z, h, n, order)
            e = yi - h[0]
            ok = math.isfinite(e)
            lam = _current_lam(method, prm, fst)
        else:
            ok, lam, e = _adapt(method, flags, prm, q, S, W, h, fst, z, yi, n, order,
                                stk, stv)
            if ok:
                ist[_S_UPDATES] += 1
                if bounded:
                    tr = _pairwise_sum(S, n, n, n + 1, stk, stv)
                    if tr > trace_max:
                        scale = trace_max / tr
                        for m in range(n, n + n * n):
                            S[m] *= scale
                        ist[_S_BOUND] += 1
        if not ok:
            ist[_S_REJECTED] += 1
        _push(z, ring, ist, na, d, need, ui, yi)
        k = ist[_S_K]
        ist[_S_K] = k + 1
        if ok:
            k_out[row] = k
            for j in range(n):
                theta_out[row, j] = S[j]
            lam_out[row] = lam
            err_out[row] = e
            row += 1
    return row


# ---------------------------------------------------------------------------- Python side

_ORDERS: Dict[int, int] = {}


def dot_order(n: int) -> int:
    """
    Return the summation order that reproduces numpy's products for ``n`` parameters.

    ``ORDER_OPENBLAS`` when the emulated ``[theta; P] z`` and ``z' g`` equal numpy's bit
    for bit on 64 random cases (magnitudes 1e-8 to 1e8, the estimator's buffer layout),
    else ``ORDER_SEQUENTIAL``. Decided once per process and ``n``.
    """
    if n not in _ORDERS:
        _ORDERS[n] = ORDER_SEQUENTIAL
        if HAVE_NUMBA and n <= OPENBLAS_MAX_PARAMS and _emulation_matches(n):
            _ORDERS[n] = ORDER_OPENBLAS
    return _ORDERS[n]


def _emulation_matches(n: int) -> bool:
    """Return True when the OpenBLAS-order products equal numpy's for ``n`` parameters."""
    rng = np.random.default_rng(20260 + n)
    buf = np.zeros(n + n * n)          # the estimator's layout: [theta; P] and h = [., g]
    rows = buf.reshape(n + 1, n)
    h_np = np.zeros(n + 1)
    h_k = np.zeros(n + 1)
    for _ in range(64):
        buf[:] = rng.standard_normal(buf.size) * 10.0 ** rng.integers(-8, 9, buf.size)
        z = rng.standard_normal(n) * 10.0 ** rng.integers(-8, 9, n)
        np.dot(rows, z, out=h_np)
        xi_np = float(np.dot(z, h_np[1:]))
        xi_k = blas_products(buf, z, h_k, n, ORDER_OPENBLAS)
        if xi_k != xi_np or not np.array_equal(h_k, h_np):
            return False
    return True


#: How the compiled loop takes each declared option of a method: the ``prm`` slot it is
#: packed into, or where else it goes (``flags``, the ``q`` vector, or the initial state
#: that ``state_dict`` carries). An option declared in a method's ``OPTIONS`` and missing
#: here makes :func:`unsupported_reason` refuse the estimator, so the run falls back to the
#: reference path instead of silently ignoring the option.
KERNEL_OPTIONS = {
    _RLS: {'lam': _P_LAM},
    _WRLS: {'lam0': _P_LAM0, 'lam_init': 'state'},
    _AWRLS: {'rho': _P_RHO, 'adf_order': 'flags', 'adf_formula': 'flags',
             'phi_min': _P_PHI_MIN, 'xi_min': _P_XI_MIN, 'Lam0': 'state', 'nu0': 'state'},
    _KALMAN: {'q': 'q', 'r2': _P_R2},
    _NGRAD: {'gamma': _P_GAMMA, 'bias': _P_BIAS},
}
#: Neutral values of the ``prm`` slots a method does not use.
_PRM_NEUTRAL = {_P_LAM: 1.0, _P_LAM0: 1.0, _P_RHO: 1.0, _P_PHI_MIN: 1.0, _P_XI_MIN: 0.0,
                _P_R2: 1.0, _P_GAMMA: 0.0, _P_BIAS: 1.0}


def unsupported_reason(est: Estimator) -> Optional[str]:
    """Return why the compiled loop cannot run ``est``, or None when it can."""
    if not HAVE_NUMBA:
        return 'numba is not installed'
    if type(est) not in METHOD_CODES:
        return (f'no compiled loop for {type(est).__name__} (method {est.method!r}); '
                f'compiled: {", ".join(sorted(c.method for c in METHOD_CODES))}')
    packed = KERNEL_OPTIONS[METHOD_CODES[type(est)]]
    missing = [opt.name for opt in type(est).OPTIONS if opt.name not in packed]
    if missing:
        return (f'the compiled loop does not take option(s) {", ".join(missing)} of '
                f'method {est.method!r}')
    return None


class _Run:
    """The estimator's state as the arrays of :func:`run_kernel`, and back."""

    def __init__(self, est: Estimator, order: Optional[int] = None):
        state = est.state_dict()
        self.state = state
        opts = state['options']
        s = est.structure
        n = est.n_params
        method = METHOD_CODES[type(est)]
        hist = state['history']
        pending = hist['pending']
        trace_max = opts['trace_max']
        self.method = method
        self.d = s.d
        self.flags = np.array([
            method, int(state['frozen']), int(trace_max is not None),
            int(method == _AWRLS and opts['adf_order'] == 'delayed'),
            int(method == _AWRLS and opts['adf_formula'] == 'book'),
            s.first_update, s.na, s.d, dot_order(n) if order is None else order],
            dtype=np.int64)
        prm = dict(_PRM_NEUTRAL)
        packing = KERNEL_OPTIONS[method]
        for name, slot in packing.items():
            if isinstance(slot, int):
                prm[slot] = opts[name]
        prm[_P_TRACE_MAX] = math.inf if trace_max is None else trace_max
        self.prm = np.array([prm[slot] for slot in range(len(prm))], dtype=float)
        self.q = np.zeros(n)
        if 'q' in packing:
            self.q[:] = opts['q']
        self.S = np.array(state['theta'] + sum(state['P'], []), dtype=float)
        self.z = np.array(hist['z'], dtype=float)
        self.ring = np.zeros(max(s.d, 1))
        self.ring[:len(pending)] = pending
        c = state['counters']
        self.ist = np.array([hist['count'], 0, len(pending), c['k'], c['n_updates'],
                             c['n_rejected'], c['n_bound']], dtype=np.int64)
        ms = state['method_state']
        if method == _WRLS:
            fst = [ms['deficit'], 0.0, 0.0]
        elif method == _AWRLS:
            fst = [ms['phi'], ms['Lam'], ms['nu']]
        else:
            fst = [0.0, 0.0, 0.0]
        self.fst = np.array(fst, dtype=float)
        self.h = np.zeros(n + 1)
        self.W = np.zeros(n + n * n)
        self.stk = np.zeros((3, _STACK), dtype=np.int64)
        self.stv = np.zeros(_STACK)

    def final_state(self) -> dict:
        """Return the estimator state after the run (a ``state_dict``)."""
        state = dict(self.state)
        ist = self.ist
        n = self.z.size
        head, length = int(ist[_S_HEAD]), int(ist[_S_LEN])
        state['theta'] = self.S[:n].tolist()
        state['P'] = self.S[n:].reshape(n, n).tolist()
        state['history'] = {
            'count': int(ist[_S_COUNT]), 'z': self.z.tolist(),
            'pending': [float(self.ring[(head + i) % self.d]) for i in range(length)]}
        state['counters'] = {'k': int(ist[_S_K]), 'n_updates': int(ist[_S_UPDATES]),
                             'n_rejected': int(ist[_S_REJECTED]),
                             'n_bound': int(ist[_S_BOUND])}
        fst = self.fst.tolist()
        if self.method == _WRLS:
            state['method_state'] = {'deficit': fst[_X_DEFICIT]}
        elif self.method == _AWRLS:
            state['method_state'] = {'phi': fst[_X_PHI], 'Lam': fst[_X_LAMBDA],
                                     'nu': fst[_X_NU]}
        return state


def run_compiled(est: Estimator, u: np.ndarray, y: np.ndarray,
                 progress: Optional[Callable[[int], None]] = None,
                 progress_every: int = 4096, order: Optional[int] = None) -> BatchResult:
    """
    Run ``est`` over ``u``, ``y`` with the compiled loop; the contract of ``run_batch``.

    ``u`` and ``y`` are 1-D float arrays of equal length (``run_batch`` checks them). The
    final state is loaded back into ``est``, also when ``progress`` raises. ``order``
    overrides :func:`dot_order` (for tests). Raises ValueError when the compiled loop does
    not support ``est`` (:func:`unsupported_reason`).
    """
    reason = unsupported_reason(est)
    if reason is not None:
        raise ValueError(f'compiled engine unavailable: {reason}')
    u = np.require(u, dtype=float, requirements=('C', 'W'))
    y = np.require(y, dtype=float, requirements=('C', 'W'))
    run = _Run(est, order)
    n_samples = u.size
    k_out = np.empty(n_samples, dtype=np.int64)
    theta_out = np.empty((n_samples, est.n_params))
    lam_out = np.empty(n_samples)
    err_out = np.empty(n_samples)
    step = n_samples if progress is None else progress_every
    row = 0
    i = 0
    try:
        while i < n_samples:
            stop = min(i + step, n_samples)
            row = run_kernel(u, y, i, stop, run.flags, run.prm, run.q, run.S, run.z,
                             run.ring, run.ist, run.fst, run.h, run.W, run.stk, run.stv,
                             k_out, theta_out, lam_out, err_out, row)
            i = stop
            if progress is not None:
                progress(i)
    finally:
        est.load_state(run.final_state())
    return BatchResult(k=k_out[:row], theta=theta_out[:row], lam=lam_out[:row],
                       error=err_out[:row])
