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

"""The kp-spread study: its model quantities against closed forms, its spreads on exact data."""

import numpy as np
import pytest
from scipy.signal import lfilter

from servo_ident.demo.runners import node_config
from servo_ident.demo.scenarios import _default_params
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.studies import gains

T0 = 0.001
S3 = ArxStructure(na=3, nb=3, d=0)
A_REST = np.poly([0.79, 0.5])                  # A' = (1 - 0.79 q^-1)(1 - 0.5 q^-1)
A_FULL = np.convolve([1.0, -1.0], A_REST)      # with the integrator
B = np.array([1e-4, 2e-4, 1e-4])


def test_velocity_gain_and_slow_pole_are_the_closed_forms():
    p, b = 0.6, np.array([0.02, 0.01])
    theta = [-(1.0 + p), p, *b]                # A = (1 - q^-1)(1 - p q^-1)
    s2 = ArxStructure(na=2, nb=2, d=0)
    assert gains.velocity_gain(theta, s2, 0.01) == pytest.approx(0.03 / (0.01 * 0.4),
                                                                 rel=1e-12)
    theta3 = np.r_[A_FULL[1:], B]
    assert gains.velocity_gain(theta3, S3, T0) == pytest.approx(
        B.sum() / (T0 * A_REST.sum()), rel=1e-12)
    assert gains.slow_pole(theta3, S3) == pytest.approx(0.79, rel=1e-12)
    assert gains.cv([2.0, 2.0, 2.0]) == 0.0
    assert gains.cv([1.0, 3.0]) == pytest.approx(0.5)


def test_exact_data_gives_no_spread_in_windows_nor_after_convergence():
    rng = np.random.default_rng(11)
    n = 6000
    u = rng.standard_normal(n)
    y = lfilter(np.r_[0.0, B], A_FULL, u)      # noise-free ARX(3, 3), d = 0
    times = np.arange(n) * T0
    cfg = node_config(_default_params(), 'miac', {'tuning': 'model'})
    common = {'u': u, 'y': y, 'times': times, 'structure': S3, 'T0': T0, 'miac_cfg': cfg,
              'change_time': 3.0, 'duration': 6.0}
    truth_kp = gains.kp_of(np.r_[A_FULL[1:], B], cfg)
    assert truth_kp is not None
    windows = gains.window_spread(windows=(0.25,), **common)
    for phase in ('before', 'after'):
        got = windows[0.25][phase]
        assert got['refused'] == 0
        assert got['K_cv'] < 1e-9 and got['p1_cv'] < 1e-9 and got['kp_cv'] < 1e-9
        assert got['kp_mean'] == pytest.approx(truth_kp, rel=1e-7)
    # RLS without forgetting; a vague prior (p0 1e12) leaves no visible pull towards zero
    replay = gains.replay_spread(p0=1e12, estimators={'rls': ('rls', {})}, **common)
    assert replay['rls']['after']['K_cv'] < 1e-8
    assert replay['rls']['after']['kp_mean'] == pytest.approx(truth_kp, rel=1e-6)
