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
The guard and the supervisor (``docs/tuning.md``, supervision).

One test per rejection path and per fall-back, each asserting the reason that reaches
``/diagnostics``; the closed-loop prediction is checked against numpy.roots and
python-control.
"""

import math
import subprocess
import sys

import control
import numpy as np
from numpy.testing import assert_allclose
import pytest

from servo_ident.control.closed_loop import (characteristic_polynomial, closed_loop_poles,
                                             jury_stable, spectral_radius)
from servo_ident.control.design import Design
from servo_ident.control.model import ArxModel
from servo_ident.control.pole_placement import pole_placement
from servo_ident.control.supervision import (blend, Health, step_fraction, Supervisor,
                                             SupervisorConfig)
from servo_ident.estimation.regressor import ArxStructure

T0 = 1e-3
W_H = 2 * math.pi * 59.0
ARX3 = ArxStructure(3, 3, 0)
HEALTHY = Health(excitation=1.0, trace_p=10.0, error_trend=1.0, white=True)
SAFE = Design.from_gains(5.0, 0.0, 0.0, T0, rule='safe')


def cylinder(zeta=0.05, k=0.4, w=W_H):
    """Return the ARX(3) of k w^2 / (s (s^2 + 2 zeta w s + w^2)) at 1 ms (ZOH)."""
    G = control.tf([k * w * w], [1.0, 2.0 * zeta * w, w * w, 0.0])
    Gd = control.c2d(G, T0, 'zoh')
    num = np.array(Gd.num[0][0], dtype=float)
    den = np.array(Gd.den[0][0], dtype=float)
    return ArxModel(np.r_[den[1:], num] / den[0], 3, 3, 0, T0)


def supervisor(**config):
    config.setdefault('trust_cycles', 3)
    config.setdefault('max_rel_change', math.inf)
    return Supervisor(ARX3, T0, SAFE, SupervisorConfig(**config))


def trusted(model=None, **config):
    """Return a supervisor that has accepted the pole-placement design of ``model``."""
    model = model or cylinder()
    sup = supervisor(**config)
    for _ in range(sup.config.trust_cycles):
        d = sup.step(model.theta, HEALTHY)
    assert d.source == 'adapted' and d.accepted
    return sup


# ----------------------------------------------------------------- closed-loop guard

def test_jury_agrees_with_numpy_roots():
    rng = np.random.default_rng(5)
    for _ in range(300):
        roots = rng.uniform(0.2, 1.2, 6) * np.exp(1j * rng.uniform(-np.pi, np.pi, 6))
        poly = np.real(np.poly(np.r_[roots[:3], np.conj(roots[:3])]))
        radius = float(np.max(np.abs(np.roots(poly))))
        for r in (1.0, 0.9):
            if abs(radius - r) > 1e-9:
                assert jury_stable(poly, r) is (radius < r)
    assert jury_stable([1.0, -0.5, 0.0, 0.0])             # roots at the origin are inside
    assert not jury_stable([0.0, 1.0])
    assert not jury_stable([1.0, -1.0])                   # on the circle is not inside
    assert not jury_stable([1.0, math.nan])


def test_prediction_matches_python_control_and_cancels_a_velocity_p():
    model = cylinder()
    des = pole_placement(model)
    G = control.tf(model.bd, model.a, T0)
    C = control.tf(list(des.q), np.convolve([1, -1], des.r), T0)
    oracle = control.feedback(G * C, 1).poles()
    mine = closed_loop_poles(model, des)
    off = mine[np.abs(mine) > 1e-6]
    for p in off:
        assert np.min(np.abs(oracle - p)) < 1e-8
    assert spectral_radius(model, des) == pytest.approx(np.max(np.abs(oracle)), abs=1e-9)
    # a velocity-form P (Q(1) = 0) is the positional P: A + kp B, not a pole at z = 1
    p = characteristic_polynomial(model, SAFE.q, SAFE.r)
    assert_allclose(p[:4], model.a + 5.0 * model.bd, rtol=0, atol=1e-12)
    assert_allclose(p[4:], 0.0, rtol=0, atol=1e-12)
    p_loop = control.feedback(5.0 * G, 1).poles()
    assert spectral_radius(model, SAFE) == pytest.approx(np.max(np.abs(p_loop)), abs=1e-9)


# ----------------------------------------------------------------------- trust / safe

def test_safe_gains_until_n_consecutive_healthy_cycles():
    model = cylinder()
    sup = supervisor(trust_cycles=4)
    reasons = [sup.step(model.theta, HEALTHY).reason for _ in range(3)]
    assert reasons == [f'safe gains: model not trusted yet ({k}/4 healthy cycles)'
                       for k in (1, 2, 3)]
    assert sup.design is SAFE and not sup.trusted
    sick = Health(excitation=0.0, trace_p=10.0)
    d = sup.step(model.theta, sick)                      # breaks the streak
    assert d.source == 'safe' and not d.accepted and 'excitation' in d.reason
    for k in range(3):
        assert sup.step(model.theta, HEALTHY).source == 'safe'
    d = sup.step(model.theta, HEALTHY)
    assert d.source == 'adapted' and d.accepted and d.reason == 'accepted' and sup.trusted
    assert d.design.q == pole_placement(model).q
    assert d.radius == pytest.approx(spectral_radius(model, d.design))
    assert d.integrating is True and d.step_fraction == 1.0
    sup.reset()
    assert sup.design is SAFE and not sup.trusted


@pytest.mark.parametrize('health,config,text', [
    (Health(excitation=1e-9, trace_p=1.0), {'excitation_min': 1e-6},
     'estimator unhealthy: excitation 1e-09 <= 1e-06'),
    (Health(excitation=math.nan, trace_p=1.0), {}, 'estimator unhealthy: excitation nan <= 0'),
    (Health(excitation=1.0, trace_p=5e6), {'trace_max': 1e6},
     'estimator unhealthy: trace(P) 5e+06 > 1e+06'),
    (Health(excitation=1.0, trace_p=1.0, error_trend=4.0), {},
     'estimator unhealthy: prediction error growing (trend 4 > 3)'),
    (Health(excitation=1.0, trace_p=1.0, white=False), {'require_white': True},
     'estimator unhealthy: residuals not white'),
    (None, {}, 'estimator unhealthy: no health record'),
])
def test_unhealthy_estimator_holds_the_last_good_gains(health, config, text):
    model = cylinder()
    sup = trusted(model, **config)
    good = sup.design
    d = sup.step(model.theta, health)
    assert d.reason == f'rejected: {text}'
    assert d.design is good and d.source == 'held' and not d.accepted
    # the white verdict only counts when asked for
    assert supervisor().step(model.theta, Health(1.0, 1.0, white=False)).reason.startswith(
        'safe gains')


def test_missing_and_non_finite_theta():
    model = cylinder()
    sup = trusted(model)
    good = sup.design
    d = sup.step(None, HEALTHY)                         # the identifier stopped
    assert d.reason == 'rejected: no model yet' and d.design is good and d.source == 'held'
    bad = model.theta.copy()
    bad[1] = math.nan
    d = sup.step(bad, HEALTHY)
    assert d.reason.startswith('rejected: unusable theta: theta must be finite')
    assert d.design is good
    d = sup.step(model.theta[:5], HEALTHY)
    assert 'theta must have na + nb = 6 elements' in d.reason
    assert math.isnan(d.radius)


# ---------------------------------------------------------------------- model checks

def test_sign_flip_against_the_trusted_model_and_the_configured_sign():
    model = cylinder()
    sup = trusted(model)
    flipped = np.r_[model.theta[:3], -model.theta[3:]]
    d = sup.step(flipped, HEALTHY)
    assert d.reason.startswith('rejected: sign flip: B(1) = -')
    assert d.reason.endswith('the trusted model has positive gain')
    assert d.source == 'held'
    # a configured sign is checked before any model is trusted
    pinned = supervisor(gain_sign=-1)
    d = pinned.step(model.theta, HEALTHY)
    assert d.reason.startswith('rejected: sign flip') and d.source == 'safe'
    assert supervisor(gain_sign=1).step(model.theta, HEALTHY).reason.startswith('safe gains')


def test_zero_gain_and_common_factor_models():
    sup = trusted()
    model = cylinder()
    zero = np.r_[model.theta[:3], 1e-5, -2e-5, 1e-5 + 1e-12]
    assert sup.step(zero, HEALTHY).reason.startswith('rejected: zero steady-state gain: B(1)')
    # A with poles 1, 0.9 +- 0.3j; B with the zeros 0.9 +- 0.3j shifted by 1e-3
    a = np.real(np.poly([1.0, 0.9 + 0.3j, 0.9 - 0.3j]))
    z = 0.9 + 0.3j + 1e-3
    b = 1e-4 * np.array([1.0, -2 * z.real, abs(z) ** 2])
    nearly = ArxModel(np.r_[a[1:], b], 3, 3, 0, T0)
    assert nearly.common_factor_distance() < 1e-2
    sup4 = Supervisor(ARX3, T0, SAFE, SupervisorConfig(trust_cycles=1))
    d = sup4.step(nearly.theta, HEALTHY)
    assert d.reason.startswith('rejected: common factor: a pole and a zero of the model are')
    assert d.source == 'safe'


def test_integrating_expectation():
    model = cylinder()
    sup = supervisor(integrating=False)
    d = sup.step(model.theta, HEALTHY)
    assert d.reason.startswith('rejected: integrating model (|A(1)/A~(1)| = ')
    a = np.poly([0.8, 0.5, 0.2])                         # stable; zeros at -0.5 and -0.9
    stable = ArxModel(np.r_[a[1:], 0.01 * np.array([1.0, 1.4, 0.45])], 3, 3, 0, T0)
    d = supervisor(integrating=True).step(stable.theta, HEALTHY)
    assert d.reason.startswith('rejected: not integrating') and d.integrating is False
    assert supervisor(integrating=True).step(model.theta, HEALTHY).integrating is True


# ---------------------------------------------------------------- candidates and guard

def test_rule_refusal_is_a_rejection_with_the_rules_reason():
    model = cylinder()
    sup = trusted(model)
    good = sup.design
    sup.set_rule('dahlin', time_constant=0.05)
    d = sup.step(model.theta, HEALTHY)
    assert d.reason.startswith('rejected: dahlin: integrating model')
    assert d.design is good and d.source == 'held' and d.candidate is None
    with pytest.raises(ValueError, match='does not take omega'):
        sup.set_rule('simc', omega=3.0)
    assert sup.config.rule == 'dahlin'                   # unchanged by the refused change


def test_candidate_outside_the_radius_is_rejected():
    model = cylinder()
    # PID structure at 10 Hz: the pole the four placed ones leave free is unstable
    sup = supervisor(targets={'structure': 'pid', 'omega': 2 * math.pi * 10.0}, trust_cycles=1)
    d = sup.step(model.theta, HEALTHY)
    assert d.reason.startswith('rejected: pole_placement candidate predicted closed-loop pole '
                               'radius 1.01')
    assert d.reason.endswith('> 0.999')
    assert d.source == 'safe' and d.candidate is not None
    # a stable but too slow design against a tighter radius
    slow = supervisor(targets={'omega': 2 * math.pi * 0.1}, trust_cycles=1)
    assert slow.step(model.theta, HEALTHY).reason.startswith(
        'rejected: pole_placement candidate predicted closed-loop pole radius 0.9994')
    zn = supervisor(rule='ziegler_nichols', radius=0.99, trust_cycles=1)
    assert 'radius 0.995' in zn.step(model.theta, HEALTHY).reason


def test_fall_back_to_safe_gains_when_the_held_ones_are_predicted_unstable():
    model = cylinder()
    sup = trusted(model)
    held = sup.design
    louder = cylinder(k=4.0)                              # ten times the valve gain
    assert spectral_radius(louder, held) > 1.0
    assert spectral_radius(louder, SAFE) < 0.999
    sup.set_rule('dahlin')                                # refuses: no new candidate
    d = sup.step(louder.theta, HEALTHY)
    assert d.reason.startswith('rejected: dahlin: integrating model')
    assert (f'held gains predicted outside the radius ({spectral_radius(louder, held):.4f})'
            in d.reason)
    assert d.reason.endswith('falling back to the safe gains')
    assert d.design is SAFE and d.source == 'safe'
    assert d.radius == pytest.approx(spectral_radius(louder, SAFE))
    # back on the default rule the louder plant gets its own design
    sup.set_rule('pole_placement')
    d = sup.step(louder.theta, HEALTHY)
    assert d.accepted and d.design.q == pole_placement(louder).q


def test_held_gains_stay_when_the_safe_ones_are_no_better():
    model = cylinder()
    sup = trusted(model)
    held = sup.design
    much_louder = cylinder(k=16.0)
    assert spectral_radius(much_louder, SAFE) > 1.0
    sup.set_rule('dahlin')
    d = sup.step(much_louder.theta, HEALTHY)
    assert 'and the safe gains too' in d.reason and d.design is held


# ------------------------------------------------------------------------ rate limit

def test_step_fraction_and_blend_by_hand():
    a = Design.from_gains(2.0, 40.0, 0.004, T0)          # delta = [0.04, 2, 4]
    b = Design.from_gains(2.5, 60.0, 0.005, T0)          # delta = [0.06, 2.5, 5]
    g_a = np.array([40.0 * T0, 2.0, 0.004 / T0])
    g_b = np.array([60.0 * T0, 2.5, 0.005 / T0])
    rel = np.linalg.norm(g_b - g_a) / np.linalg.norm(g_a)
    assert step_fraction(a, b, 0.05) == pytest.approx(0.05 / rel, rel=1e-12)
    assert step_fraction(a, b, 1.0) == 1.0 and step_fraction(a, b, math.inf) == 1.0
    half = blend(a, b, 0.5)
    assert_allclose(half.gains, (2.25, 50.0, 0.0045), rtol=1e-9)
    # R~ changes count on their own: (1) -> (1, 0.5) is a relative change of 0.5
    g = Design('x', a.q, (1.0, 0.5), T0)
    assert step_fraction(a, g, 0.1) == pytest.approx(0.1 / 0.5)
    assert blend(a, g, 0.2).r == (1.0, 0.1)


def test_rate_limited_gain_change_converges_to_the_candidate():
    m1 = cylinder()
    sup = trusted(m1, max_rel_change=math.inf)
    sup.configure(max_rel_change=0.05)
    m2 = cylinder(k=0.4 * math.sqrt(0.4))                 # supply 10 -> 4 MPa (docs/plant.md)
    target = pole_placement(m2)
    before = sup.design
    d = sup.step(m2.theta, HEALTHY)
    assert d.accepted and d.source == 'adapted' and 0.0 < d.step_fraction < 1.0
    assert d.reason == f'accepted: rate-limited to {100 * d.step_fraction:.3g} % of the step'
    expected = blend(before, target, d.step_fraction)
    assert_allclose(d.design.q, expected.q, rtol=1e-12)
    assert_allclose(d.design.r, expected.r, rtol=1e-12)
    g0, g1 = np.asarray(before.delta), np.asarray(d.design.delta)
    assert np.linalg.norm(g1 - g0) / np.linalg.norm(g0) == pytest.approx(0.05, rel=1e-9)
    assert d.radius <= 0.999 and d.candidate.q == target.q
    for _ in range(60):
        d = sup.step(m2.theta, HEALTHY)
    assert d.reason == 'accepted' and d.design.q == target.q


def test_full_step_when_the_rate_limited_one_is_predicted_unstable():
    # from the velocity-form P to the pole-placement controller the small first step has a
    # barely-integrating loop outside the radius; the candidate itself is fine
    model = cylinder()
    sup = supervisor(max_rel_change=0.05, trust_cycles=1)
    d = sup.step(model.theta, HEALTHY)
    assert d.reason.startswith('accepted: full step, the rate-limited one (')
    assert d.reason.endswith('is predicted outside the radius (1.0000)')
    assert d.design.q == pole_placement(model).q and d.step_fraction == 1.0


# ----------------------------------------------------------------------- validation

@pytest.mark.parametrize('kwargs,text', [
    ({'radius': 1.0}, 'radius'),
    ({'trust_cycles': 0}, 'trust_cycles'),
    ({'max_rel_change': 0.0}, 'max_rel_change'),
    ({'gain_sign': 2}, 'gain_sign'),
    ({'rule': 'lqr'}, 'unknown rule'),
    ({'targets': {'tau_c': 0.1}}, 'does not take tau_c'),
    ({'trace_max': -1.0}, 'trace_max'),
    ({'integrating': 'yes'}, 'integrating'),
])
def test_config_validation(kwargs, text):
    with pytest.raises(ValueError, match=text):
        SupervisorConfig(**kwargs)


def test_supervisor_validation():
    with pytest.raises(ValueError, match='T0'):
        Supervisor(ARX3, 2e-3, SAFE)
    with pytest.raises(ValueError, match='ArxStructure'):
        Supervisor((3, 3, 0), T0, SAFE)
    with pytest.raises(ValueError, match='safe must be a Design'):
        Supervisor(ARX3, T0, (5.0, 0.0, 0.0))
    sup = supervisor()
    with pytest.raises(ValueError, match='radius'):
        sup.configure(radius=2.0)
    assert sup.config.radius == 0.999
    # new safe gains run at once while the safe gains run, and are validated
    softer = Design.from_gains(2.0, 0.0, 0.0, T0, rule='safe')
    sup.safe = softer
    assert sup.design is softer
    with pytest.raises(ValueError, match='T0'):
        sup.safe = Design.from_gains(2.0, 0.0, 0.0, 2e-3)
    held = trusted()
    good = held.design
    held.safe = softer
    assert held.design is good and held.safe is softer


def test_control_library_imports_neither_ros_nor_python_control():
    # the per-cycle path must not reach python-control (ms per call) or ROS (docs/tuning.md)
    code = ('import sys, servo_ident.control; '
            'print(sorted(m for m in sys.modules if m.split(".")[0] in '
            '("rclpy", "control", "std_msgs", "matplotlib")))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == '[]'
