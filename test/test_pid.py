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
PID forms and executors (``docs/tuning.md``, PID forms).

The expected sequences are written out from the formulas of the docstrings a few steps at a
time; the long-run checks compare with scipy.signal.lfilter of ``Q / ((1 - z^-1) R~)``.
"""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from scipy.signal import lfilter

from servo_ident.control.design import Design
from servo_ident.control.pid import IncrementalPid, PositionalPid
from servo_ident.control.pid_forms import (delta_from_q, ideal_from_parallel, ideal_from_q,
                                           parallel_from_ideal, parallel_from_q,
                                           q_from_delta, q_from_ideal, q_from_parallel)

WIDE = {'u_min': -1e9, 'u_max': 1e9}


def run(ctrl, refs, meas):
    return [ctrl.step(r, y) for r, y in zip(refs, meas)]


# ---------------------------------------------------------------------------- forms

def test_ideal_to_velocity_mapping_matches_tuning_md():
    K_P, T_I, T_D, T0 = 2.0, 0.05, 0.004, 0.001
    q = q_from_ideal(K_P, T_I, T_D, T0)
    assert_allclose(q, [K_P * (1 + T0 / T_I + T_D / T0), -K_P * (1 + 2 * T_D / T0),
                        K_P * T_D / T0], rtol=1e-15)
    assert_allclose(q, [10.04, -18.0, 8.0], rtol=1e-14)
    q0, q1, q2 = q
    # back: K_P = -(q1 + 2 q2), T_I = K_P T0/(q0 + q1 + q2), T_D = q2 T0/K_P
    assert_allclose(ideal_from_q(*q, T0), [-(q1 + 2 * q2), -(q1 + 2 * q2) * T0 / (q0 + q1 + q2),
                                           q2 * T0 / -(q1 + 2 * q2)], rtol=1e-12)
    assert_allclose(ideal_from_q(*q, T0), [K_P, T_I, T_D], rtol=1e-12)
    assert_allclose(parallel_from_ideal(K_P, T_I, T_D), [K_P, K_P / T_I, K_P * T_D])
    assert_allclose(parallel_from_q(*q, T0), [2.0, 40.0, 0.008], rtol=1e-12)


def test_parallel_round_trips_and_pd_has_infinite_integral_time():
    rng = np.random.default_rng(3)
    for _ in range(20):
        kp, ki, kd = rng.uniform(0.1, 10, 3)
        T0 = rng.uniform(1e-4, 1e-1)
        assert_allclose(parallel_from_q(*q_from_parallel(kp, ki, kd, T0), T0), [kp, ki, kd],
                        rtol=1e-9)
        assert_allclose(parallel_from_ideal(*ideal_from_parallel(kp, ki, kd)), [kp, ki, kd],
                        rtol=1e-12)
    assert ideal_from_parallel(4.0, 0.0, 0.5) == (4.0, math.inf, 0.125)
    assert parallel_from_ideal(4.0, math.inf, 0.125) == (4.0, 0.0, 0.5)
    with pytest.raises(ValueError, match='K_P != 0'):
        ideal_from_parallel(0.0, 1.0, 0.0)
    with pytest.raises(ValueError, match='differ in sign'):
        ideal_from_parallel(1.0, -1.0, 0.0)
    with pytest.raises(ValueError, match='T_I must be > 0'):
        parallel_from_ideal(1.0, 0.0, 0.0)


def test_delta_expansion_is_the_pid_mapping_and_invertible():
    kp, ki, kd, T0 = 2.0, 40.0, 0.008, 0.001
    q = q_from_parallel(kp, ki, kd, T0)
    assert_allclose(delta_from_q(q), [ki * T0, kp, kd / T0], rtol=1e-12)
    # Q(z^-1) = sum g_i (1 - z^-1)^i evaluated at a point equals the polynomial there
    rng = np.random.default_rng(4)
    q4 = rng.normal(size=5)
    g = delta_from_q(q4)
    x = 0.37
    assert np.polyval(q4[::-1], x) == pytest.approx(np.polyval(g[::-1], 1 - x), rel=1e-12)
    assert_allclose(q_from_delta(g), q4, rtol=1e-12)


def test_design_record_gains_and_validation():
    d = Design.from_gains(2.0, 40.0, 0.008, 0.001, rule='safe')
    assert d.is_pid and d.gamma == 0.0
    assert_allclose(d.gains, (2.0, 40.0, 0.008), rtol=1e-12)
    assert_allclose((d.q0, d.q1, d.q2), (10.04, -18.0, 8.0), rtol=1e-14)
    assert_allclose(d.ideal, (2.0, 0.05, 0.004), rtol=1e-12)
    g = Design('pole_placement', (1.0, 2.0, 3.0), (1.0, 0.25))
    assert g.gamma == 0.25 and g.is_pid
    assert not Design('pole_placement', (1.0, 2.0, 3.0, 4.0), (1.0, 0.2, 0.1)).is_pid
    assert d.as_dict()['kp'] == pytest.approx(2.0)
    with pytest.raises(ValueError, match='monic'):
        Design('x', (1.0,), (2.0, 1.0))
    with pytest.raises(ValueError, match='finite'):
        Design('x', (math.nan,))
    with pytest.raises(ValueError, match='T0'):
        Design('x', (1.0,), T0=0.0)


# ------------------------------------------------------------------ incremental form

E = [1.0, 0.8, 0.5, 0.3]          # errors of reference 1 and measurements 0, 0.2, 0.5, 0.7
REF = [1.0] * 4
MEAS = [0.0, 0.2, 0.5, 0.7]
Q = (2.0, -1.5, 0.25)
GAMMA = 0.5


def test_incremental_gamma_form_by_hand():
    ctrl = IncrementalPid(Q, (1.0, GAMMA), **WIDE)
    q0, q1, q2 = Q
    e0, e1, e2, e3 = E
    # du(k) = -gamma du(k-1) + q0 e(k) + q1 e(k-1) + q2 e(k-2), zero history before k = 0
    du0 = q0 * e0
    du1 = -GAMMA * du0 + q0 * e1 + q1 * e0
    du2 = -GAMMA * du1 + q0 * e2 + q1 * e1 + q2 * e0
    du3 = -GAMMA * du2 + q0 * e3 + q1 * e2 + q2 * e1
    expected = np.cumsum([du0, du1, du2, du3])
    assert_allclose(expected, [2.0, 1.1, 1.6, 1.4], rtol=1e-14)
    assert_allclose(run(ctrl, REF, MEAS), expected, rtol=1e-14)


def test_incremental_clamp_stores_the_applied_increment():
    ctrl = IncrementalPid(Q, (1.0, GAMMA), u_min=-1.0, u_max=1.5)
    q0, q1, q2 = Q
    e0, e1, e2, e3 = E
    u0 = min(q0 * e0, 1.5)                          # 2.0 clamped to 1.5
    du0 = u0 - 0.0                                  # the stored increment is the applied one
    u1 = u0 + (-GAMMA * du0 + q0 * e1 + q1 * e0)
    du1 = u1 - u0
    u2 = u1 + (-GAMMA * du1 + q0 * e2 + q1 * e1 + q2 * e0)
    du2 = u2 - u1
    u3 = u2 + (-GAMMA * du2 + q0 * e3 + q1 * e2 + q2 * e1)
    assert_allclose([u0, u1, u2, u3], [1.5, 0.85, 1.225, 1.0875], rtol=1e-14)
    out = [ctrl.step(REF[0], MEAS[0])]
    assert ctrl.state.saturated and ctrl.state.u_raw == 2.0 and ctrl.state.u == 1.5
    out += run(ctrl, REF[1:], MEAS[1:])
    assert_allclose(out, [u0, u1, u2, u3], rtol=1e-14)
    assert not ctrl.state.saturated
    # an unclamped executor winds up: its history keeps the 2.0 the valve never applied
    free = IncrementalPid(Q, (1.0, GAMMA), **WIDE)
    assert run(free, REF, MEAS)[-1] == pytest.approx(1.4)


def test_incremental_state_terms():
    kp, ki, kd, T0 = 2.0, 40.0, 0.008, 0.001
    ctrl = IncrementalPid.from_gains(kp, ki, kd, T0, **WIDE)
    run(ctrl, REF[:3], MEAS[:3])
    e0, e1, e2 = E[:3]
    s = ctrl.state
    assert s.i == pytest.approx(ki * T0 * e2, rel=1e-9)
    assert s.p == pytest.approx(kp * (e2 - e1), rel=1e-9)
    assert s.d == pytest.approx(kd / T0 * (e2 - 2 * e1 + e0), rel=1e-9)
    assert s.extra == pytest.approx(0.0, abs=1e-12)
    gam = IncrementalPid(Q, (1.0, GAMMA), **WIDE)
    u = run(gam, REF[:3], MEAS[:3])
    s = gam.state
    assert s.p + s.i + s.d + s.extra == pytest.approx(u[2] - u[1], rel=1e-12)
    assert s.extra == pytest.approx(-GAMMA * (u[1] - u[0]), rel=1e-12)


def test_incremental_matches_lfilter_and_gain_change_is_bumpless():
    rng = np.random.default_rng(11)
    e = rng.normal(size=400)
    q = (3.0, -5.0, 2.5, -0.3)
    r = (1.0, 0.3, -0.1)
    ctrl = IncrementalPid(q, r, **WIDE)
    u = run(ctrl, e, np.zeros_like(e))
    # u = Q / ((1 - z^-1) R~) e
    assert_allclose(u, lfilter(q, np.convolve([1.0, -1.0], r), e), rtol=1e-9, atol=1e-9)
    # a change of coefficients: the first output after it is u(k-1) + du with the new
    # coefficients acting on the kept history
    before = ctrl.u
    q_new = (1.0, -0.9, 0.1)
    ctrl.set_controller(q_new, (1.0, 0.2))
    u_next = ctrl.step(e[0], 0.0)
    du_hist = np.diff(u)[-1]
    expected = before + (-0.2 * du_hist + q_new[0] * e[0] + q_new[1] * e[-1] + q_new[2] * e[-2])
    assert u_next == pytest.approx(expected, rel=1e-12)


def test_incremental_validation_and_reset():
    with pytest.raises(ValueError, match='monic'):
        IncrementalPid((1.0,), (0.5,))
    with pytest.raises(ValueError, match='finite'):
        IncrementalPid((math.inf,))
    with pytest.raises(ValueError, match='u_min must be < u_max'):
        IncrementalPid((1.0,), u_min=1.0, u_max=1.0)
    ctrl = IncrementalPid((1.0, -0.5), u0=0.3)
    assert ctrl.u == 0.3
    ctrl.step(1.0, 0.0)
    ctrl.reset(-0.2)
    assert ctrl.step(0.0, 0.0) == pytest.approx(-0.2)


# ------------------------------------------------------------------- positional form

def test_positional_error_derivative_by_hand():
    kp, ki, kd, T0 = 2.0, 10.0, 0.01, 0.1
    ctrl = PositionalPid(kp, ki, kd, T0=T0, derivative_on='error', anti_windup='none', **WIDE,
                         i_min=-1e9, i_max=1e9)
    e = [1.0, 0.5, -0.5]
    i0 = ki * T0 * e[0]
    i1 = i0 + ki * T0 * e[1]
    i2 = i1 + ki * T0 * e[2]
    expected = [kp * e[0] + i0 + 0.0,                       # first step: no derivative kick
                kp * e[1] + i1 + kd * (e[1] - e[0]) / T0,
                kp * e[2] + i2 + kd * (e[2] - e[1]) / T0]
    assert_allclose(expected, [3.0, 2.45, -0.1], rtol=1e-13)
    assert_allclose(run(ctrl, e, [0.0] * 3), expected, rtol=1e-13)
    s = ctrl.state
    assert (s.p, s.i, s.d) == pytest.approx((kp * e[2], i2, kd * (e[2] - e[1]) / T0))
    assert s.p + s.i + s.d == pytest.approx(s.u_raw)


def test_positional_filtered_derivative_on_measurement_by_hand():
    kp, ki, kd, T0, Tf = 0.0, 0.0, 0.01, 0.1, 0.1
    ctrl = PositionalPid(kp, ki, kd, T0=T0, filter_time=Tf, **WIDE)
    y = [0.0, 0.2, 0.6]
    a = Tf / (Tf + T0)
    f0 = 0.0
    f1 = a * f0 + (-y[1] + y[0]) / (Tf + T0)
    f2 = a * f1 + (-y[2] + y[1]) / (Tf + T0)
    assert_allclose([f1, f2], [-1.0, -2.5], rtol=1e-13)
    # a reference step does not kick the derivative on measurement
    out = run(ctrl, [0.0, 5.0, 5.0], y)
    assert_allclose(out, [kd * f0, kd * f1, kd * f2], rtol=1e-13)


SAT = {'kp': 2.0, 'ki': 10.0, 'kd': 0.0, 'T0': 0.1, 'u_min': -5.0, 'u_max': 1.5,
       'i_min': -10.0, 'i_max': 10.0}
E_SAT = [1.0, 1.0, -1.0]


def test_positional_conditional_integration_by_hand():
    ctrl = PositionalPid(**SAT, anti_windup='conditional')
    kp, ki, T0 = SAT['kp'], SAT['ki'], SAT['T0']
    # k0: v = 2 + 1 = 3 > 1.5 and ki e (v - u) > 0: no integration, v = 2, u = 1.5
    # k1: the same; k2: e = -1, I' = -1, v = -3 inside the limits: integrate
    expected_i = [0.0, 0.0, -ki * T0]
    expected_u = [1.5, 1.5, kp * -1.0 - ki * T0]
    out = []
    for e, i_exp in zip(E_SAT, expected_i):
        out.append(ctrl.step(e, 0.0))
        assert ctrl.integral == pytest.approx(i_exp)
    assert_allclose(out, expected_u, rtol=1e-14)
    assert out[-1] == pytest.approx(-3.0)
    # without anti-windup the integral winds up and the output recovers late
    plain = PositionalPid(**SAT, anti_windup='none')
    assert_allclose(run(plain, E_SAT, [0.0] * 3), [1.5, 1.5, -2.0 + 1.0], rtol=1e-14)


def test_positional_back_calculation_by_hand():
    Tt = 0.5
    ctrl = PositionalPid(**SAT, anti_windup='back_calculation', tracking_time=Tt)
    kp, ki, T0 = SAT['kp'], SAT['ki'], SAT['T0']
    c = T0 / Tt
    i = 0.0
    expected = []
    expected_i = []
    for e in E_SAT:
        i_tent = i + ki * T0 * e
        v = kp * e + i_tent
        u = min(max(v, -5.0), 1.5)
        i = i_tent + c * (u - v)
        expected.append(u)
        expected_i.append(i)
    assert_allclose(expected_i, [0.7, 1.26, 0.26], rtol=1e-13)
    assert_allclose(expected, [1.5, 1.5, -1.74], rtol=1e-13)
    got = []
    for e in E_SAT:
        got.append(ctrl.step(e, 0.0))
    assert_allclose(got, expected, rtol=1e-13)
    assert ctrl.integral == pytest.approx(0.26)
    assert ctrl.state.saturated is False


def test_positional_default_tracking_time_and_integral_clamp():
    pid = PositionalPid(2.0, 10.0, 0.01, T0=0.001)
    assert pid.tracking_time == pytest.approx(math.sqrt(0.2 * 0.005))
    assert PositionalPid(2.0, 10.0, 0.0, T0=0.001).tracking_time == pytest.approx(0.2)
    assert PositionalPid(2.0, 0.0, 0.0, T0=0.001).tracking_time == 0.001
    clamp = PositionalPid(0.0, 10.0, 0.0, T0=0.1, u_min=-10, u_max=10, i_max=1.5,
                          anti_windup='none')
    assert_allclose(run(clamp, [1.0] * 3, [0.0] * 3), [1.0, 1.5, 1.5])
    assert clamp.state.i == 1.5 and not clamp.state.saturated
    # default integral limits are the output limits
    assert (pid.i_min, pid.i_max) == (-1.0, 1.0)


def test_positional_gain_change_is_bumpless():
    kw = {'T0': 0.1, 'u_min': -100.0, 'u_max': 100.0, 'i_min': -100.0, 'i_max': 100.0,
          'derivative_on': 'error'}
    ctrl = PositionalPid(2.0, 10.0, 0.0, **kw)
    run(ctrl, [1.0] * 3, [0.0] * 3)                 # I = 3 * ki T0 e = 3
    ctrl.set_gains(2.0, 100.0, 0.0)
    # the stored integral is the sum of ki e T0: a new ki changes nothing at zero error
    assert ctrl.step(0.0, 0.0) == pytest.approx(3.0)
    # transfer='output': a new kp is absorbed into the integral
    a = PositionalPid(2.0, 10.0, 0.0, **kw)
    assert_allclose(run(a, [1.0] * 2, [0.0] * 2), [3.0, 4.0])
    a.set_gains(4.0, 10.0, 0.0, transfer='output')
    assert a.integral == pytest.approx(2.0 + (2.0 - 4.0) * 1.0)
    assert a.step(1.0, 0.0) == pytest.approx(4.0 + 10.0 * 0.1 * 1.0)
    b = PositionalPid(2.0, 10.0, 0.0, **kw)
    run(b, [1.0] * 2, [0.0] * 2)
    b.set_gains(4.0, 10.0, 0.0)
    assert b.step(1.0, 0.0) == pytest.approx(7.0)   # the P term jumps by (4 - 2) e


def test_positional_equals_velocity_form_without_clamps():
    rng = np.random.default_rng(7)
    kp, ki, kd, T0 = 3.0, 25.0, 0.02, 0.001
    ref = np.r_[0.0, rng.normal(size=300)]
    meas = np.r_[0.0, rng.normal(size=300)]
    pos = PositionalPid(kp, ki, kd, T0=T0, derivative_on='error', anti_windup='none',
                        i_min=-1e12, i_max=1e12, **WIDE)
    inc = IncrementalPid.from_gains(kp, ki, kd, T0, **WIDE)
    assert_allclose(run(pos, ref, meas), run(inc, ref, meas), rtol=1e-9, atol=1e-9)


def test_positional_validation():
    with pytest.raises(ValueError, match='anti_windup'):
        PositionalPid(1, 0, 0, T0=0.001, anti_windup='clamp')
    with pytest.raises(ValueError, match='derivative_on'):
        PositionalPid(1, 0, 0, T0=0.001, derivative_on='reference')
    with pytest.raises(ValueError, match='kp'):
        PositionalPid(math.nan, 0, 0, T0=0.001)
    with pytest.raises(ValueError, match='i_min must be < i_max'):
        PositionalPid(1, 0, 0, T0=0.001, i_min=1.0, i_max=0.0)
    with pytest.raises(ValueError, match='filter_time'):
        PositionalPid(1, 0, 0, T0=0.001, filter_time=-1.0)
    with pytest.raises(ValueError, match='transfer'):
        PositionalPid(1, 0, 0, T0=0.001).set_gains(1, 0, 0, transfer='jump')
    pid = PositionalPid(1, 0, 0, T0=0.001)
    pid.reset(0.4)
    assert pid.step(0.0, 0.0) == pytest.approx(0.4)
