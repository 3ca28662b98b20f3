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

"""ARX structure and regressor layout (docs/estimators.md section 1)."""

import json

import numpy as np
import pytest

from servo_ident.estimation import ArxHistory, ArxStructure, make_estimator, regression_matrix

ORDERS = [(1, 1, 0), (3, 3, 0), (3, 2, 0), (2, 3, 1), (1, 2, 4), (4, 1, 2), (2, 2, 5)]


def hand_regressor(u, y, t, na, nb, d):
    """Return [-y_{t-1}..-y_{t-na}, u_{t-d-1}..u_{t-d-nb}] written out index by index."""
    z = []
    for i in range(1, na + 1):
        z.append(-y[t - i])
    for j in range(1, nb + 1):
        z.append(u[t - d - j])
    return np.array(z)


def test_structure_properties():
    s = ArxStructure(na=3, nb=2, d=1)
    assert s.n_params == 5
    assert s.labels == ('a1', 'a2', 'a3', 'b1', 'b2')
    assert s.first_update == 3
    assert ArxStructure(na=1, nb=2, d=4).first_update == 6
    assert ArxStructure(3, 3, 0) == ArxStructure(na=3, nb=3, d=0)
    assert s.as_dict() == {'na': 3, 'nb': 2, 'd': 1}
    with pytest.raises(AttributeError):
        s.na = 4


@pytest.mark.parametrize('kwargs, reason', [
    ({'na': 0}, 'na must be >= 1'),
    ({'nb': 0}, 'nb must be >= 1'),
    ({'d': -1}, 'd must be >= 0'),
    ({'na': 2.0}, 'na must be an integer'),
    ({'nb': True}, 'nb must be an integer'),
    ({'d': '1'}, 'd must be an integer'),
])
def test_structure_rejects_bad_orders(kwargs, reason):
    with pytest.raises(ValueError, match=reason):
        ArxStructure(**kwargs)


def test_hand_built_example():
    """na=2, nb=1, d=1 on readable numbers: first update at t = 2, z_t = [-y1, -y0, u0]."""
    s = ArxStructure(na=2, nb=1, d=1)
    hist = ArxHistory(s)
    u = [10.0, 11.0, 12.0, 13.0, 14.0]
    y = [0.5, 1.5, 2.5, 3.5, 4.5]
    seen = []
    for t in range(5):
        seen.append(hist.regressor())
        hist.push(u[t], y[t])
    assert seen[0] is None and seen[1] is None
    np.testing.assert_array_equal(seen[2], [-1.5, -0.5, 10.0])
    np.testing.assert_array_equal(seen[3], [-2.5, -1.5, 11.0])
    np.testing.assert_array_equal(seen[4], [-3.5, -2.5, 12.0])
    np.testing.assert_array_equal(hist.regressor(), [-4.5, -3.5, 13.0])


@pytest.mark.parametrize('na, nb, d', ORDERS)
def test_history_matches_hand_built(na, nb, d):
    s = ArxStructure(na=na, nb=nb, d=d)
    rng = np.random.default_rng(100 + 10 * na + nb + 100 * d)
    u = rng.standard_normal(40)
    y = rng.standard_normal(40)
    hist = ArxHistory(s)
    for t in range(40):
        z = hist.regressor()
        if t < max(na, nb + d):
            assert z is None and not hist.full
        else:
            assert hist.full
            np.testing.assert_array_equal(z, hand_regressor(u, y, t, na, nb, d))
        hist.push(float(u[t]), float(y[t]))


@pytest.mark.parametrize('na, nb, d', ORDERS)
def test_estimator_first_update_and_regressor(na, nb, d):
    s = ArxStructure(na=na, nb=nb, d=d)
    rng = np.random.default_rng(7 + na + 3 * nb + 11 * d)
    u = rng.standard_normal(30)
    y = rng.standard_normal(30)
    est = make_estimator('rls', s)
    ks = []
    for t in range(30):
        z = est.regressor()
        if z is not None:
            np.testing.assert_array_equal(z, hand_regressor(u, y, t, na, nb, d))
        upd = est.update(u[t], y[t])
        assert (upd is None) == (t < max(na, nb + d))
        if upd is not None:
            ks.append(upd.k)
    assert ks == list(range(max(na, nb + d), 30))


@pytest.mark.parametrize('na, nb, d', ORDERS)
def test_regression_matrix_matches_hand_built(na, nb, d):
    s = ArxStructure(na=na, nb=nb, d=d)
    rng = np.random.default_rng(3 * na + nb + 17 * d)
    u = rng.standard_normal(25)
    y = rng.standard_normal(25)
    Z, target = regression_matrix(s, u, y)
    t0 = max(na, nb + d)
    assert Z.shape == (25 - t0, na + nb)
    for i, t in enumerate(range(t0, 25)):
        np.testing.assert_array_equal(Z[i], hand_regressor(u, y, t, na, nb, d))
        assert target[i] == y[t]
    empty, empty_target = regression_matrix(s, u[:t0], y[:t0])
    assert empty.shape == (0, na + nb) and empty_target.shape == (0,)
    with pytest.raises(ValueError, match='equal length'):
        regression_matrix(s, u, y[:-1])


def test_clear_and_state_round_trip():
    s = ArxStructure(na=2, nb=2, d=2)
    rng = np.random.default_rng(5)
    hist = ArxHistory(s)
    for _ in range(3):                      # not yet full: pending holds 2 inputs
        hist.push(*rng.standard_normal(2).tolist())
    partial = json.loads(json.dumps(hist.state_dict()))
    for _ in range(6):
        hist.push(*rng.standard_normal(2).tolist())
    full = json.loads(json.dumps(hist.state_dict()))
    tail = rng.standard_normal((5, 2)).tolist()
    for state in (partial, full):
        a, b = ArxHistory(s), ArxHistory(s)
        a.load_parsed(a.parse_state(state))
        b.load_parsed(b.parse_state(state))
        for ui, yi in tail:
            a.push(ui, yi)
        b.load_parsed(b.parse_state(json.loads(json.dumps(b.state_dict()))))
        for ui, yi in tail:
            b.push(ui, yi)
        np.testing.assert_array_equal(a.z, b.z)
        assert a.full == b.full
    hist.clear()
    assert not hist.full and hist.regressor() is None and not hist.z.any()


@pytest.mark.parametrize('mutate, reason', [
    (lambda st: st.update(count=9), 'count must be in'),
    (lambda st: st.update(z=[0.0, 1.0]), 'z must be 4 finite'),
    (lambda st: st.update(z=[0.0, 1.0, float('nan'), 2.0]), 'z must be 4 finite'),
    (lambda st: st.update(pending=[1.0]), 'pending must hold 2'),
    (lambda st: st.pop('pending'), 'malformed history'),
])
def test_parse_state_rejects_malformed(mutate, reason):
    s = ArxStructure(na=2, nb=2, d=2)
    hist = ArxHistory(s)
    for t in range(6):
        hist.push(float(t), float(-t))
    state = hist.state_dict()
    mutate(state)
    with pytest.raises(ValueError, match=reason):
        hist.parse_state(state)
