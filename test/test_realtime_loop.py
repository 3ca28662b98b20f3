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
The compiled real-time loop against independent oracles (servo_ident.loop.realtime, .runner).

The replay runs the same compiled cycle as the real-time thread; it must give what the Python
objects give, TestStand + IncrementalPid + clamp + dither, bit for bit.
"""

import threading
import time

import numba
import numpy as np
import pytest

from servo_ident.control.design import Design
from servo_ident.control.pid import IncrementalPid
from servo_ident.loop import realtime as rt
from servo_ident.loop.rtclock import clock_ns
from servo_ident.loop.runner import RealtimeRunner
from servo_ident.plant.integrator import rk4_sample_fast
from servo_ident.plant.params import PlantParams
from servo_ident.plant.stand import TestStand
from servo_ident.reference import ReferenceGenerator

T_NS = 1_000_000
DEMO = {'shape': 'sine', 'offset': 0.1, 'amplitude': 0.03, 'frequency': 0.5, 'dither': 'prbs',
        'dither_amplitude': 0.02, 'dither_clock': 0.005, 'seed': 3}
# a plain PID, a pole-placement PID (R~ of order 1, longer Q) far too hot, so the clamp and
# the anti-windup act, and a mild one again
CHANGES = {0: ((10.0, -10.0), (1.0,)),
           600: ((2000.0, -3950.0, 1951.0), (1.0, -0.2)),
           1300: ((5.0, -4.95), (1.0,))}
N = 2000


def python_loop(params, seed, generator, changes, n, u_min=-1.0, u_max=1.0, plant=None):
    """Return the reference run: TestStand.step + IncrementalPid.step + dither + clamp."""
    stand = TestStand(params, seed=seed)
    pid = IncrementalPid(*changes[0], u_min=u_min, u_max=u_max)
    rows = []
    for k in range(n):
        if k in changes:
            pid.set_controller(*changes[k])
        if plant and k in plant:
            stand.set_params(**plant[k])
        y = stand.measure()
        t = (k * T_NS) * 1e-9       # as the MIAC node forms t from the sample stamps
        r = generator.reference(t)
        w = generator.dither(t)
        u = pid.step(r, y.position)
        command = min(max(u + w, u_min), u_max)
        m = stand.step(command)
        rows.append((m.position, m.velocity, m.force, command, m.applied_command, r, w,
                     command <= u_min or command >= u_max))
    cols = list(zip(*rows))
    return {name: np.array(col) for name, col in zip(
        ('position', 'velocity', 'force', 'command', 'applied', 'reference', 'dither',
         'saturated'), cols)}, stand.state


def runner(generator=None, gains=CHANGES[0], params=None, **kwargs):
    """Return a runner on the default stand, seed 7."""
    return RealtimeRunner(params or PlantParams(), seed=7, generator=generator,
                          gains=gains[0], r=gains[1], priority=None, **kwargs)


def test_replay_is_bit_identical_to_the_python_loop():
    gen = ReferenceGenerator(**DEMO)
    expected, state = python_loop(PlantParams(), 7, gen, CHANGES, N)
    loop = runner(gen)
    rec = loop.replay(N, {k: v for k, v in CHANGES.items() if k > 0})
    assert expected['saturated'].sum() > 50          # the clamp really acted
    assert expected['saturated'][-300:].sum() == 0   # and the loop recovered
    np.testing.assert_array_equal(rec['k'], np.arange(N))
    for name in ('position', 'velocity', 'force', 'command', 'applied', 'reference',
                 'dither'):
        np.testing.assert_array_equal(rec[name], expected[name], err_msg=name)
    np.testing.assert_array_equal(rec['flags'] & rt.FLAG_SATURATED != 0,
                                  expected['saturated'])
    np.testing.assert_array_equal(loop.state, state)
    np.testing.assert_array_equal(rec['gains_id'],
                                  np.repeat([0, 1, 2], [600, 700, 700]))
    assert np.flatnonzero(rec['flags'] & rt.FLAG_NEW_GAINS).tolist() == [0, 600, 1300]
    c = loop.counters
    assert (c['pickups'], c['taken_k'], c['gains_id']) == (3, 1300, 2)
    assert c['saturated'] == expected['saturated'].sum()


def test_plant_changes_replay_like_set_params():
    """The demo's pressure drop (mass 100 -> 300 kg, p_S 10 -> 4 MPa) in both loops."""
    params = PlantParams(supply_pressure=1e7, supply_tau=0.03)
    plant = {800: {'mass': 300.0, 'supply_pressure': 4e6}, 1500: {'load_force': 2000.0}}
    gen = ReferenceGenerator(**DEMO)
    expected, state = python_loop(params, 7, gen, {0: CHANGES[0]}, N, plant=plant)
    loop = runner(gen, params=params)
    rec = loop.replay(N, plant_changes=plant)
    for name in ('position', 'velocity', 'force', 'command', 'applied'):
        np.testing.assert_array_equal(rec[name], expected[name], err_msg=name)
    np.testing.assert_array_equal(loop.state, state)
    assert np.flatnonzero(rec['flags'] & rt.FLAG_NEW_PLANT).tolist() == [800, 1500]
    c = loop.counters
    assert (c['plant_taken_k'], c['plant_id']) == (1500, 2)
    assert loop.params.mass == 300.0 and loop.params.load_force == 2000.0
    # the stand really changed: the force reading follows the load
    assert abs(rec['force'][-100:].mean() - 2000.0) < abs(rec['force'][700:800].mean() - 2000.0)


def test_plant_changes_that_the_loop_cannot_take_are_refused():
    loop = runner(params=PlantParams(supply_tau=0.03))
    for changes, reason in (({'sample_time': 2e-3}, 'sample_time cannot change'),
                            ({'position_noise': 0.0}, 'position_noise cannot change'),
                            ({'supply_tau': None}, 'regulated supply'),
                            ({'mass': -1.0}, 'mass')):
        with pytest.raises(ValueError, match=reason):
            loop.set_plant_params(**changes)
    assert loop.counters['plant_id'] == 0 and loop.params == PlantParams(supply_tau=0.03)


def test_a_non_finite_reading_holds_the_command_and_the_controller():
    loop = runner(ReferenceGenerator(**DEMO))
    before = loop.replay(20)
    hist = loop._hist.copy()
    loop._x[4] = np.nan                    # the position transducer's input (layout.X)
    rec = loop.replay(3)
    assert (rec['command'] == before['command'][-1]).all()
    assert (rec['flags'] & rt.FLAG_BAD_READ).all() and np.isnan(rec['velocity']).all()
    np.testing.assert_array_equal(loop._hist, hist)
    assert loop.counters['nonfinite'] == 3


@pytest.mark.parametrize('shape', ['sine', 'step', 'square', 'multisine'])
@pytest.mark.parametrize('dither', ['none', 'prbs', 'noise'])
def test_kernel_signals_equal_the_python_generators(shape, dither):
    gen = ReferenceGenerator(shape, offset=0.2, amplitude=0.5, frequency=3.0,
                             frequencies=(0.7, 2.0, 11.0), start_time=0.25, dither=dither,
                             dither_amplitude=0.1, dither_clock=0.003, seed=5)
    loop = runner(gen, mode='open_loop')
    rec = loop.replay(1500)
    t = (np.arange(1500) * T_NS) * 1e-9
    np.testing.assert_array_equal(rec['reference'], [gen.reference(v) for v in t])
    np.testing.assert_array_equal(rec['dither'], [gen.dither(v) for v in t])
    # open loop: the command is the clamped excitation
    np.testing.assert_array_equal(rec['command'], np.clip(rec['reference'] + rec['dither'],
                                                          -1.0, 1.0))


def test_gains_are_taken_at_the_next_cycle_boundary():
    loop = runner()
    first = loop.replay(100)
    assert (first['gains_id'] == 0).all()
    assert loop.set_gains(Design('pole_placement', q=(12.0, -11.9), r=(1.0, 0.1))) == 1
    assert loop.counters['taken_k'] == 0          # written, not yet taken
    rec = loop.replay(50)
    assert loop.counters['taken_k'] == 100
    assert (rec['gains_id'] == 1).all() and rec['flags'][0] & rt.FLAG_NEW_GAINS
    assert not (rec['flags'][1:] & rt.FLAG_NEW_GAINS).any()
    # two sets before a cycle: the later one supersedes the earlier, taken once
    loop.set_gains((1.0, -1.0))
    loop.set_gains((2.0, -2.0))
    rec = loop.replay(3)
    assert rec['gains_id'].tolist() == [3, 3, 3] and loop.counters['pickups'] == 3


def test_a_set_being_written_is_not_taken():
    loop = runner()
    loop.replay(10)
    ctl, box = loop._ctl, loop._box
    image = rt.coefficient_set((99.0, -99.0), (1.0,), set_id=7)
    ctl[rt.SEQ] += 1                       # the writer is in the middle of the box
    box[:rt.BOX_Q + 1] = image[:rt.BOX_Q + 1]
    rec = loop.replay(5)
    assert (rec['gains_id'] == 0).all() and loop.counters['taken_k'] == 0
    box[:] = image
    ctl[rt.SEQ] += 1                       # complete
    rec = loop.replay(2)
    assert rec['gains_id'].tolist() == [7, 7] and loop.counters['taken_k'] == 15


def test_replay_applies_the_same_box_as_set_gains():
    """A change scheduled at sample k equals set_gains between sample k-1 and k."""
    scheduled = runner()
    a = scheduled.replay(300, {150: ((20.0, -19.8), (1.0, -0.1))})
    by_hand = runner()
    b = np.concatenate([by_hand.replay(150), (by_hand.set_gains((20.0, -19.8), (1.0, -0.1)),
                                              by_hand.replay(150))[1]])
    for name in ('command', 'position', 'gains_id'):
        np.testing.assert_array_equal(a[name], b[name])


def test_record_ring_counts_what_it_cannot_hold():
    loop = runner(ring_capacity=16)
    loop.replay(40, drain=False)
    c = loop.counters
    assert (c['written'], c['read'], c['overflow'], c['cycles']) == (16, 0, 24, 40)
    assert loop.drain()['k'].tolist() == list(range(16))
    assert loop.drain().size == 0
    loop.replay(10, drain=False)               # slots 0..9 again, after the wrap
    assert loop.drain()['k'].tolist() == list(range(40, 50))
    assert loop.counters['overflow'] == 24
    rec = loop.replay(50)                      # a consumer that keeps up loses nothing
    assert rec['k'].tolist() == list(range(50, 100)) and loop.counters['overflow'] == 24


def test_stamps_are_start_plus_k_periods_over_skips():
    start = 10 ** 12
    #          on time, late by exactly T (not late), 1.5 T (skip 1), 3.2 T (skip 3)
    fake = [0, 200_000, T_NS, 0, 1_500_000, 0, 3_200_000, 0, 0, 0]
    loop = runner(ReferenceGenerator(**DEMO))
    rec = loop.replay(len(fake), fake_late=fake, start_ns=start)
    assert rec['k'].tolist() == [0, 1, 2, 3, 5, 6, 10, 11, 12, 13]
    np.testing.assert_array_equal(rec['stamp_ns'], start + rec['k'] * T_NS)
    np.testing.assert_array_equal(rec['wake_ns'], fake)
    late = rec['flags'] & rt.FLAG_LATE != 0
    assert np.flatnonzero(late).tolist() == [4, 6]
    np.testing.assert_array_equal(late, rec['flags'] & rt.FLAG_SKIPPED != 0)
    c = loop.counters
    assert (c['late'], c['skipped'], c['next_k']) == (2, 4, 14)
    # velocity after a gap divides by the time that really elapsed
    gap = np.diff(rec['k'])
    np.testing.assert_allclose(rec['velocity'][1:],
                               np.diff(rec['position']) / (1e-3 * gap), rtol=1e-12)
    # the physics ran through the skipped samples with the command held: replay it
    x = TestStand(PlantParams(), seed=7).state
    p = PlantParams()
    held = dict(zip(rec['k'].tolist(), rec['applied']))
    u = 0.0
    for k in range(14):
        u = held.get(k, u)
        rk4_sample_fast(x, u, p.packed(), p.substep, p.substeps)
    np.testing.assert_array_equal(loop.state, x)


def test_replay_stamps_default_to_k_periods():
    rec = runner().replay(5)
    np.testing.assert_array_equal(rec['stamp_ns'], np.arange(5) * T_NS)
    assert (rec['wake_ns'] == 0).all() and (rec['compute_ns'] > 0).all()


@pytest.mark.parametrize('gains, r, reason', [
    ((1.0, float('nan')), (1.0,), 'q must be'),
    ((1.0,), (2.0, 0.5), 'r must be'),
    (tuple(range(1, 10)), (1.0,), 'q must be'),
])
def test_bad_gains_are_refused_and_change_nothing(gains, r, reason):
    loop = runner()
    with pytest.raises(ValueError, match=reason):
        loop.set_gains(gains, r)
    assert loop.replay(2)['gains_id'].tolist() == [0, 0]


def test_bad_construction_is_refused():
    with pytest.raises(ValueError, match='mode'):
        runner(mode='sideways')
    with pytest.raises(ValueError, match='first gains'):
        RealtimeRunner(PlantParams(), priority=None)
    with pytest.raises(ValueError, match='u_min'):
        runner(u_min=1.0, u_max=-1.0)
    with pytest.raises(ValueError, match='ring_capacity'):
        runner(ring_capacity=0)


@numba.njit(nogil=False)
def hold_gil(duration_ns):
    """Spin for ``duration_ns`` in compiled code that keeps the GIL all along."""
    end = clock_ns() + duration_ns
    while clock_ns() < end:
        pass


@pytest.mark.slow
def test_real_time_thread_runs_beside_python_work():
    """1.5 s at 1 kHz beside numpy work and a 0.3 s GIL hold: liveness only."""
    loop = RealtimeRunner(PlantParams(), seed=1, generator=ReferenceGenerator(**DEMO),
                          gains=CHANGES[0][0], ring_capacity=1 << 12)
    hold_gil(0)
    rng = np.random.default_rng(0)
    records = []
    loop.start()
    begin = time.monotonic()
    set_at = None
    while loop.counters['next_k'] < 10 and time.monotonic() - begin < 10.0:
        time.sleep(0.01)
    before = loop.counters['next_k']
    hold_gil(300_000_000)          # nothing in Python can run meanwhile; the loop can
    during = loop.counters['next_k'] - before
    begin = time.monotonic()
    while time.monotonic() - begin < 1.5:
        a = rng.standard_normal((120, 120))
        np.linalg.solve(a @ a.T + np.eye(120), a)     # a redesign's worth of numpy
        records.append(loop.drain())
        if set_at is None and time.monotonic() - begin > 0.7:
            set_at = loop.counters['next_k']
            loop.set_gains((12.0, -11.9))
        time.sleep(0.002)
    c = loop.stop()
    records.append(loop.drain())
    rec = np.concatenate(records)
    assert threading.active_count() >= 1 and not loop.running
    assert during > 0.5 * 300
    assert c['next_k'] > 0.5 * 1800 and c['overflow'] == 0
    assert rec.size == c['cycles'] and np.all(np.diff(rec['k']) >= 1)
    np.testing.assert_array_equal(rec['stamp_ns'], c['start_ns'] + rec['k'] * T_NS)
    assert c['taken_k'] >= set_at and c['gains_id'] == 1
    assert c['scheduler'].startswith('SCHED_')
