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
Compiled ``repr`` writer for estimates files (``servo-ident identify --out``, ``paper``).

:func:`write_rows` writes ``k,v1,..,vn`` lines with the bytes ``csv.writer`` and ``repr``
give, about ten times faster, in one numba-compiled pass (``cache=True``).

Reading back, exactly. To decide how many digits a value needs, the writer converts a
candidate decimal ``w 10^q`` back to binary with correct rounding (to nearest, ties to
even), as ``float()`` does. ``w 10^q = w 5^q 2^q``; the table :data:`POW5` holds, for ``q``
in [-342, 308], the 128 leading bits ``T`` of ``5^q`` rounded down (``T`` is exact for
0 <= q <= 55). The 192-bit product of ``w`` (shifted to 64 significant bits) and ``T``
decides the rounding unless its remainder lies within ``2^64`` of a carry; then, when
``5^-q`` divides ``w``, the integer quotient is rounded instead, otherwise the candidate is
left undecided. This is the idea of Lemire's fast number parsing (Lemire, "Number parsing
at a gigabyte per second", Software: Practice and Experience 51, 2021, after Clinger and
Eisel), with the full product instead of a truncated one.

Binary to decimal, as ``repr``. :func:`write_rows` writes ``k,v1,..,vn`` lines with the
bytes ``csv.writer`` and ``repr`` give, ten times faster. ``repr`` is the shortest decimal
that reads back as the double, the nearest among those; :func:`_shortest` forms ``x 10^k``
exactly (``5^k`` is exact in the table for ``k <= 55``), rounds it to 15, 16 and 17
digits, and takes the first that reads back: a float bound on the rounding interval
settles the clear cases, the exact reader above the others. What it cannot settle
(subnormals, ``|x|`` above 1e16 or below about 1e-39, a power of two with both 16-digit
neighbours reading back) is formatted by ``repr`` itself.
"""

import numpy as np

from servo_ident.compiled import compiled, HAVE_NUMBA, inline, intrinsic, ir, numba, types

Q_MIN, Q_MAX = -342, 308
"""Decimal exponents covered by the power-of-five table."""


def _power_table():
    """Return ``(hi, lo, shift, exact)`` of the 128-bit truncated powers of five."""
    count = Q_MAX - Q_MIN + 1
    hi = np.zeros(count, dtype=np.uint64)
    lo = np.zeros(count, dtype=np.uint64)
    shift = np.zeros(count, dtype=np.int64)
    exact = np.zeros(count, dtype=np.bool_)
    mask = (1 << 64) - 1
    for i, q in enumerate(range(Q_MIN, Q_MAX + 1)):
        if q >= 0:
            p5 = 5 ** q
            bits = p5.bit_length()
            if bits <= 128:
                t, s, ex = p5 << (128 - bits), bits - 128, True
            else:
                t, s, ex = p5 >> (bits - 128), bits - 128, False
        else:
            d = 5 ** -q
            k = 127 + d.bit_length()
            t = (1 << k) // d
            while t >= 1 << 128:
                k -= 1
                t = (1 << k) // d
            while t < 1 << 127:
                k += 1
                t = (1 << k) // d
            s, ex = -k, False
        hi[i], lo[i], shift[i], exact[i] = t >> 64, t & mask, s, ex
    return hi, lo, shift, exact


POW5 = _power_table()
"""``(hi, lo, shift, exact)``: ``5^q ~ (hi 2^64 + lo) 2^shift`` for ``q = Q_MIN + index``."""
SMALL_POW5 = np.array([5 ** k for k in range(28)], dtype=np.uint64)
"""``5^k`` for ``k = 0 .. 27`` (the powers below 2^64)."""

_U64 = np.uint64
_MAX = _U64(0xFFFFFFFFFFFFFFFF)
_ONE = _U64(1)
_ZERO = _U64(0)
_SIGN = _U64(1 << 63)
_MANT = _U64((1 << 52) - 1)
_TEN = _U64(10)
_BIT53 = _U64(1 << 53)
_TOP = _U64(1 << 63)


if numba is not None:
    @intrinsic
    def _mul64(typingctx, a, b):
        """Return the 128-bit product of two uint64 as ``(high, low)`` (one ``mul``)."""
        sig = types.UniTuple(types.uint64, 2)(types.uint64, types.uint64)

        def codegen(context, builder, signature, args):
            wide = ir.IntType(128)
            word = ir.IntType(64)
            prod = builder.mul(builder.zext(args[0], wide), builder.zext(args[1], wide))
            high = builder.trunc(builder.lshr(prod, ir.Constant(wide, 64)), word)
            return context.make_tuple(builder, signature.return_type,
                                      [high, builder.trunc(prod, word)])
        return sig, codegen

    @intrinsic
    def _ctlz(typingctx, x):
        """Return the number of leading zero bits of a uint64 (``llvm.ctlz``)."""
        sig = types.uint64(types.uint64)

        def codegen(context, builder, signature, args):
            return builder.ctlz(args[0], ir.Constant(ir.IntType(1), 0))
        return sig, codegen
else:  # pragma: no cover - numba is a declared dependency
    def _mul64(a, b):
        """Return the 128-bit product of two uint64 as ``(high, low)``."""
        prod = int(a) * int(b)
        return _U64(prod >> 64), _U64(prod & 0xFFFFFFFFFFFFFFFF)

    def _ctlz(x):
        """Return the number of leading zero bits of a uint64."""
        return _U64(64 - int(x).bit_length())


@inline
def _clz(w):
    """Return ``(w << n, n)`` with ``n`` the leading zero bits of a nonzero uint64."""
    n = _ctlz(w)
    return w << n, np.int64(n)


@inline
def _pack(m53, e2, neg):
    """Return ``(ok, bits)`` of ``m53 2^(e2 - 1075)``, ``m53`` in [2^52, 2^53]."""
    if m53 == _BIT53:
        m53 = m53 >> _ONE
        e2 += 1
    if e2 <= 0 or e2 >= 2047:
        return False, _ZERO
    bits = (_U64(e2) << _U64(52)) | (m53 & _MANT)
    if neg:
        bits |= _SIGN
    return True, bits


def _exact_quotient(w, q, neg, small5):
    """
    Return ``(ok, bits)`` of ``w 10^q`` when ``5^-q`` divides ``w`` (then it is exact).

    ``w 10^q = (w / 5^-q) 2^q``: the integer quotient is rounded to 53 bits (ties to even).
    Compiled on its own, not inlined: only exact doubles and ties get here.
    """
    if -27 <= q < 0 and w % small5[-q] == _ZERO:
        x, clz = _clz(w // small5[-q])
        m53 = x >> _U64(11)
        low = x & _U64(0x7FF)
        if low > _U64(0x400) or (low == _U64(0x400) and (m53 & _ONE)):
            m53 += _ONE
        return _pack(m53, 1086 + q - clz, neg)
    return False, _ZERO


_exact_quotient = compiled(_exact_quotient, cache=False)


@inline
def _to_double_bits(w, q, neg, tables):
    """
    Return ``(ok, bits)`` of the double nearest to ``w 10^q`` (``w`` uint64, nonzero).

    ``ok`` is False when the rounding cannot be settled or the result is not a normal
    double; the caller then leaves the cell to ``float()``.
    """
    hi_t, lo_t, shift_t, exact_t, small5 = tables
    if q < Q_MIN or q > Q_MAX:
        return False, _ZERO
    idx = q - Q_MIN
    x, clz = _clz(w)
    a1, a0 = _mul64(x, lo_t[idx])
    b1, b0 = _mul64(x, hi_t[idx])
    p0 = a0
    p1 = a1 + b0
    p2 = b1
    if p1 < a1:
        p2 += _ONE
    top = 1 if p2 >= _TOP else 0
    sh = 9 + top
    mask = (_ONE << _U64(sh)) - _ONE
    exact = exact_t[idx]
    if not exact and (p2 & mask) == mask and p1 == _MAX and p0 > _MAX - x:
        # The true product lies within 2^64 above P and may carry into the mantissa. That
        # happens for values that are exactly a double or a tie (5^-q divides w).
        return _exact_quotient(w, q, neg, small5)
    m54 = p2 >> _U64(sh)
    m53 = m54 >> _ONE
    if m54 & _ONE:
        tie = exact and (p2 & mask) == _ZERO and p1 == _ZERO and p0 == _ZERO
        if not tie or (m53 & _ONE):
            m53 += _ONE
    return _pack(m53, 137 + top + 1 + shift_t[idx] + q - clz + 1075, neg)


# ---------------------------------------------------------------------------- writing

_POW10_U64 = np.array([10 ** k for k in range(20)], dtype=np.uint64)
_POW10_F64 = np.array([float(f'1e{k}') for k in range(-331, 310)])   # 10^k at index k + 331
ROW_DONE, ROW_FULL, ROW_FALLBACK = 0, 1, 2
_MAX_VALUE_BYTES = 24           # '-1.2345678901234567e-308'


@inline
def _shift_right(p2, p1, p0, sh):
    """
    Return ``(f, zero, cmp)`` for ``P = p2:p1:p0`` and ``64 <= sh < 192``.

    ``f = P >> sh`` (it must fit 64 bits), ``zero`` tells whether the remainder
    ``R = P mod 2^sh`` is 0, and ``cmp`` is -1, 0 or 1 for ``R`` below, at or above
    ``2^(sh - 1)`` (one half).
    """
    if sh >= 128:
        s = _U64(sh - 128)
        q = p2 >> s
        rem_hi = p2 & ((_ONE << s) - _ONE)
        half = _ONE << (s - _ONE) if s > _ZERO else _ZERO
        if s == _ZERO:             # remainder is p1:p0, half is 2^127
            above = p1 >> _U64(63)
            rest = (p1 & (_MAX >> _ONE)) | p0
            zero = p1 == _ZERO and p0 == _ZERO
            cmp = 1 if above and rest else (0 if above else -1)
            return q, zero, cmp
        zero = rem_hi == _ZERO and p1 == _ZERO and p0 == _ZERO
        if rem_hi > half:
            cmp = 1
        elif rem_hi < half:
            cmp = -1
        else:
            cmp = 1 if (p1 != _ZERO or p0 != _ZERO) else 0
        return q, zero, cmp
    s = _U64(sh - 64)               # 0 <= s < 64: the quotient is p2:p1 >> s (fits)
    if s == _ZERO:
        q = p1
        above = p0 >> _U64(63)
        rest = p0 & (_MAX >> _ONE)
        cmp = 1 if above and rest else (0 if above else -1)
        return q, p0 == _ZERO, cmp
    q = (p2 << (_U64(64) - s)) | (p1 >> s)
    rem_hi = p1 & ((_ONE << s) - _ONE)
    half = _ONE << (s - _ONE)
    zero = rem_hi == _ZERO and p0 == _ZERO
    if rem_hi > half:
        cmp = 1
    elif rem_hi < half:
        cmp = -1
    else:
        cmp = 1 if p0 != _ZERO else 0
    return q, zero, cmp


@inline
def _round_digits(f, zero, cmp, div):
    """
    Return ``(f + R) / div`` rounded half to even, ``R`` the remainder of ``_shift_right``.

    ``div`` is 1, 10 or 100: the digits dropped from ``f`` join the fraction.
    """
    if div == _ONE:
        up = cmp > 0 or (cmp == 0 and (f & _ONE) == _ONE)
        return f + _ONE if up else f
    q = f // div
    r = f - q * div
    half = div >> _ONE
    if r > half or (r == half and not zero):
        return q + _ONE
    if r == half and zero:
        return q + _ONE if (q & _ONE) == _ONE else q
    return q


@inline
def _reads_back(c, scale, e_c, f, hw, exact_check, bits, tables):
    """
    Return ``(decided, yes)``: whether the candidate ``c 10^e_c`` reads back as ``x``.

    On the 17-digit scale ``x 10^k = f + R`` (``0 <= R < 1``), the candidate is
    ``c scale`` and the rounding interval of ``x`` is ``+-hw`` (from floats, good to about
    1e-15 relative). Clear cases are settled with a margin of a unit and a bit; the rest,
    and every case when ``exact_check``, by the exact reader.
    """
    if not exact_check:
        diff = np.float64(np.int64(c * scale) - np.int64(f))
        dist = diff if diff >= 0.0 else -diff
        if dist + 1.0 < hw * 0.999999:
            return True, True
        if dist - 1.0 > hw * 1.000001:
            return True, False
    ok, b = _to_double_bits(c, e_c, False, tables)
    return ok, ok and b == bits


@inline
def _shortest(bits, x, tables, pow10, p10f):
    """
    Return ``(ok, digits, exp)`` with ``digits 10^exp`` Python's ``repr`` of ``x > 0``.

    ``x`` is normal, ``bits`` its IEEE bits. ``repr`` is the shortest decimal that reads back
    as ``x``, the nearest one among those. Candidates, from one exact product ``x 10^k``:
    ``x`` rounded to 15 digits (when any decimal of at most 15 digits reads back as ``x``,
    it is this one, padded, since 15 digits survive a round trip through a double), to 16
    digits (the nearest; when ``x`` is a power of two its lower rounding gap is half the
    upper one, so a neighbour may read back where it does not: both are tried then), and
    to 17 digits (always reads back). ``ok`` is False when ``x 10^k`` cannot be formed
    exactly here (``x`` above 1e16 or below about 1e-39) or a check is undecided.
    """
    hi_t, lo_t, shift_t, exact_t, small5 = tables
    e_field = np.int64((bits >> _U64(52)) & _U64(0x7FF))
    frac = bits & _MANT
    m = frac | (_ONE << _U64(52))
    e = e_field - 1075
    e10 = ((e + 52) * 78913) >> 18          # floor(log10(2^(e + 52))), maybe one low
    if -330 <= e10 < 309 and x >= p10f[e10 + 331]:
        e10 += 1
    f = _ZERO
    zero = True
    cmp = 0
    k = 0
    for attempt in range(3):
        k = 16 - e10
        if k < 0 or k > 55:
            return False, _ZERO, 0
        idx = k - Q_MIN
        a1, a0 = _mul64(m, lo_t[idx])
        b1, b0 = _mul64(m, hi_t[idx])
        p1 = a1 + b0
        p2 = b1
        if p1 < a1:
            p2 += _ONE
        sh = -(shift_t[idx] + e + k)
        if sh < 64 or sh >= 192:
            return False, _ZERO, 0
        f, zero, cmp = _shift_right(p2, p1, a0, sh)
        if f >= pow10[17]:
            e10 += 1
        elif f < pow10[16]:
            e10 -= 1
        else:
            break
    else:
        return False, _ZERO, 0
    hw = np.float64(f) / (2.0 * np.float64(m))   # half the rounding interval, 17-digit units
    pow2 = frac == _ZERO
    d15 = _round_digits(f, zero, cmp, _U64(100))
    decided, yes = _reads_back(d15, _U64(100), 2 - k, f, hw, pow2, bits, tables)
    if not decided:
        return False, _ZERO, 0
    if yes:
        return True, d15, 2 - k
    d16 = _round_digits(f, zero, cmp, _TEN)
    decided, yes = _reads_back(d16, _TEN, 1 - k, f, hw, pow2, bits, tables)
    if not decided:
        return False, _ZERO, 0
    if yes:
        return True, d16, 1 - k
    if pow2:                                 # the lower gap is half: try the neighbours
        ok_up, b_up = _to_double_bits(d16 + _ONE, 1 - k, False, tables)
        ok_dn, b_dn = _to_double_bits(d16 - _ONE, 1 - k, False, tables)
        if not (ok_up and ok_dn):
            return False, _ZERO, 0
        up = b_up == bits
        dn = b_dn == bits
        if up and dn:
            return False, _ZERO, 0
        if up:
            return True, d16 + _ONE, 1 - k
        if dn:
            return True, d16 - _ONE, 1 - k
    return True, _round_digits(f, zero, cmp, _ONE), -k


@inline
def _n_digits(v, pow10):
    """Return the number of decimal digits of a uint64 (1 for 0)."""
    n = 1
    while n < 20 and v >= pow10[n]:
        n += 1
    return n


@inline
def _put_int(out, pos, v, n):
    """Write the ``n`` decimal digits of a uint64 at ``pos``; return the position after."""
    j = pos + n - 1
    while v >= _U64(100):               # two digits per division
        q = v // _U64(100)
        r = v - q * _U64(100)
        d = r // _TEN
        out[j] = np.uint8(48 + (r - d * _TEN))
        out[j - 1] = np.uint8(48 + d)
        j -= 2
        v = q
    if v >= _TEN:
        d = v // _TEN
        out[j] = np.uint8(48 + (v - d * _TEN))
        out[j - 1] = np.uint8(48 + d)
    else:
        out[j] = np.uint8(48 + v)
    return pos + n


@inline
def _put_repr(out, pos, bits, x, tables, pow10, p10f):
    """Write Python's ``repr`` of ``x`` (IEEE ``bits``); return ``(ok, position after)``."""
    neg = (bits >> _U64(63)) != _ZERO
    mag = bits & (_MAX >> _ONE)
    if neg:
        out[pos] = 45
        pos += 1
    if mag == _ZERO:
        out[pos] = 48
        out[pos + 1] = 46
        out[pos + 2] = 48
        return True, pos + 3
    if (mag >> _U64(52)) == _ZERO or (mag >> _U64(52)) == _U64(0x7FF):
        return False, pos              # subnormal, inf, nan: left to Python
    ok, digits, exp = _shortest(mag, abs(x), tables, pow10, p10f)
    if not ok:
        return False, pos
    while digits % _TEN == _ZERO:
        digits //= _TEN
        exp += 1
    n = _n_digits(digits, pow10)
    decpt = n + exp                    # value = 0.d1..dn 10^decpt
    if decpt <= -4 or decpt > 16:      # 'd.ddde-XX'
        end = _put_int(out, pos, digits, n)
        if n > 1:
            for j in range(end - 1, pos, -1):
                out[j + 1] = out[j]
            out[pos + 1] = 46
            end += 1
        out[end] = 101
        x = decpt - 1
        out[end + 1] = 45 if x < 0 else 43
        x = -x if x < 0 else x
        if x < 10:
            out[end + 2] = 48
            end += 1
        return True, _put_int(out, end + 2, _U64(x), _n_digits(_U64(x), pow10))
    if decpt <= 0:                     # '0.000ddd'
        out[pos] = 48
        out[pos + 1] = 46
        pos += 2
        for _ in range(-decpt):
            out[pos] = 48
            pos += 1
        return True, _put_int(out, pos, digits, n)
    if decpt >= n:                     # 'ddd000.0'
        pos = _put_int(out, pos, digits, n)
        for _ in range(decpt - n):
            out[pos] = 48
            pos += 1
        out[pos] = 46
        out[pos + 1] = 48
        return True, pos + 2
    end = _put_int(out, pos, digits, n)   # 'ddd.ddd'
    for j in range(end - 1, pos + decpt - 1, -1):
        out[j + 1] = out[j]
    out[pos + decpt] = 46
    return True, end + 1


def _format_rows(k, values, bits, r0, r1, out, tables, pow10, p10f):
    """
    Write rows ``k[r], values[r, :]`` as ``k,v1,..,vn`` lines (CRLF) with ``repr`` numbers.

    Return ``(status, row, bytes written)``: ``ROW_DONE`` after row ``r1 - 1``,
    ``ROW_FULL`` when ``out`` has no room for row ``row``, ``ROW_FALLBACK`` when a value of
    row ``row`` is left to Python (that row is not written).
    """
    ncols = bits.shape[1]
    room = 20 + ncols * (_MAX_VALUE_BYTES + 1) + 2
    pos = 0
    for r in range(r0, r1):
        if pos + room > out.size:
            return ROW_FULL, r, pos
        start = pos
        kr = _U64(k[r])
        pos = _put_int(out, pos, kr, _n_digits(kr, pow10))
        for c in range(ncols):
            out[pos] = 44
            ok, pos = _put_repr(out, pos + 1, bits[r, c], values[r, c], tables, pow10, p10f)
            if not ok:
                return ROW_FALLBACK, r, start
        out[pos] = 13
        out[pos + 1] = 10
        pos += 2
    return ROW_DONE, r1, pos


format_rows = compiled(_format_rows)
"""The compiled :func:`_format_rows` (the plain function without numba)."""


def write_rows(stream, k: np.ndarray, values: np.ndarray, chunk_bytes: int = 1 << 22) -> None:
    """
    Write ``k[r],values[r, 0],..`` lines (CRLF) to a binary ``stream``, numbers as ``repr``.

    The same bytes as ``csv.writer`` writing ``[k, *map(repr, row)]``; the few values the
    compiled formatter leaves (subnormal, above 1e16 or below 1e-39, undecided) are
    formatted by ``repr`` itself.
    """
    k = np.ascontiguousarray(k, dtype=np.int64)
    values = np.ascontiguousarray(values, dtype=float)
    if values.ndim != 2 or values.shape[0] != k.size or np.any(k < 0):
        raise ValueError('write_rows needs k >= 0 and a matrix with one row per k')
    if not HAVE_NUMBA:
        for r in range(k.size):
            stream.write(f'{k[r]},{",".join(map(repr, values[r].tolist()))}\r\n'.encode())
        return
    bits = values.view(np.uint64)
    out = np.empty(chunk_bytes, dtype=np.uint8)
    tables = POW5 + (SMALL_POW5,)
    row, n_rows = 0, k.size
    while row < n_rows:
        status, stop, used = format_rows(k, values, bits, row, n_rows, out, tables,
                                         _POW10_U64, _POW10_F64)
        stream.write(out[:used].tobytes())
        row = stop
        if status == ROW_FALLBACK:
            stream.write(f'{k[row]},{",".join(map(repr, values[row].tolist()))}\r\n'.encode())
            row += 1
