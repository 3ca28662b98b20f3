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

"""The simulated rig is the TestStand's own loop: read/write against measure/step."""

import numpy as np
import pytest

from servo_ident.loop.rig import Rig, RigSample, SimulatedRig
from servo_ident.plant import dac_output, initial_state, PlantParams, TestStand


def test_simulated_rig_reproduces_the_stand_step_for_step():
    params = PlantParams()
    x0 = initial_state(params, 0.02)
    rng = np.random.default_rng(11)
    commands = np.r_[np.full(100, 0.8), rng.uniform(-1.2, 1.2, 400)]
    stand = TestStand(params, seed=5, x0=x0)
    offline = [stand.step(u) for u in commands]
    rig = SimulatedRig.build(params, seed=5, x0=x0)
    assert isinstance(rig, Rig)
    previous = 0.0
    for u, m in zip(commands, offline):
        sample = rig.read()
        assert rig.read() == sample                      # one conversion per sample
        assert (sample.position, sample.velocity, sample.force) == (
            m.position, m.velocity, m.force)
        assert (sample.pressure_a, sample.pressure_b) == (m.pressure_a, m.pressure_b)
        assert sample.stamp_ns == m.k * 1_000_000
        assert sample.applied_command == previous        # what the D/A held up to t_k
        previous = rig.write(u)
        assert previous == m.applied_command == dac_output(u, params.dac_bits)
        assert rig.last == m
    np.testing.assert_array_equal(rig.stand.state, stand.state)


def test_a_non_finite_command_is_refused_and_leaves_the_rig_as_it_was():
    rig = SimulatedRig.build(seed=1)
    rig.write(0.3)
    before, sample = rig.stand.state, rig.read()
    with pytest.raises(ValueError):
        rig.write(float('nan'))
    np.testing.assert_array_equal(rig.stand.state, before)
    assert rig.read() == sample and rig.stand.k == 1


def test_a_rig_without_pressure_transducers_reports_nan():
    sample = RigSample(stamp_ns=0, position=0.1, velocity=0.0, force=0.0, applied_command=0.0)
    assert np.isnan(sample.pressure_a) and np.isnan(sample.pressure_b)
