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

"""Tests of the order bank: best order by AIC and residual whiteness."""

import math

import numpy as np
from numpy.testing import assert_array_equal
import pytest
from scipy.signal import lfilter

from servo_ident.estimation import ArxStructure, make_estimator, run_batch
from servo_ident.estimation.order_bank import best_order, OrderBank, OrderScore
from servo_ident.estimation.validation import aic, autocorrelation

# A stable third-order ARX model: integrator-like pole near 1 plus a resonant pair.
THETA3 = np.array([-2.55, 2.2, -0.64, 0.02, 0.015, 0.01])


def arx3_record(n, noise, seed):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    e = noise * rng.standard_normal(n)
    a = np.concatenate(([1.0], THETA3[:3]))
    b = np.concatenate(([0.0], THETA3[3:]))
    return u, lfilter(b, a, u) + lfilter([1.0], a, e)


def test_each_order_is_the_standalone_estimator_and_scores_match_the_batch_tests():
    u, y = arx3_record(2000, 0.01, 1)
    bank = OrderBank([1, 2, 3, 4], 'rls', window=400, max_lag=20, p0=1e4)
    for ui, yi in zip(u, y):
        bank.update(ui, yi)
    scores = bank.evaluate()
    for n, est, score in zip((1, 2, 3, 4), bank.estimators, scores):
        ref = make_estimator('rls', ArxStructure(n, n, 0), p0=1e4)
        res = run_batch(ref, u, y)
        assert_array_equal(est.theta, ref.theta)
        tail = res.error[-400:]
        assert score.order == n and score.n_params == 2 * n and score.ready
        assert score.aic == pytest.approx(aic(tail, 2 * n), rel=1e-12)
        assert score.mse == pytest.approx(np.mean(tail ** 2), rel=1e-12)
        test = autocorrelation(tail, 20)
        assert score.fraction_outside == test.fraction_outside
        assert score.white is test.passed


def test_equation_error_arx3_picks_order_3():
    u, y = arx3_record(3000, 0.01, 2)
    bank = OrderBank([1, 2, 3, 4], 'rls', window=1000, p0=1e4)
    for ui, yi in zip(u, y):
        bank.update(ui, yi)
    scores = {s.order: s for s in bank.evaluate()}
    assert bank.best == 3
    assert not scores[1].white and not scores[2].white
    assert scores[3].white
    assert scores[3].mse < 0.5 * scores[2].mse


def test_restart_history_matches_a_standalone_restart():
    u, y = arx3_record(600, 0.01, 3)
    bank = OrderBank([2, 3], 'rls', window=200, max_lag=10)
    refs = [make_estimator('rls', ArxStructure(n, n, 0)) for n in (2, 3)]
    for i, (ui, yi) in enumerate(zip(u, y)):
        if i == 300:
            bank.restart_history()
            for r in refs:
                r.restart_history()
        bank.update(ui, yi)
        for r in refs:
            r.update(ui, yi)
    for est, ref in zip(bank.estimators, refs):
        assert_array_equal(est.theta, ref.theta)


def test_not_ready_before_the_window_fills_then_reset():
    u, y = arx3_record(300, 0.01, 4)
    bank = OrderBank([2, 3], 'rls', window=500)
    for ui, yi in zip(u, y):
        bank.update(ui, yi)
    scores = bank.evaluate()
    assert bank.best is None and not any(s.ready for s in scores)
    assert all(math.isnan(s.fraction_outside) and not s.white for s in scores)
    assert not math.isnan(scores[0].aic)
    bank.reset()
    assert all(w.count == 0 for w in bank.windows)
    assert all(e.n_updates == 0 for e in bank.estimators)


def test_freeze_stops_adaptation_of_every_order():
    u, y = arx3_record(400, 0.01, 5)
    bank = OrderBank([1, 3], 'rls', window=500, max_lag=10)
    for ui, yi in zip(u[:200], y[:200]):
        bank.update(ui, yi)
    before = [e.theta.copy() for e in bank.estimators]
    bank.freeze()
    for ui, yi in zip(u[200:], y[200:]):
        bank.update(ui, yi)
    for e, b in zip(bank.estimators, before):
        assert_array_equal(e.theta, b)
    assert bank.windows[0].count == 200 - 1 + 200  # frozen updates still report errors
    bank.freeze(False)
    bank.update(u[0], y[0])
    assert not np.array_equal(bank.estimators[0].theta, before[0])


def score(order, aic_value, white, ready=True):
    return OrderScore(order=order, n_params=2 * order, ready=ready, mse=1.0, aic=aic_value,
                      fraction_outside=0.0 if white else 0.5, white=white)


def test_best_order_rule():
    assert best_order([score(2, -10.0, False), score(3, -5.0, True)]) == 3
    assert best_order([score(2, -10.0, True), score(3, -5.0, True)]) == 2
    assert best_order([score(2, -10.0, False), score(3, -5.0, False)]) == 2
    assert best_order([score(2, -10.0, True, ready=False), score(3, -5.0, False)]) == 3
    assert best_order([score(2, math.nan, True)]) is None
    assert best_order([]) is None


def test_state_round_trip_and_mismatch_refused_untouched():
    u, y = arx3_record(500, 0.01, 6)
    bank = OrderBank([2, 3], 'rls', window=200, max_lag=10)
    for ui, yi in zip(u, y):
        bank.update(ui, yi)
    state = bank.state_dict()
    other = OrderBank([2, 3], 'rls', window=200, max_lag=10)
    other.load_state(state)
    for a, b in zip(bank.estimators, other.estimators):
        assert_array_equal(a.theta, b.theta)
        assert_array_equal(a.P, b.P)
    wrong = OrderBank([2, 4], 'rls', window=200, max_lag=10)
    with pytest.raises(ValueError, match=r'orders \[2, 3\], this bank runs \[2, 4\]'):
        wrong.load_state(state)
    broken = dict(state, estimators=[state['estimators'][0], state['estimators'][0]])
    fresh = OrderBank([2, 3], 'rls', window=200, max_lag=10)
    with pytest.raises(ValueError, match='structure'):
        fresh.load_state(broken)
    assert all(e.n_updates == 0 for e in fresh.estimators)  # the valid first one not applied


@pytest.mark.parametrize('kwargs, reason', [
    ({'orders': []}, 'at least one order'),
    ({'orders': [2, 2]}, 'distinct'),
    ({'orders': [2], 'theta0': [0.0] * 4}, 'theta0 does not apply'),
    ({'orders': [2], 'window': 100}, 'window must be an integer > 4 max_lag = 100'),
    ({'orders': [0]}, 'na must be'),
    ({'orders': [2], 'lam': 2.0}, 'lam must be in'),
])
def test_constructor_validates(kwargs, reason):
    kwargs = dict(kwargs)
    orders = kwargs.pop('orders')
    with pytest.raises(ValueError, match=reason):
        OrderBank(orders, 'rls', **kwargs)
