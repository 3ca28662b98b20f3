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
The gain-smoothness figures of summary.json, recomputed from the recorded traces.

A short demo through the cores runner (deterministic, no ROS); the oracle is numpy on the
``kp`` and ``error`` columns of traces.npz with the windows stated in the metric's
docstring: ``[2 s, change)`` and ``[change + 2 s, end)`` for the coefficient of variation,
and a brute-force centred 1 s window (a convolution) for the settling time.
"""

import json

import numpy as np

from servo_ident import demo

PARAMS = demo.DEFAULT_PARAMS


def test_kp_cv_and_the_settle_time_are_those_of_the_recorded_traces(tmp_path):
    duration, change = 6.0, 3.0
    demo.run_demo(PARAMS, tmp_path, duration=duration, change_time=change,
                  scenario='pressure_drop', runner='cores', progress=False, figures=False)
    summary = json.loads((tmp_path / 'summary.json').read_text())
    traces = np.load(tmp_path / 'traces.npz')
    columns = list(traces['columns'])
    s = traces['miac_state']
    t, kp, e = (s[:, columns.index(c)] for c in ('time', 'kp', 'error'))
    m = summary['miac']
    for key, window in (('kp_cv_before', (t >= 2.0) & (t < change)),
                        ('kp_cv_after', t >= change + 2.0)):
        x = kp[window]
        assert len(x) > 500
        assert m[key] == np.std(x) / np.mean(x)
    assert m['kp_cv_before'] > 0.0                      # adapted gains, not constant
    rel = np.diff(kp) / kp[:-1]
    assert m['kp_step_rms_after'] == np.sqrt(np.mean(rel[(t >= change + 2.0)[1:]] ** 2))
    settled = np.sqrt(np.mean(e[t >= change + 2.0] ** 2))
    half = 500
    windowed = np.sqrt(np.convolve(e ** 2, np.ones(2 * half), 'valid') / (2 * half))
    centre = np.arange(half, half + len(windowed))     # window [i - half, i + half)
    bad = (t[centre] >= change) & (windowed > 1.2 * settled)
    expected = t[centre][bad][-1] + 1e-3 - change if bad.any() else 0.0
    assert abs(m['settle_time_after'] - expected) < 1e-9
    assert 0.0 <= m['settle_time_after'] < duration - change
    assert summary['fixed']['kp_cv_before'] < 1e-12      # frozen gains: no spread
