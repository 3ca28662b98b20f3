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
Command latency of a sampling loop: a 1 us histogram, its percentiles and its maximum.

The latency of sample ``k`` is the time from its deadline ``t_k`` to the instant its command
is available: in the compiled loop the wake-up lateness plus the cycle's computing time, in
the Python loop the arrival of the first command after the sample was published (README
"Real time"). The histogram has fixed memory however long the run; latencies beyond its
width count in its last bin (the maximum is kept exactly).
"""

import math
from typing import Tuple

import numpy as np

#: Width of the histogram [us].
WIDTH_US = 100_000


class LatencyHistogram:
    """Latencies in 1 us bins (module docstring)."""

    def __init__(self) -> None:
        self._bins = np.zeros(WIDTH_US + 1, dtype=np.int64)
        self.max_ns = 0
        self.count = 0

    def add(self, latency_ns) -> None:
        """Add one latency or an array of them [ns] (negative ones count as 0)."""
        if isinstance(latency_ns, int):     # one command: no numpy on the Python loop's path
            if latency_ns > self.max_ns:
                self.max_ns = latency_ns
            self._bins[min(max(latency_ns // 1000, 0), WIDTH_US)] += 1
            self.count += 1
            return
        ns = np.atleast_1d(np.asarray(latency_ns, dtype=np.int64))
        if ns.size == 0:
            return
        self.max_ns = max(self.max_ns, int(ns.max()))
        us = np.clip(ns // 1000, 0, WIDTH_US)
        if us.size == 1:
            self._bins[us[0]] += 1
        else:
            self._bins += np.bincount(us, minlength=WIDTH_US + 1)
        self.count += ns.size

    def percentiles(self, *qs: float) -> Tuple[float, ...]:
        """Return the ``qs`` (0-100) percentiles [us], as the lower edge of their bin."""
        if self.count == 0:
            return tuple(math.nan for _ in qs)
        cum = np.cumsum(self._bins)
        return tuple(float(np.searchsorted(cum, max(1, math.ceil(q / 100.0 * self.count))))
                     for q in qs)

    def fraction_above(self, limit_us: float) -> float:
        """Return the fraction of latencies of at least ``limit_us`` (whole bins)."""
        if self.count == 0:
            return math.nan
        return float(self._bins[int(math.ceil(limit_us)):].sum()) / self.count

    def figures(self) -> dict:
        """Return ``latency_p50_us``, ``latency_p99_us`` and ``latency_max_us``."""
        p50, p99 = self.percentiles(50.0, 99.0)
        return {'latency_p50_us': p50, 'latency_p99_us': p99,
                'latency_max_us': self.max_ns * 1e-3 if self.count else math.nan}
