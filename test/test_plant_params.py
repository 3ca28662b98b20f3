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


"""Tests of PlantParams: defaults from docs/plant.md, derived values, validation with reasons."""

import dataclasses
import math
import re

import pytest

from servo_ident.plant import describe, PlantParams


def test_defaults_match_the_spec_table():
    p = PlantParams()
    assert p.supply_pressure == 10e6 and p.tank_pressure == 0.0
    assert (p.bore, p.rod, p.stroke) == (0.040, 0.025, 0.200)
    assert p.dead_volume_a == p.dead_volume_b == 8e-5
    assert (p.mass, p.load_force, p.bulk_modulus) == (100.0, 500.0, 1.2e9)
    assert p.rated_flow == pytest.approx(8e-3 / 60.0) and p.rated_dp == 5e5
    assert p.spool_wn == pytest.approx(2 * math.pi * 60) and p.spool_zeta == 0.7
    assert (p.sample_time, p.substeps) == (1e-3, 10)
    assert p.supply_tau is None and not p.regulated_supply and p.n_states == 6


def test_derived_values_by_hand():
    p = PlantParams()
    # docs/plant.md: A_A = 1.2566e-3 m^2, A_B = 7.658e-4 m^2
    assert p.area_a == pytest.approx(1.2566e-3, rel=1e-4)
    assert p.area_b == pytest.approx(7.658e-4, rel=1e-4)
    assert p.kv == pytest.approx(8e-3 / 60.0 / math.sqrt(5e5))
    assert p.substep == pytest.approx(1e-4)
    v_a, v_b = p.volumes(0.1)
    assert v_a == pytest.approx(8e-5 + p.area_a * 0.1)
    assert v_b == pytest.approx(8e-5 + p.area_b * 0.1)
    # docs/plant.md: about 59 Hz at mid-stroke, about 57 Hz minimum
    assert p.natural_frequency() / (2 * math.pi) == pytest.approx(59.0, abs=0.5)
    f_min = min(p.natural_frequency(x) for x in (0.0, 0.05, 0.1, 0.15, 0.2)) / (2 * math.pi)
    assert 56.0 < f_min < 58.5
    assert PlantParams(supply_tau=0.03).n_states == 7


def test_stiffest_rate_is_the_orifice_mode_of_the_spec():
    rate, source = PlantParams().stiffest_rate()
    # docs/plant.md "Integration": about -9e3 1/s, the open spool into the dead volume
    assert source == 'orifice/chamber'
    assert rate == pytest.approx(9e3, rel=0.02)


@pytest.mark.parametrize('changes, fragment', [
    ({'rod': 0.04}, 'rod (40 mm) must be narrower than the bore (40 mm)'),
    ({'rod': 0.05}, 'must be narrower than the bore'),
    ({'mass': -1.0}, 'mass = -1 kg is outside'),
    ({'mass': float('nan')}, 'mass must be finite'),
    ({'mass': 'heavy'}, 'mass must be a number'),
    ({'supply_pressure': 50e6}, 'supply_pressure = 5e+07 Pa is outside'),
    ({'tank_pressure': 5e5, 'supply_pressure': 4e5}, 'must exceed tank_pressure'),
    ({'pressure_floor': 1e5}, 'pressure_floor (100000 Pa) must not exceed tank_pressure'),
    ({'friction_static': 100.0}, 'friction_static (100 N) must be at least friction_coulomb'),
    ({'position_range': 0.1}, 'must cover the stroke'),
    ({'spool_order': 3}, 'spool_order = 3 is outside [1, 2]'),
    ({'substeps': 2.5}, 'substeps must be an integer'),
    ({'supply_tau': 0.0}, 'supply_tau = 0 s is outside'),
    ({'sample_time': 0.01}, 'too long for RK4'),
    ({'substeps': 2}, 'use substeps >= 4'),
])
def test_nonsense_is_refused_with_a_reason(changes, fragment):
    with pytest.raises(ValueError, match=re.escape(fragment)):
        PlantParams(**changes)


def test_replace_validates_and_returns_a_new_object():
    p = PlantParams()
    q = p.replace(mass=150.0, load_force=0.0)
    assert (q.mass, q.load_force, p.mass) == (150.0, 0.0, 100.0)
    with pytest.raises(ValueError, match='narrower'):
        p.replace(rod=0.045)
    with pytest.raises(ValueError, match='unknown plant parameter'):
        p.replace(colour='red')
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.mass = 1.0


def test_integer_fields_are_ints_and_packed_is_a_copy():
    p = PlantParams(substeps=20.0)
    assert isinstance(p.substeps, int) and p.substeps == 20
    a = p.packed()
    a[:] = 0.0
    assert p.packed()[0] == pytest.approx(p.area_a)


def test_describe_covers_every_field_with_a_valid_default():
    table = describe()
    assert set(table) == {f.name for f in dataclasses.fields(PlantParams)}
    for name, row in table.items():
        assert row['doc'].endswith('.'), name
        assert row['low'] <= row['high'], name
        if row['default'] is not None:
            assert row['low'] <= row['default'] <= row['high'], name
