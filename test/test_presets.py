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
Estimator presets (estimation.presets) and the helpers of the adaptation studies.

``paper`` must be the shipped defaults bit for bit, so the ``paper`` report's numbers stay
what test_cli and test_validation pin; other presets must only change their listed options.
"""

import control
import numpy as np
import pytest

from servo_ident.control.reduction import model_error
from servo_ident.estimation.methods import make_estimator, method_options, METHODS
from servo_ident.estimation.presets import preset_names, preset_options, PRESETS
from servo_ident.estimation.regressor import ArxStructure
from servo_ident.plant.linearise import LinearModel
from servo_ident.studies.experiment import (decimate, load_hydraulic, prbs_record, Record,
                                            run_recursive, settle_time)
from servo_ident.studies.orders import balanced_truncation_arx

S32 = ArxStructure(na=3, nb=2, d=0)


@pytest.mark.parametrize('method', METHODS)
def test_paper_preset_is_the_default(method):
    assert preset_options(method, 'paper') == method_options(method)
    assert preset_names(method)[0] == 'paper'


def test_paper_preset_reproduces_the_default_awrls_run_bit_for_bit():
    u, y = load_hydraulic()
    default = run_recursive('awrls', {}, S32, u, y, stop=512)
    paper = run_recursive('awrls', preset_options('awrls', 'paper'), S32, u, y, stop=512)
    np.testing.assert_array_equal(paper.theta, default.theta)
    np.testing.assert_array_equal(paper.lam, default.lam)
    # and RLS (lambda = 1) at the split is the reference LS fit of test_validation
    rls = run_recursive('rls', preset_options('rls', 'paper'), S32, u, y, stop=512)
    np.testing.assert_allclose(rls.theta[-1], [-1.627939, 0.482985, 0.204824, -0.676455,
                                               0.577403], atol=1e-5)


def test_tracking_preset_changes_only_rho_and_the_floor():
    opts = preset_options('awrls', 'tracking')
    changed = {k for k, v in opts.items() if v != method_options('awrls')[k]}
    assert changed == set(PRESETS['awrls']['tracking']) == {'rho', 'phi_min'}
    u, y = load_hydraulic()
    tr = run_recursive('awrls', opts, S32, u, y)
    assert np.all(tr.lam >= opts['phi_min']) and np.all(tr.lam <= 1.0)
    assert np.min(tr.lam) == pytest.approx(opts['phi_min'])   # the floor is active
    paper = run_recursive('awrls', {}, S32, u, y)
    assert np.mean(tr.lam) > 0.95 > 0.5 > np.mean(paper.lam)  # far longer memory
    make_estimator('awrls', S32, **opts)                       # valid options


def test_unknown_presets_and_methods_are_rejected_with_the_choices():
    with pytest.raises(ValueError, match='choose from paper, tracking'):
        preset_options('awrls', 'fast')
    with pytest.raises(ValueError, match='unknown method'):
        preset_options('lms', 'paper')


def test_settle_time_is_the_last_exit_from_above_the_threshold():
    t = np.arange(10.0)
    v = np.array([5, 5, 0.5, 2, 0.5, 0.4, 0.3, 0.2, 0.1, 0.1])
    assert settle_time(t, v, 1.0, 1.0) == 3.0          # last above at t = 3 -> from t = 4
    assert settle_time(t, v, 0.0, 10.0) == 0.0
    assert settle_time(t, np.append(v[:-1], 2.0), 1.0, 1.0) == float('inf')


def test_decimate_keeps_every_dth_reading_and_the_mean_held_command():
    rec = Record(u=np.arange(12.0), y=10 + np.arange(12.0), y_true=np.zeros(12), T0=1e-3)
    d = decimate(rec, 5)
    np.testing.assert_array_equal(d.y, [10.0, 15.0])
    np.testing.assert_array_equal(d.u, [2.0, 7.0])
    assert d.T0 == pytest.approx(5e-3)
    assert decimate(rec, 1) is rec
    with pytest.raises(ValueError, match='factor'):
        decimate(rec, 0)


def test_prbs_record_is_reproducible_and_applies_the_jump():
    a = prbs_record(300, seed=4, changes={150: {'mass': 300.0}})
    b = prbs_record(300, seed=4, changes={150: {'mass': 300.0}})
    c = prbs_record(300, seed=4)
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.y[:151], c.y[:151])   # readings up to the change agree
    assert not np.array_equal(a.y_true[152:], c.y_true[152:])
    assert set(np.unique(np.round(np.abs(a.u), 3))) == {0.05}


def test_balanced_truncation_keeps_an_exact_third_order_plant():
    w, zeta, k = 2 * np.pi * 59.0, 0.05, 0.4
    ss = control.ss(control.tf([k * w * w], [1.0, 2 * zeta * w, w * w, 0.0]))
    lin = LinearModel(a=ss.A, b=ss.B, c=ss.C, d=ss.D, x_op=np.zeros(3), u_op=0.0)
    theta, sv = balanced_truncation_arx(lin, 1e-3, keep=2)
    assert sv.size == 2 and np.all(sv > 0)
    assert model_error(theta, ArxStructure(na=3, nb=3, d=0), 1e-3, lin) < 1e-8
