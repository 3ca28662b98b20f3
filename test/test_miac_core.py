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
MiacCore on a fake clock: stamps and positions fed directly, no ROS.

Oracles: the positional PID sum written out, a clamped velocity-form PI written out, the
backward-difference expansion of Q by numpy polynomials, numpy roots of the closed-loop
characteristic polynomial, python-control's discretisation of the cylinder, and the same
closed loop run under different orders of estimates and samples.
"""

import dataclasses
import math
from pathlib import Path

import control
import numpy as np
from numpy.polynomial import polynomial as P
import pytest

from servo_ident.estimation.regressor import ArxStructure
from servo_ident.loop.estimate import ModelEstimate
from servo_ident.loop.miac import MiacCore, MODEL_LAG
from servo_ident.signals import Sine
import yaml

ROOT = Path(__file__).resolve().parents[1]
T0 = 1e-3
MS = 1_000_000
W_H = 2 * math.pi * 59.0


def config(**overrides):
    """Return the shipped config/miac.yaml values with ``overrides``."""
    cfg = yaml.safe_load(open(ROOT / 'config' / 'miac.yaml'))['miac']['ros__parameters']
    cfg.update(sync='realtime', dither='none', sample_time=0.001)  # (the file: 62.5 Hz)
    cfg.update(overrides)
    return cfg


def cylinder_theta(k=0.36, zeta=0.05, w=W_H):
    """Return the ARX(3) theta of k w^2 / (s (s^2 + 2 zeta w s + w^2)) at 1 ms (ZOH)."""
    gd = control.c2d(control.tf([k * w * w], [1.0, 2.0 * zeta * w, w * w, 0.0]), T0, 'zoh')
    num = np.array(gd.num[0][0], dtype=float)
    den = np.array(gd.den[0][0], dtype=float)
    return np.r_[den[1:], num] / den[0]


def estimate(stamp_ns, theta, na=3, nb=3, delay=0, **health):
    """Return a healthy ModelEstimate of ``theta`` unless ``health`` says otherwise."""
    fields = {'trace_p': 1.0, 'excitation': 1.0, 'white_fraction': 1.0, 'error_trend': 1.0}
    fields.update(health)
    return ModelEstimate(stamp_ns=stamp_ns, na=na, nb=nb, delay=delay,
                         theta=np.asarray(theta, dtype=float), **fields)


def closed_loop_radius(theta, na, nb, delay, q, r):
    """Largest |root| of A (1 - z^-1) R~ + z^-(1+d) B Q (a Q(1) = 0 root at 1 dropped)."""
    a = np.r_[1.0, theta[:na]]
    b = np.r_[np.zeros(1 + delay), theta[na:na + nb]]   # b1 multiplies z^-1
    lhs = P.polymul(P.polymul(a, [1.0, -1.0]), r)
    rhs = P.polymul(b, q)
    n = max(len(lhs), len(rhs))
    char = np.pad(lhs, (0, n - len(lhs))) + np.pad(rhs, (0, n - len(rhs)))
    roots = np.roots(char)          # ascending in z^-1 = descending in z
    if abs(sum(q)) < 1e-12:         # no integral action: the constant offset mode
        roots = np.delete(roots, np.argmin(np.abs(roots - 1.0)))
    return float(np.max(np.abs(roots)))


def backward_differences(q, n):
    """Return d with Q(z^-1) = sum_i d_i (1 - z^-1)^i, by substituting z^-1 = 1 - x."""
    acc = np.zeros(n)
    for j, qj in enumerate(q):
        term = P.polypow([1.0, -1.0], j) * qj      # (1 - x)^j
        acc[:len(term)] += term
    return acc


def without_cost(rec):
    """Return a record's fields except the measured cost."""
    return dataclasses.replace(rec, cost_us=0.0)


def test_safe_gains_command_is_the_positional_pid_sum():
    kp, ki, kd = 7.0, 30.0, 0.002
    core = MiacCore(config(safe_kp=kp, safe_ki=ki, safe_kd=kd))
    ref = Sine(amplitude=0.03, frequency=0.5, offset=0.1)
    rng = np.random.default_rng(1)
    ys = 0.1 + 0.002 * rng.standard_normal(200)
    es, got = [], []
    for k, y in enumerate(ys):
        rec = core.step(k * MS, float(y))
        es.append(ref(k * T0) - y)
        e = np.array(es)
        want = kp * e[-1] + ki * T0 * e.sum() + kd * (e[-1] - (e[-2] if k else 0.0)) / T0
        got.append((rec.command, want))
        assert rec.r == pytest.approx(ref(k * T0), abs=1e-15)
        assert rec.e == pytest.approx(rec.r - y, abs=1e-15)
        assert (rec.kp, rec.ki, rec.kd) == pytest.approx((kp, ki, kd))
        assert rec.source == 'safe' and not rec.saturated
    got = np.array(got)
    assert np.max(np.abs(got[:, 1])) < 0.9           # never saturated: the sum holds
    np.testing.assert_allclose(got[:, 0], got[:, 1], rtol=0, atol=1e-12)
    assert core.n_cycles == 200 and core.n_saturated == 0


def test_saturation_clamps_and_the_integrator_does_not_wind_up():
    kp, ki = 5.0, 500.0
    core = MiacCore(config(safe_kp=kp, safe_ki=ki, safe_kd=0.0, reference_shape='step',
                           reference_offset=0.1, reference_amplitude=0.0, u_min=-0.5,
                           u_max=0.8))
    ys = [0.05] * 300 + [0.1005] * 50        # e = 0.05 for 0.3 s, then -0.0005
    q0, q1 = kp + ki * T0, -kp
    u, e_prev, integral, saturated = 0.0, 0.0, 0.0, 0
    for k, y in enumerate(ys):
        rec = core.step(k * MS, y)
        e = 0.1 - y
        u = min(0.8, max(-0.5, u + q0 * e + q1 * e_prev))   # the applied output's history
        integral += ki * T0 * e
        e_prev = e
        saturated += u >= 0.8 or u <= -0.5
        assert rec.command == pytest.approx(u, abs=1e-12), k
        assert rec.saturated == (u >= 0.8 or u <= -0.5)
        if k == 300:
            # off the limit as soon as the error changed sign; a positional PI without
            # anti-windup would stay pinned: its integral is far beyond the limit
            assert -0.5 < rec.command < 0.8
            assert kp * e + integral > 5.0
    assert 250 < core.n_saturated == saturated < 300


def test_dither_is_added_after_the_pid_and_the_sum_clamped():
    core = MiacCore(config(safe_kp=1000.0, dither='prbs', dither_amplitude=0.05,
                           dither_clock=0.002, seed=3))
    r0 = MiacCore(config(safe_kp=1000.0))
    for k, y in enumerate([0.1, 0.0, 0.3]):
        rec, plain = core.step(k * MS, y), r0.step(k * MS, y)
        assert rec.command == pytest.approx(min(1.0, max(-1.0, plain.command + rec.dither)))
        assert abs(rec.dither) == pytest.approx(0.05)


def test_rate_limit_bounds_the_relative_change_of_the_gains_per_cycle():
    theta = cylinder_theta()
    core = MiacCore(config(gain_filter_tau=0.0, trust_cycles=1, max_rel_change=0.05))
    designs, reasons = [core.design], []
    for k in range(400):
        core.offer_model(estimate(k * MS, theta))
        core.step(k * MS, 0.1)
        designs.append(core.design)
        reasons.append(core.last_reason)
    final = core.supervisor.last_decision.candidate
    steps = full = 0
    for old, new, reason in zip(designs, designs[1:], reasons):
        if new is old:
            continue
        if 'full step' in reason:      # the shortened step was predicted unstable
            full += 1
            assert closed_loop_radius(theta, 3, 3, 0, new.q, new.r) < 0.999
            continue
        steps += 1
        n = max(len(old.q), len(new.q))
        d0, d1 = backward_differences(old.q, n), backward_differences(new.q, n)
        assert np.linalg.norm(d1 - d0) <= 0.05 * np.linalg.norm(d0) * (1 + 1e-9)
        m = max(len(old.r), len(new.r))
        r0, r1 = np.pad(old.r, (0, m - len(old.r))), np.pad(new.r, (0, m - len(new.r)))
        assert np.linalg.norm(r1 - r0) <= 0.05 * np.linalg.norm(r0) * (1 + 1e-9)
    assert steps > 10 and full <= 1                    # the limit was active, many cycles
    assert core.design.q == pytest.approx(final.q, rel=1e-9)   # and the candidate reached
    assert core.last_reason == 'accepted'


def test_non_finite_and_malformed_estimates_are_counted_and_change_nothing():
    theta = cylinder_theta()
    clean = MiacCore(config(trust_cycles=2, max_rel_change=0.0))
    dirty = MiacCore(config(trust_cycles=2, max_rel_change=0.0))
    bad_theta = theta.copy()
    bad_theta[4] = math.nan
    garbage = [estimate(0, bad_theta), estimate(0, np.r_[theta[:5], math.inf]),
               estimate(0, theta[:5]), estimate(0, theta, na=0, nb=6),
               estimate(0, theta, delay=-1), estimate(0, theta, delay=200),
               estimate(0.5, theta), estimate(0, theta, na=True, nb=5), 'theta']
    for k in range(30):
        for core in (clean, dirty):
            if k % 3 == 0:
                core.offer_model(estimate(k * MS, theta + 1e-6 * k))
        if k > 10:
            for g in garbage:
                assert dirty.offer_model(dataclasses.replace(g, stamp_ns=k * MS + 1)
                                         if isinstance(g, ModelEstimate)
                                         and isinstance(g.stamp_ns, int) else g)
        a, b = clean.step(k * MS, 0.1), dirty.step(k * MS, 0.1)
        assert without_cost(a) == without_cost(b)
        assert clean.design == dirty.design
    assert dirty.n_model_nonfinite == 2 * 19
    assert dirty.n_model_malformed == 7 * 19
    assert dirty.n_models == clean.n_models == 10
    assert 'rejected: ' in dirty.last_rejection
    assert clean.n_model_nonfinite == clean.n_model_malformed == 0


def test_a_structure_change_is_followed_and_the_running_gains_stay():
    theta = cylinder_theta()
    core = MiacCore(config(gain_filter_tau=0.0, trust_cycles=1, max_rel_change=0.05))
    for k in range(200):
        core.offer_model(estimate(k * MS, theta))
        core.step(k * MS, 0.1)
    before = core.design
    assert core.source == 'adapted'
    note = core.offer_model(estimate(200 * MS, theta, delay=1))
    assert 'ARX(3,3,0) -> ARX(3,3,1)' in note
    assert core.supervisor.structure == ArxStructure(3, 3, 0)   # not before its cycle
    rec = core.step(200 * MS, 0.1)
    assert (rec.kp, rec.ki, rec.kd) == pytest.approx(before.gains)   # this command: old
    assert core.supervisor.structure == ArxStructure(3, 3, 1)
    assert core.n_structure_changes == 1 and 'followed' in core.last_structure_change
    assert core.design.rule == 'pole_placement'          # no fall-back to the safe gains
    for k in range(201, 600):
        core.offer_model(estimate(k * MS, theta, delay=1))
        core.step(k * MS, 0.1)
    d = core.design
    assert core.last_reason == 'accepted' and d.q != before.q
    assert closed_loop_radius(theta, 3, 3, 1, d.q, d.r) < 0.999
    # refused when following is off: counted, the structure and the gains untouched
    strict = MiacCore(config(gain_filter_tau=0.0, trust_cycles=1, follow_structure=False))
    strict.offer_model(estimate(0, theta))
    strict.step(0, 0.1)
    reason = strict.offer_model(estimate(MS, theta[[0, 1, 3, 4]], na=2, nb=2))
    assert 'follow_structure false' in reason and strict.n_model_malformed == 1
    strict.step(MS, 0.1)
    assert strict.supervisor.structure == ArxStructure(3, 3, 0)


def _lockstep_run(order, seed=0, n=160, first_published=1):
    """
    Run the core in lockstep with a discrete cylinder and a stand-in identifier.

    The estimate of sample j exists once sample j's command is out; ``order`` says when
    the existing ones are offered (lazy: only when a sample waits).
    """
    core = MiacCore(config(sync='lockstep', trust_cycles=5, max_rel_change=0.2,
                           dither='prbs', dither_amplitude=0.02, dither_clock=0.003))
    rng = np.random.default_rng(seed)
    theta = cylinder_theta()
    a, b = theta[:3], theta[3:]
    ys, us = [0.1, 0.1, 0.1], [0.0, 0.0, 0.0]
    ready, records, waits = [], [], 0

    def offer(count):
        for _ in range(count):
            if ready:
                core.offer_model(ready.pop(0))

    for k in range(n):
        stamp = k * MS
        if order == 'eager':
            offer(len(ready))
        elif order == 'random':
            offer(int(rng.integers(0, len(ready) + 1)))
        while core.waiting_for_model(stamp):      # the node holds the sample
            waits += 1
            assert ready, f'sample {k} waits for an estimate that cannot exist yet'
            offer(1)
        rec = core.step(stamp, ys[-1])
        records.append(rec)
        us.append(rec.command)
        if k >= first_published:                 # the identifier's update for sample k
            ready.append(estimate(stamp, theta * (1 + 2e-4 * math.sin(0.3 * k)),
                                  white_fraction=math.nan))
        y = -a @ np.array(ys[:-4:-1]) + b @ np.array(us[:-4:-1])
        ys.append(float(y))
    offer(len(ready))                 # all in: the last deferred redesign runs in this step
    records.append(core.step(n * MS, ys[-1]))
    return core, records, waits


def test_lockstep_uses_the_estimate_of_sample_k_minus_2_whatever_the_order():
    core, base, waits = _lockstep_run('lazy')
    assert waits > 100 and core.first_model_sample == 3
    for k, rec in enumerate(base):
        want = (k - MODEL_LAG) * MS if k >= core.first_model_sample + MODEL_LAG else -1
        assert rec.model_stamp_ns == want, k
    assert core.n_accepted > 50 and core.n_model_missing == 0
    assert any(r.source == 'adapted' for r in base)
    for order, seed in (('eager', 0), ('random', 1), ('random', 2), ('random', 3)):
        other, records, _ = _lockstep_run(order, seed)
        assert [without_cost(r) for r in records] == [without_cost(r) for r in base], order
        assert other.counters() == core.counters()
        assert other.design == core.design


def test_lockstep_waits_for_a_late_first_estimate_and_ignores_early_ones():
    _, base, _ = _lockstep_run('lazy', first_published=3)
    _, early, _ = _lockstep_run('eager', first_published=0)
    assert [without_cost(r) for r in early] == [without_cost(r) for r in base]
    core = MiacCore(config(sync='lockstep'))
    for k in range(core.first_model_sample + MODEL_LAG):
        assert not core.waiting_for_model(k * MS)
        core.step(k * MS, 0.1)
    stamp = (core.first_model_sample + MODEL_LAG) * MS
    assert core.waiting_for_model(stamp)
    core.offer_model(estimate((core.first_model_sample - 1) * MS, cylinder_theta()))
    assert core.waiting_for_model(stamp)             # older than the one it waits for
    core.offer_model(estimate(core.first_model_sample * MS, cylinder_theta()))
    assert not core.waiting_for_model(stamp)
    assert not MiacCore(config()).waiting_for_model(0)    # realtime never waits
    frozen = MiacCore(config(sync='lockstep', tuning='model',
                             model_theta=cylinder_theta().tolist()))
    waits = []                 # frozen gains wait too: the radius they report is reproducible
    for k in range(20):
        waits.append(frozen.waiting_for_model(k * MS))
        frozen.step(k * MS, 0.1)
    first = frozen.first_model_sample + MODEL_LAG
    assert waits == [False] * first + [True] * (20 - first)


def test_gains_predicted_unstable_with_their_model_are_never_applied():
    theta = cylinder_theta()
    hot = cylinder_theta(k=0.36 * 40.0)          # the plant gain 40 times the nominal one
    core = MiacCore(config(trust_cycles=1, max_rel_change=0.05, safe_kp=2.0))
    changes, refused, fallbacks = 0, 0, 0
    for k in range(900):
        if k == 300:       # a rule whose candidates for this plant are all unstable
            assert core.reconfigure({'rule': 'simc', 'simc_tau_c': 0.002}) is None
        th = hot if 500 <= k < 700 else theta
        before = core.design
        core.offer_model(estimate(k * MS, th))
        core.step(k * MS, 0.1)
        d, decision = core.design, core.supervisor.last_decision
        cand = decision.candidate
        if cand is not None and not decision.accepted:
            refused += 1                    # the oracle agrees the candidate was unstable
            assert closed_loop_radius(th, 3, 3, 0, cand.q, cand.r) > 0.999
        if d is not before:                 # a controller newly applied: stable by the oracle
            changes += 1
            assert closed_loop_radius(th, 3, 3, 0, d.q, d.r) < 0.999, (k, core.last_reason)
            fallbacks += d is core.supervisor.safe
    assert changes > 20 and refused == 600 and fallbacks == 1
    assert core.n_unstable_applied == 0
    # the adapted gains of the first phase, held since, were predicted unstable with the hot
    # plant: the safe ones took over (a hold would have kept an unstable loop)
    assert closed_loop_radius(hot, 3, 3, 0, *_qr(core.supervisor.safe)) < 0.999
    assert 'falling back to the safe gains' in core.last_rejection or core.source == 'safe'


def _qr(d):
    return d.q, d.r


def test_health_comes_from_the_estimate():
    theta = cylinder_theta()
    core = MiacCore(config(gain_filter_tau=0.0, trust_cycles=1, require_white=True, white_min=0.9,
                           excitation_min=0.5, max_rel_change=0.0))
    for k, (wf, exc, words) in enumerate([(0.5, 1.0, 'residuals not white'),
                                          (1.0, 0.1, 'excitation'),
                                          (math.nan, 1.0, 'accepted')]):
        core.offer_model(estimate(k * MS, theta, white_fraction=wf, excitation=exc))
        core.step(k * MS, 0.1)
        assert words in core.last_reason
    off = MiacCore(config(gain_filter_tau=0.0, trust_cycles=1, use_health=False,
                          max_rel_change=0.0))
    off.offer_model(estimate(0, theta, excitation=math.nan, trace_p=math.inf))
    off.step(0, 0.1)
    assert off.last_reason == 'accepted'


def test_a_silent_identifier_holds_the_gains_on_sample_time():
    theta = cylinder_theta()
    core = MiacCore(config(gain_filter_tau=0.0, trust_cycles=1, max_rel_change=0.0,
                           theta_timeout=0.01))
    core.offer_model(estimate(0, theta))
    for k in range(11):
        core.step(k * MS, 0.1)
    good = core.design
    assert core.last_reason == 'accepted'
    core.step(11 * MS, 0.1)                          # 11 ms after the estimate's sample
    assert 'identifier silent' in core.last_reason and core.source == 'held'
    assert core.design is good


def test_reconfigure_validates_and_applies():
    theta = cylinder_theta()
    core = MiacCore(config(trust_cycles=1, max_rel_change=0.0))
    core.offer_model(estimate(0, theta))
    core.step(0, 0.1)
    before = core.config
    assert 'out of range' not in (core.reconfigure({'u_min': 0.5, 'u_max': 0.2}) or '')
    assert 'must be < u_max' in core.reconfigure({'u_min': 0.5, 'u_max': 0.2})
    assert 'cannot change at run time' in core.reconfigure({'na': 2})
    reason = core.reconfigure({'tuning': 'manual', 'kp': 5000.0})
    assert 'predicts closed-loop pole radius' in reason
    assert core.config == before
    assert core.reconfigure({'tuning': 'manual', 'kp': 50.0, 'ki': 100.0}) is None
    assert core.design.gains == pytest.approx((50.0, 100.0, 0.0)) and core.source == 'manual'
    rec = core.step(MS, 0.1)
    assert (rec.kp, rec.ki) == pytest.approx((50.0, 100.0))
    assert core.radius == pytest.approx(closed_loop_radius(
        theta, 3, 3, 0, core.design.q, core.design.r), rel=1e-9)


def _coefficients(d, nq, nr):
    """Return the q and r coefficients of a design, zero-padded to ``nq`` and ``nr``."""
    return np.r_[np.pad(d.q, (0, nq - len(d.q))), np.pad(d.r, (0, nr - len(d.r)))]


def test_gain_filter_step_response_is_one_minus_exp_of_the_sample_times():
    theta = cylinder_theta()
    tau = 0.02
    core = MiacCore(config(trust_cycles=1, max_rel_change=0.0, gain_filter_tau=tau,
                           plausibility_window=0))
    safe = core.design
    designs, reasons = [], []
    for k in range(200):
        core.offer_model(estimate(k * MS, theta))
        core.step(k * MS, 0.1)
        designs.append(core.design)
        reasons.append(core.last_reason)
    first = next(i for i, r in enumerate(reasons) if r.startswith('accepted'))
    final = core.supervisor.last_decision.candidate      # the same candidate every cycle
    nq, nr = max(len(safe.q), len(final.q)), max(len(safe.r), len(final.r))
    c0, c1 = _coefficients(safe, nq, nr), _coefficients(final, nq, nr)
    moving = np.abs(c1 - c0) > 1e-9 * np.abs(c1).max()
    for n, d in enumerate(designs[first:], start=1):
        assert reasons[first + n - 1].startswith('accepted: filtered')
        progress = (_coefficients(d, nq, nr) - c0)[moving] / (c1 - c0)[moving]
        np.testing.assert_allclose(progress, 1.0 - math.exp(-n * T0 / tau), rtol=1e-9)
        assert closed_loop_radius(theta, 3, 3, 0, d.q, d.r) <= 0.999
    assert core.design.gains[0] == pytest.approx(final.gains[0], rel=1e-3)


def test_filtered_gains_are_guarded_with_the_model_in_force():
    """A plant-gain jump puts the slowly filtered gains outside: the guard takes over."""
    low, high = cylinder_theta(k=0.36), cylinder_theta(k=4.0)
    core = MiacCore(config(trust_cycles=1, max_rel_change=0.0, gain_filter_tau=0.05,
                           plausibility_window=0))
    full = 0
    for k in range(1200):
        theta = low if k < 600 else high
        core.offer_model(estimate(k * MS, theta))
        core.step(k * MS, 0.1)
        d = core.design
        if core.source == 'adapted':
            assert closed_loop_radius(theta, 3, 3, 0, d.q, d.r) <= 0.999
        full += 'full step' in core.last_reason
    assert full >= 1                                   # the filtered path was refused
    assert core.n_unstable_applied == 0
    old = MiacCore(config(trust_cycles=1, max_rel_change=0.0, plausibility_window=0))
    for k in range(600):                               # the low-gain design ...
        old.offer_model(estimate(k * MS, low))
        old.step(k * MS, 0.1)
    d = old.design                                     # ... is unstable on the high gain
    assert closed_loop_radius(high, 3, 3, 0, d.q, d.r) > 1.0


def _run_observed(core, theta, n, start, error):
    """Step ``core`` ``n`` cycles from ``start`` with the position ``r(t) - error(k)``."""
    ref = Sine(amplitude=0.03, frequency=0.5, offset=0.1)
    for k in range(start, start + n):
        core.offer_model(estimate(k * MS, theta))
        core.step(k * MS, ref(k * T0) - error(k))


def test_a_model_predicting_the_observed_stable_loop_unstable_is_refused():
    good, wild = cylinder_theta(k=0.36), cylinder_theta(k=4.0)
    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 1e-5, 4000)
    core = MiacCore(config(trust_cycles=1, max_rel_change=0.0, plausibility_window=200))
    _run_observed(core, good, 600, 0, lambda k: noise[k])
    running = core.design
    assert core.observed_stable()
    assert closed_loop_radius(wild, 3, 3, 0, running.q, running.r) > 1.0
    _run_observed(core, wild, 50, 600, lambda k: noise[k])
    assert core.n_implausible == 50
    assert core.design is running and core.source == 'held'
    assert core.last_rejection.startswith('rejected: implausible model: it predicts the '
                                          'running gains unstable')
    key = 'rejected: implausible model: it predicts the running gains unstable (radius # ' \
          '> #) while the loop is observed stable'
    assert core.rejections[key] == 50
    assert core.counters()['implausible_models'] == 50
    # a growing error: not observed stable, the supervisor decides with the model
    _run_observed(core, wild, 200, 650, lambda k: noise[k] * 10.0 ** ((k - 650) / 50))
    assert not core.observed_stable()
    assert core.n_implausible < 50 + 200
    assert core.design is not running and core.last_reason.startswith('accepted')
    d = core.design
    assert closed_loop_radius(wild, 3, 3, 0, d.q, d.r) <= 0.999


def test_the_plausibility_check_needs_a_full_window_and_can_be_off():
    good, wild = cylinder_theta(k=0.36), cylinder_theta(k=4.0)
    for window, refused in ((0, 0), (5000, 0), (200, 10)):
        core = MiacCore(config(trust_cycles=1, max_rel_change=0.0,
                               plausibility_window=window))
        _run_observed(core, good, 600, 0, lambda k: 0.0)
        _run_observed(core, wild, 10, 600, lambda k: 0.0)
        assert core.n_implausible == refused
    saturating = MiacCore(config(trust_cycles=1, max_rel_change=0.0, plausibility_window=200,
                                 u_min=-1e-6, u_max=1e-6))
    _run_observed(saturating, good, 600, 0, lambda k: 1e-3)
    assert not saturating.observed_stable()


def test_the_covariance_gate_holds_while_trace_p_is_above_its_recent_minimum():
    from servo_ident.loop.miac import TRACE_RISE_WINDOW
    theta = cylinder_theta()
    core = MiacCore(config(trust_cycles=1, max_rel_change=0.0, gain_filter_tau=0.0,
                           trace_max=0.0, trace_rise_max=1.3, plausibility_window=0))
    traces = np.r_[np.full(100, 2.0), np.full(50, 2.5), np.full(50, 2.7),
                   np.full(TRACE_RISE_WINDOW + 100, 2.7)]
    held = []
    for k, tr in enumerate(traces):
        core.offer_model(estimate(k * MS, theta, trace_p=float(tr)))
        core.step(k * MS, 0.1)
        held.append(core.last_reason.startswith('rejected: estimator unhealthy: trace(P)'))
    held = np.array(held)
    # oracle: the minimum over the last TRACE_RISE_WINDOW cycles, numpy on the sequence
    floor = np.array([traces[max(0, k - TRACE_RISE_WINDOW + 1):k + 1].min()
                      for k in range(len(traces))])
    np.testing.assert_array_equal(held, traces > 1.3 * floor)
    assert held[150:200].all() and not held[:150].any() and not held[-50:].any()
    assert core.source == 'adapted'
    key = next(k for k in core.rejections if 'trace(P)' in k)
    assert core.rejections[key] == int(held.sum())
