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
Fast path of the CSV loader: two numeric columns of a plain CSV file, in compiled code.

:func:`servo_ident.data_io.load_csv` parses with the ``csv`` module and ``float()``, which
gives a clear message for every bad line but takes seconds per million rows. For a file
that is plainly numeric this module gets the same numbers much faster: one numba-compiled
pass (:func:`scan_columns`, ``cache=True``) splits the rows, checks that every row has the
header's number of cells and converts the two wanted columns. It accepts only what the
careful parser certainly accepts with the same result, and gives up otherwise; the
caller then runs the careful parser, which returns the values or raises the per-line
error. So the fast path changes the speed, never the result or the message.

Accepted: ASCII rows ending in LF or CRLF, cells separated by commas, no quote characters,
no NUL; in the two columns, ``[+-]digits[.digits][(e|E)[+-]digits]`` with optional spaces or
tabs around it; trailing rows that are blank (only spaces, tabs, commas) are dropped, as the
careful parser drops them. Anything else (quotes, other whitespace, ``nan``, an empty cell,
a short row, a blank row in the middle, ...) makes the fast path give up.

Decimal to binary, exactly. ``float()`` rounds correctly (to nearest, ties to even), so the
conversion must too. A decimal ``w 10^q`` (``w`` the first 19 significant digits, below
2^64) is ``w 5^q 2^q``. The table :data:`POW5` holds, for ``q`` in [-342, 308], the 128
leading bits ``T`` of ``5^q`` rounded down (``5^q = X 2^s`` with ``T <= X < T + 1``, and
``T = X`` exactly for 0 <= q <= 55). The 192-bit product ``P = w' T`` (``w'`` = ``w``
shifted to 64 significant bits) lies at most ``w' < 2^64`` below the true ``w' X``, so its
top 54 bits and the remainder decide the rounding unless the remainder is within ``2^64`` of
a carry; a remainder of zero is a true tie only when ``T`` is exact. A possible carry means
the value is (within 2^-64 relative) a double or a tie; when ``5^-q`` divides ``w`` it is one
exactly and the integer quotient ``w / 5^-q`` is rounded instead, otherwise the cell is left
to ``float()``. This is the idea of Lemire's fast number parsing (Lemire, "Number parsing at
a gigabyte per second", Software: Practice and Experience 51, 2021, after Clinger and
Eisel), with the full product instead of a truncated one. More than 19 digits: both ``w``
and ``w + 1`` are converted and the value is taken when they agree. Cells the conversion
cannot settle (ambiguous carries, subnormal or out-of-range results, exponents beyond the
table) are returned as byte ranges and converted with ``float()`` by
:func:`read_two_columns`.
"""

from typing import Optional, Tuple

import numpy as np

from servo_ident.numba_start import defer_blas_check

try:
    from llvmlite import ir
    import numba
    from numba.core import types
    from numba.extending import intrinsic
except ImportError:  # pragma: no cover - numba is a declared dependency
    numba = None

#: True when the compiled scanner is available.
HAVE_NUMBA = numba is not None
if HAVE_NUMBA:
    defer_blas_check()

Q_MIN, Q_MAX = -342, 308
"""Decimal exponents covered by the power-of-five table."""
MAX_HARD = 4096
"""Cells left to ``float()`` before the fast path gives up (by then it is not faster)."""

# status codes of scan_columns
OK, GIVE_UP, TOO_MANY_HARD, BLANK = 0, 1, 2, 3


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


def _inline(func):
    """Return ``func`` inlined into the compiled scanner (unchanged without numba)."""
    return func if numba is None else numba.njit(inline='always')(func)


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


@_inline
def _clz(w):
    """Return ``(w << n, n)`` with ``n`` the leading zero bits of a nonzero uint64."""
    n = _ctlz(w)
    return w << n, np.int64(n)


@_inline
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


if numba is not None:
    _exact_quotient = numba.njit(nogil=True)(_exact_quotient)
    _exact_quotient.__doc__ = _exact_quotient.py_func.__doc__


@_inline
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


@_inline
def _parse_decimal(buf, i):
    """
    Parse ``[+-]digits[.digits][(e|E)[+-]digits]`` at ``buf[i]`` (a LF follows somewhere).

    Return ``(ok, i, w, q, neg, truncated)``: the position after the number, the first 19
    significant digits ``w`` and the exponent ``q`` of ``w 10^q``, the sign, and whether a
    nonzero digit was dropped. ``ok`` is False when there is no digit, or an exponent
    without digits.
    """
    neg = False
    c = buf[i]
    if c == 43 or c == 45:
        neg = c == 45
        i += 1
    w = _ZERO
    n_sig = 0
    q = 0
    truncated = False
    first = i
    while buf[i] == 48:             # leading zeros are not significant
        i += 1
    while True:
        d = _U64(buf[i]) - _U64(48)
        if d > _U64(9):
            break
        if n_sig < 19:
            w = w * _TEN + d
            n_sig += 1
        else:
            q += 1
            if d != _ZERO:
                truncated = True
        i += 1
    n_digits = i - first
    if buf[i] == 46:
        i += 1
        first = i
        if n_sig == 0:
            while buf[i] == 48:
                i += 1
            q -= i - first
        while True:
            d = _U64(buf[i]) - _U64(48)
            if d > _U64(9):
                break
            if n_sig < 19:
                w = w * _TEN + d
                n_sig += 1
                q -= 1
            elif d != _ZERO:
                truncated = True
            i += 1
        n_digits += i - first
    if n_digits == 0:
        return False, i, w, q, neg, truncated
    c = buf[i]
    if c == 101 or c == 69:
        i += 1
        e_neg = False
        c = buf[i]
        if c == 43 or c == 45:
            e_neg = c == 45
            i += 1
        first = i
        ex = 0
        while 48 <= buf[i] <= 57:
            if ex < 100000:
                ex = ex * 10 + (np.int64(buf[i]) - 48)
            i += 1
        if i == first:
            return False, i, w, q, neg, truncated
        q += -ex if e_neg else ex
    return True, i, w, q, neg, truncated


def _scan_columns(buf, start, stop, row0, ncols, cu, cy, limit, u_bits, y_bits, hard_pos,
                  hard_row, hard_col, tables, counts):
    """
    Split the rows of ``buf[start:stop]`` and convert the cells of columns ``cu`` and ``cy``.

    ``buf[stop - 1]`` must be a LF (it ends every scan loop). Rows are numbered from
    ``row0``; the doubles' bits go to ``u_bits`` / ``y_bits``. Cells left to ``float()`` get
    ``hard_pos`` (start, end byte), ``hard_row`` and ``hard_col`` (0: u, 1: y, 2: both),
    numbered from ``counts[1]``. A cell of ``limit`` or more characters (the ``csv``
    module's field size limit) gives up. ``counts`` receives ``[rows, hard cells, end]``
    with ``end`` the start of a blank row (status ``BLANK``: the rest must be blank) or
    ``stop``. Return ``OK``, ``BLANK``, ``GIVE_UP`` or ``TOO_MANY_HARD``.
    """
    i = start
    row = row0
    n_hard = counts[1]
    status = OK
    while i < stop:
        j = i                   # a blank row (spaces, tabs, commas only) ends the data
        while buf[j] == 32 or buf[j] == 9 or buf[j] == 44:
            j += 1
        if buf[j] == 10 or buf[j] == 13:
            status = BLANK
            break
        field = 0
        while True:
            field_start = i
            if field == cu or field == cy:
                while buf[i] == 32 or buf[i] == 9:
                    i += 1
                cell_start = i
                ok, i, w, q, neg, truncated = _parse_decimal(buf, i)
                if not ok:
                    return GIVE_UP
                cell_end = i
                while buf[i] == 32 or buf[i] == 9:
                    i += 1
                c = buf[i]
                if not (c == 44 or c == 10 or c == 13):
                    return GIVE_UP
                bits = _ZERO
                if w == _ZERO:
                    bits = _SIGN if neg else _ZERO
                else:
                    ok, bits = _to_double_bits(w, q, neg, tables)
                    if ok and truncated:
                        ok2, bits2 = _to_double_bits(w + _ONE, q, neg, tables)
                        ok = ok2 and bits2 == bits
                if ok:
                    if field == cu:
                        u_bits[row] = bits
                    if field == cy:
                        y_bits[row] = bits
                else:
                    if n_hard == hard_row.size:
                        return TOO_MANY_HARD
                    hard_pos[n_hard, 0] = cell_start
                    hard_pos[n_hard, 1] = cell_end
                    hard_row[n_hard] = row
                    hard_col[n_hard] = 2 if cu == cy else (0 if field == cu else 1)
                    n_hard += 1
            else:
                while True:
                    c = buf[i]
                    if c == 44 or c == 10 or c == 13:
                        break
                    if c == 34 or c == 0 or c >= 128:
                        return GIVE_UP
                    i += 1
            if i - field_start >= limit:
                return GIVE_UP
            field += 1
            c = buf[i]
            i += 1
            if c == 44:
                continue
            if c == 13:
                if buf[i] != 10:
                    return GIVE_UP
                i += 1
            break
        if field != ncols:
            return GIVE_UP
        row += 1
    counts[0] = row
    counts[1] = n_hard
    counts[2] = i
    return status


scan_columns = (_scan_columns if numba is None
                else numba.njit(cache=True, nogil=True)(_scan_columns))
"""The compiled :func:`_scan_columns` (the plain function without numba)."""

_BLANKS = b' \t\r\n,'


def read_two_columns(raw: bytes, start: int, ncols: int, cu: int, cy: int,
                     limit: int = 131072) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """
    Return the columns ``cu`` and ``cy`` of the data rows ``raw[start:]``, or None.

    None means: not a plain numeric file, or a value that is not finite; the careful
    parser must decide (and report). ``ncols`` is the header's number of cells, ``limit``
    the ``csv`` module's field size limit.
    """
    if not HAVE_NUMBA:
        return None
    # The scanner needs a LF at the end of its range: scan up to the last LF in place,
    # then a copy of the unterminated last line with a LF appended.
    last = raw.rfind(b'\n', start) + 1
    pieces = [(np.frombuffer(raw, dtype=np.uint8), start, max(last, start), 0)]
    if last < len(raw) and raw[max(last, start):].strip(_BLANKS):
        tail = max(last, start)
        pieces.append((np.frombuffer(raw[tail:] + b'\n', dtype=np.uint8), 0,
                       len(raw) - tail + 1, tail))
    cap = raw.count(b'\n', start) + 1
    u = np.empty(cap)
    y = np.empty(cap)
    hard_pos = np.zeros((MAX_HARD, 2), dtype=np.int64)
    hard_row = np.zeros(MAX_HARD, dtype=np.int64)
    hard_col = np.zeros(MAX_HARD, dtype=np.int64)
    counts = np.zeros(3, dtype=np.int64)
    tables = POW5 + (SMALL_POW5,)
    hard_text = []
    for buf, begin, stop, offset in pieces:
        if begin >= stop:
            continue
        done_hard = int(counts[1])
        status = scan_columns(buf, begin, stop, counts[0], ncols, cu, cy, limit,
                              u.view(np.uint64), y.view(np.uint64), hard_pos, hard_row,
                              hard_col, tables, counts)
        if status in (GIVE_UP, TOO_MANY_HARD):
            return None
        hard_text += [raw[offset + a:offset + b] for a, b in hard_pos[done_hard:counts[1]]]
        if status == BLANK:
            if raw[offset + int(counts[2]):].strip(_BLANKS):
                return None         # a blank row in the middle: the careful parser reports
            break
    rows = int(counts[0])
    for k, text in enumerate(hard_text):
        value = float(text.decode('ascii'))
        if hard_col[k] != 1:
            u[hard_row[k]] = value
        if hard_col[k] != 0:
            y[hard_row[k]] = value
    u = u[:rows]
    y = y[:rows]
    if rows == 0 or not (np.isfinite(u).all() and np.isfinite(y).all()):
        return None
    return u, y
