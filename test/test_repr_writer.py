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

"""The compiled estimates writer: the bytes of ``csv.writer`` with ``repr``, bit for bit."""

import csv
import io

from float_samples import random_doubles
import numpy as np
import pytest

from servo_ident.cli import repr_writer


def _csv_writer_bytes(k, values):
    text = io.StringIO()
    writer = csv.writer(text)
    for kk, row in zip(k.tolist(), values.tolist()):
        writer.writerow([kk, *map(repr, row)])
    return text.getvalue().encode()


def test_writer_gives_the_bytes_of_csv_writer_with_repr():
    everywhere, typical = random_doubles(40000, seed=11)
    rng = np.random.default_rng(12)
    powers = [s * 2.0 ** e for e in range(-140, 60) for s in (1.0, -1.0)]
    special = [0.0, -0.0, 1.0, 0.1, 0.3, 1e16, 1e15, 9999999999999998.0, 1e-5, 1e-4,
               123456789.0, 2.0 ** 53, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
               1e22, 1e-39, 1e-40, 0.5, 1.5, 100.0, 1e-300, 3.0e-5, float(2 ** 60)]
    values = np.array(everywhere + typical + powers + special + rng.random(5000).tolist())
    values = values[:values.size // 6 * 6].reshape(-1, 6)
    k = np.arange(values.shape[0]) * 997
    stream = io.BytesIO()
    repr_writer.write_rows(stream, k, values, chunk_bytes=1 << 14)     # many buffer refills
    assert stream.getvalue() == _csv_writer_bytes(k, values)
    with pytest.raises(ValueError, match='one row per k'):
        repr_writer.write_rows(io.BytesIO(), k[:3], values[:2])
