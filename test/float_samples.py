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

"""Seeded test doubles for the CSV readers and writers (shared by their tests)."""

import numpy as np


def random_doubles(n, seed):
    """
    Return ``(everywhere, typical)``: doubles from random bit patterns and scaled normals.

    ``everywhere`` covers the whole finite, normal range with both signs (``n`` bit patterns,
    non-finite and subnormal ones dropped); ``typical`` is ``n`` normals times 1e-30..1e30.
    """
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2 ** 63 - 1, n, dtype=np.int64).view(np.float64)
    bits = bits[np.isfinite(bits) & (np.abs(bits) > 2.3e-308)]
    scaled = rng.standard_normal(n) * 10.0 ** rng.integers(-30, 31, n)
    signs = np.where(rng.random(bits.size) < 0.5, -1.0, 1.0)
    return (bits * signs).tolist(), scaled.tolist()
