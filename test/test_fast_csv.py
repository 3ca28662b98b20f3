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
The compiled CSV fast path (issue 6, deliverable 5): the careful parser's values, or nothing.

Oracles: Python's ``float()`` (correctly rounded) for every number, bit for bit, and
``load_csv(..., fast=False)`` for every file, good or bad (same record, same message).
"""

import csv
from decimal import Decimal, getcontext
import io

import numpy as np
import pytest

from servo_ident import fast_csv
from servo_ident.data_io import _load_csv_fast, load_csv

pytestmark = pytest.mark.skipif(not fast_csv.HAVE_NUMBA, reason='numba not installed')


def _convert(strings):
    """Return the fast path's two columns of ``s,s`` rows, or None."""
    raw = ('a,b\n' + ''.join(f'{s},{s}\n' for s in strings)).encode()
    return fast_csv.read_two_columns(raw, 4, 2, 0, 1)


def _assert_exact(strings):
    values = _convert(strings)
    assert values is not None
    expected = np.array([float(s) for s in strings])
    for column in values:
        bad = np.flatnonzero(column.view(np.uint64) != expected.view(np.uint64))
        assert bad.size == 0, [strings[i] for i in bad[:5]]


def _random_doubles(n, seed):
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2 ** 63 - 1, n, dtype=np.int64).view(np.float64)
    bits = bits[np.isfinite(bits) & (np.abs(bits) > 2.3e-308)]
    scaled = rng.standard_normal(n) * 10.0 ** rng.integers(-30, 31, n)
    signs = np.where(rng.random(bits.size) < 0.5, -1.0, 1.0)
    return (bits * signs).tolist(), scaled.tolist()


@pytest.mark.parametrize('fmt', [repr, '%.17g', '%.17e', '%.6g', '%.12f', '%.25e', '%.3e'])
def test_numbers_round_exactly_as_float(fmt):
    everywhere, typical = _random_doubles(20000, seed=len(str(fmt)))
    render = fmt if callable(fmt) else (lambda v: fmt % v)
    _assert_exact([render(v) for v in everywhere + typical])


def test_ties_midpoints_and_special_forms():
    getcontext().prec = 800
    rng = np.random.default_rng(3)
    strings = []
    for v in (rng.standard_normal(300) * 10.0 ** rng.integers(-20, 21, 300)).tolist():
        mid = (Decimal(v) + Decimal(float(np.nextafter(v, np.inf)))) / 2
        strings += [format(mid, 'e')] + [format(mid, f'.{d}e') for d in (15, 16, 17, 18, 20)]
    strings += [str(2 ** 53 + k) for k in range(-8, 9)]          # integer ties
    strings += ['4503599627370496.5', '4503599627370497.5', '9007199254740993.0']
    strings += ['0', '-0', '0.000', '-0.0e12', '+1', '1.', '.5', '-.5e-3', '1E5', '1e+05',
                '00012.500', ' 7 ', '\t-3.25\t', '0e999999', '123456789012345678901234567890',
                '1.00000000000000000000000001', '2.2250738585072014e-308', '4.9e-324',
                '2.2250738585072011e-308', '1e-320', '1.7976931348623157e308', '1e-400']
    _assert_exact(strings)
    assert _convert(['1e400']) is None                # inf: the careful parser reports it


def test_exact_values_with_negative_exponents():
    # decimals that are doubles exactly (integers with .0, halves, quarters): the product
    # falls just short of the boundary and the quotient path must decide
    rng = np.random.default_rng(4)
    ints = rng.integers(-2 ** 53, 2 ** 53, 3000)
    _assert_exact([f'{i}.0' for i in ints.tolist()] + [f'{i}.25' for i in ints[:500] // 4]
                  + [f'{i}.5000' for i in ints[:500] // 2])


GOOD_FILES = [      # (text, taken by the fast path)
    ('k,u,y\n0,1,2\n1,3.5,-4e-3\n', True),
    ('\ufeffk , u ,y\r\n0, 1.5 ,-2\r\n1,2.5e-1,3\r\n\r\n', True),
    ('u,y\n1,2\n3,4', True),                             # no final LF
    ('u,y\n1,2\n3,4\n,\n  , \n\n', True),                # trailing blank rows are dropped
    ('u,y\n' + '1e-320,2\n' * 100, True),                 # subnormals: float() per cell
    ('a,u,b,y,c\nx,1,"q",2,z\n', False),                  # quotes
    ('a,u,y\n\u00e9,1,2\n', False),                       # a non-ASCII cell
    ('u,y\n1_0,2\n', False),                              # float() accepts 1_0
    ('u,y\n' + '1e-320,2\n' * 5000, False),               # more such cells than MAX_HARD
    ('u,y\n1,2\r3,4\n', False),                           # a lone CR is a line break
    ('k,u,y\n\x00,1,2\n', False),                         # NUL (csv accepts it since 3.11)
    ('u,y\n1,2\n\x0c\n', False),                          # other whitespace in a blank row
]


@pytest.mark.parametrize('text, taken', GOOD_FILES)
def test_files_read_as_the_careful_parser_reads_them(tmp_path, text, taken):
    p = tmp_path / 'd.csv'
    p.write_text(text, encoding='utf-8', newline='')
    careful = load_csv(p, 'u', 'y', fast=False)
    fast = load_csv(p, 'u', 'y', fast=True)
    assert careful.u.tobytes() == fast.u.tobytes() and careful.y.tobytes() == fast.y.tobytes()
    assert (careful.source, careful.u_name, careful.segments) == \
        (fast.source, fast.u_name, fast.segments)
    assert (_load_csv_fast(p, 'u', 'y') is not None) == taken


BAD_FILES = [
    '', 'k,u,y\n', 'k,u,y\n\n\n', 'k,u,p\n0,1,2\n', 'k,u,y,u\n0,1,2,3\n',
    'k,u,y\n0,1,2\n1,2\n', 'k,u,y\n0,1,2\n1,2,3,4\n', 'k,u,y\n0,1,2\n1,abc,2\n',
    'k,u,y\n0,1,\n', 'k,u,y\n0,1,2\n1,nan,2\n', 'k,u,y\n0,1,inf\n', 'k,u,y\n0,1e400,1\n',
    'k,u,y\n0,1,2\n\n1,2,3\n', 'k,u,y\n0,1,2e\n', 'k,u,y\n0,--1,2\n', 'k,u,y\n0,1 2,3\n',
    'k,u,y\n0,.,1\n', 'u,y\n"1,2\n', 'k,u,y\n' + 'x' * 140000 + ',1,2\n',
]


@pytest.mark.parametrize('text', BAD_FILES)
def test_bad_files_get_the_careful_parsers_message(tmp_path, text):
    p = tmp_path / 'd.csv'
    p.write_text(text, encoding='utf-8', newline='')
    with pytest.raises(ValueError) as careful:
        load_csv(p, 'u', 'y', fast=False)
    with pytest.raises(ValueError) as fast:
        load_csv(p, 'u', 'y', fast=True)
    assert str(fast.value) == str(careful.value)


def test_same_column_twice_and_other_columns_unparsed(tmp_path):
    p = tmp_path / 'd.csv'
    p.write_text('t,u,note\n0.001,1.25,ok\n0.002,-3,  anything goes ; here\n')
    rec = load_csv(p, 'u', 'u', fast=True)
    np.testing.assert_array_equal(rec.u, [1.25, -3.0])
    np.testing.assert_array_equal(rec.y, rec.u)
    raw = p.read_bytes()
    assert fast_csv.read_two_columns(raw, raw.index(b'\n') + 1, 3, 1, 1) is not None
    assert fast_csv.read_two_columns(raw, raw.index(b'\n') + 1, 3, 1, 2) is None


def _csv_writer_bytes(k, values):
    text = io.StringIO()
    writer = csv.writer(text)
    for kk, row in zip(k.tolist(), values.tolist()):
        writer.writerow([kk, *map(repr, row)])
    return text.getvalue().encode()


def test_writer_gives_the_bytes_of_csv_writer_with_repr():
    everywhere, typical = _random_doubles(40000, seed=11)
    rng = np.random.default_rng(12)
    powers = [s * 2.0 ** e for e in range(-140, 60) for s in (1.0, -1.0)]
    special = [0.0, -0.0, 1.0, 0.1, 0.3, 1e16, 1e15, 9999999999999998.0, 1e-5, 1e-4,
               123456789.0, 2.0 ** 53, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
               1e22, 1e-39, 1e-40, 0.5, 1.5, 100.0, 1e-300, 3.0e-5, float(2 ** 60)]
    values = np.array(everywhere + typical + powers + special + rng.random(5000).tolist())
    values = values[:values.size // 6 * 6].reshape(-1, 6)
    k = np.arange(values.shape[0]) * 997
    stream = io.BytesIO()
    fast_csv.write_rows(stream, k, values, chunk_bytes=1 << 14)     # many buffer refills
    assert stream.getvalue() == _csv_writer_bytes(k, values)
    with pytest.raises(ValueError, match='one row per k'):
        fast_csv.write_rows(io.BytesIO(), k[:3], values[:2])
