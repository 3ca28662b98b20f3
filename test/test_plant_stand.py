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


"""The sampled interface TestStand: ZOH, D/A, sensors, seeds, run-time parameter changes."""

import numpy as np
import pytest

from servo_ident.plant import (dac_output, initial_state, PlantParams, rk4_run_fast,
                               TestStand)
from servo_ident.plant import layout as L


def test_step_matches_the_integrator_with_the_dac_output():
    p = PlantParams()
    stand = TestStand(p, seed=1)
    commands = np.random.default_rng(2).uniform(-1.2, 1.2, 200)
    rows = [stand.step(u) for u in commands]
    applied = dac_output(commands, p.dac_bits)
    assert [m.applied_command for m in rows] == list(applied)
    out = np.empty((201, p.n_states))
    rk4_run_fast(initial_state(p), applied, p.packed(), p.substep, p.substeps, out)
    np.testing.assert_array_equal(stand.state, out[-1])
    assert [m.true_position for m in rows] == list(out[:-1, L.X])
    assert [m.k for m in rows] == list(range(200))
    assert [m.t for m in rows] == pytest.approx(list(np.arange(200) * p.sample_time))
    assert stand.k == 200 and stand.t == pytest.approx(0.2)


def test_measurement_is_taken_before_the_command_acts():
    stand = TestStand(seed=0)
    before = stand.measure()
    assert before.applied_command is None and before.k == 0
    assert stand.measure() is before                  # noise drawn once per sample
    row = stand.step(1.0)
    assert row.position == before.position and row.applied_command == dac_output(1.0, 16)
    assert stand.measure().k == 1


def test_readings_are_quantised_noisy_copies_of_the_truth():
    p = PlantParams()
    stand = TestStand(p, seed=4)
    rows = [stand.step(0.3) for _ in range(300)]
    pos = np.array([m.position for m in rows])
    true = np.array([m.true_position for m in rows])
    lsb = p.position_range / 10.0 * 20.0 / 2 ** p.adc_bits
    np.testing.assert_allclose(pos / lsb, np.rint(pos / lsb), atol=1e-6)
    assert np.std(pos - true) == pytest.approx(np.hypot(p.position_noise, lsb / 12 ** 0.5),
                                               rel=0.2)
    # velocity is the backward difference of the sampled position
    vel = np.array([m.velocity for m in rows])
    np.testing.assert_allclose(vel[1:], np.diff(pos) / p.sample_time, rtol=1e-12)
    assert vel[0] == 0.0
    # at rest the force transducer reads the load
    assert TestStand(p, seed=5).measure().true_force == pytest.approx(p.load_force, rel=1e-9)


def test_same_seed_same_run_other_seed_other_noise():
    def run(seed):
        stand = TestStand(seed=seed)
        return [(m.position, m.force, m.pressure_a) for m in map(stand.step, [0.2] * 50)]
    assert run(7) == run(7)
    assert run(7) != run(8)
    stand = TestStand(seed=7)
    first = [stand.step(0.2).force for _ in range(10)]
    stand.reset()
    assert [stand.step(0.2).force for _ in range(10)] == first


@pytest.mark.parametrize('changes', [{'mass': 200.0}, {'load_force': 1500.0},
                                     {'supply_pressure': 6e6}, {'supply_tau': 0.03}])
def test_run_time_parameter_change_keeps_the_state(changes):
    stand = TestStand(seed=0)
    for _ in range(100):
        stand.step(0.4)
    before = stand.state
    new = stand.set_params(**changes)
    after = stand.state
    np.testing.assert_array_equal(after[:L.N_STATES], before)
    if new.regulated_supply:
        assert after[L.P_S] == PlantParams().supply_pressure   # starts where it was
    for key, value in changes.items():
        assert getattr(stand.params, key) == value


def test_parameter_changes_take_effect():
    # a heavier load slows the steady extension; a lower supply even more
    def speed(**changes):
        stand = TestStand(PlantParams(**changes), x0=initial_state(PlantParams(), 0.01))
        for _ in range(250):
            row = stand.step(1.0)
        return row.true_velocity
    base = speed()
    stand = TestStand(x0=initial_state(PlantParams(), 0.01))
    for _ in range(50):
        stand.step(1.0)
    stand.set_params(load_force=2000.0)
    for _ in range(200):
        row = stand.step(1.0)
    assert row.true_velocity == pytest.approx(speed(load_force=2000.0), rel=1e-3)
    assert row.true_velocity < base - 0.02


def test_regulated_supply_follows_its_setpoint_with_the_time_constant():
    stand = TestStand(PlantParams(supply_tau=0.03), seed=0)
    stand.set_params(supply_pressure=6e6)
    rows = [stand.step(0.0) for _ in range(31)]
    # first order: 10 MPa -> 6 MPa, after one time constant 63 % of the way
    assert rows[0].true_supply == 10e6
    assert rows[30].true_supply == pytest.approx(6e6 + 4e6 * np.exp(-1.0), rel=1e-6)


def test_invalid_use_is_refused():
    stand = TestStand()
    with pytest.raises(ValueError, match='command must be finite'):
        stand.step(float('nan'))
    assert stand.k == 0
    with pytest.raises(ValueError, match='narrower'):
        stand.set_params(rod=0.05)
    assert stand.params == PlantParams()
    with pytest.raises(ValueError, match='x0 must have shape'):
        TestStand(x0=np.zeros(3))
    with pytest.raises(ValueError, match='seed must be'):
        TestStand(seed=-1)
