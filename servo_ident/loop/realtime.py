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
The compiled 1 kHz loop: read -> PID step -> write at absolute deadlines, without the GIL.

docs/design.md, "The real-time loop": one thread runs the whole cycle against absolute
deadlines and nothing else; gains come in and records go out through shared memory.
:func:`run_loop` is ONE numba ``nogil`` function that runs for the whole experiment (not
one call per cycle), so rclpy executors and numpy redesigns in other threads never hold it
up. Per cycle ``k`` (deadline ``start_ns + k T``):

1. sleep to the deadline (``clock_nanosleep`` with ``TIMER_ABSTIME``, :mod:`.rtclock`);
2. read the stand exactly as :class:`~servo_ident.plant.stand.TestStand` does: four standard
   normals from the seeded ``numpy.random.Generator`` (position, force, p_A, p_B, in that
   order), 16-bit A/D, backward-difference velocity (docs/plant.md, "Sampled interface");
3. take a new coefficient set from the gains box if a complete one is there (seqlock, below);
4. reference ``r(t_k)`` and dither ``w(t_k)``, ``t_k = (k T_ns) 1e-9`` as the MIAC node
   forms it, with the formulas of :mod:`servo_ident.signals`;
5. the MIAC's law: ``u = IncrementalPid.step(r, y)`` (velocity form, clamp and the
   applied-output history as anti-windup, docs/tuning.md "PID forms"), ``command =
   clip(u + w, u_min, u_max)``; open loop: ``command = clip(r + w, ..)``;
6. write: the D/A output of the command is held while RK4 integrates the sample;
7. append one record to the ring.

Gains box (seqlock). ``ctl[SEQ]`` is even when ``box`` holds a complete set and odd while
Python writes one (:func:`publish`: seq + 1, fence, coefficients, fence, seq + 1).
At step 3 the loop reads seq, copies the box, reads seq again: it takes the copy only when
both reads are equal, even, and new, and then records the cycle (``ctl[TAKEN_K]``) and the
set's id (``ctl[GAINS_ID]``, the record's ``gains_id``). A torn copy is counted
(``ctl[TORN]``) and retried at the next cycle; a change of coefficients leaves the
controller's history alone (bumpless, as ``IncrementalPid.set_controller``).

Record ring. ``ring`` (``RECORD_DTYPE``) is a single-producer single-consumer ring:
``ctl[WRITE]`` and ``ctl[READ]`` count records written and consumed since the start. The
loop writes slot ``WRITE % capacity``, fences, then advances ``WRITE``; when the ring is full
(``WRITE - READ == capacity``) it drops the new record and counts it in ``ctl[OVERFLOW]``, so
no record is lost while the consumer keeps up and every loss is counted.

Late policy. ``wake_ns`` is the wake-up's lateness against the cycle's deadline. A wake more
than one period late (``wake_ns > T``) counts as late (``ctl[LATE]``, flag ``LATE``); the
samples whose deadlines have then passed as well, ``floor(wake_ns / T)`` of them, are
skipped (``ctl[SKIPPED]``, flag ``SKIPPED``): the physics runs through them with the
command held (a real stand does not stop), nothing is read, nothing is computed, and the
loop serves the newest sample that is due. Stamps stay ``start_ns + k T`` with ``k`` the
true sample index, so a skip shows as a gap in ``k``; the velocity of the sample after a gap
divides by the time actually elapsed. The controller's history carries on (it sees one step).

Plant box. A simulated stand's parameters (load mass, supply pressure, ...) change between
samples through a second seqlock (``ctl[PLANT_SEQ]``, ``pbox`` = id and the packed
vector), taken before the read of a sample as ``TestStand.set_params`` between two steps;
``ctl[PLANT_TAKEN_K]`` is that sample. A real stand's driver has no such box.

Bad readings. A non-finite position is counted (``ctl[NONFINITE]``, flag ``BAD_READ``): the
last command is held and the controller's history and the velocity's last reading stay as
they were.

Replay. With ``realtime = False`` the same function runs without sleeping: the wake time is
the deadline plus ``fake_late[cycle]`` (zeros when empty), and before step 3 of sample ``k``
each row ``i`` of ``sched_box`` with ``sched_k[i] <= k`` not applied yet is written into the
box through the same seqlock (``psched_k`` / ``psched_box`` likewise into the plant box).
That is how the tests replay gain and plant changes at known samples.

Memory ordering: the fences order the loop's side; the Python side writes through
:func:`publish` (compiled, with fences) and reads the ring after ``WRITE``, which on
x86-64 (TSO) keeps load order.
"""

import hashlib
from pathlib import Path
import types
from typing import Any, Callable, Dict, Tuple

import numpy as np

from servo_ident.loop.rtclock import clock_ns, fence, sleep_until
from servo_ident.plant import layout as L
from servo_ident.plant.dynamics import rod_force
from servo_ident.plant.integrator import rk4_sample
from servo_ident.plant.jit import SOURCE_DIGEST
from servo_ident.plant.params import FULL_SCALE_VOLTS, PlantParams
from servo_ident.signals import Multisine, Noise, Prbs, Sine, Square, Step

try:
    import numba
except ImportError:  # pragma: no cover - numba is a declared dependency
    numba = None

#: Longest ``Q`` and ``R~`` the loop runs.
MAX_TAPS = 8

# gains box layout (float64)
BOX_ID = 0
BOX_NQ = 1
BOX_NR = 2
BOX_Q = 3
BOX_R = BOX_Q + MAX_TAPS
BOX_SIZE = BOX_R + MAX_TAPS

# control block (int64), shared between the loop and Python
STOP = 0         #: Python sets non-zero: the loop returns after the cycle in progress
SEQ = 1          #: seqlock sequence of the gains box (odd while written)
WRITE = 2        #: records written into the ring since the start
READ = 3         #: records consumed (the consumer advances it)
OVERFLOW = 4     #: records dropped because the ring was full
LATE = 5         #: cycles that woke more than one period late
SKIPPED = 6      #: samples skipped under the late policy
NEXT_K = 7       #: index of the next sample
TAKEN_K = 8      #: sample at which the last coefficient set was taken (-1: none yet)
STATE = 9        #: 0 idle, 1 running, 2 finished
START_NS = 10    #: CLOCK_MONOTONIC of sample 0's deadline (0: the loop picks now + T)
SATURATED = 11   #: samples whose command hit a limit
GAINS_ID = 12    #: id of the set in force (-1: none)
PICKUPS = 13     #: coefficient sets taken
CYCLES = 14      #: cycles computed
TORN = 15        #: torn seqlock copies (retried next cycle)
SEEN = 16        #: sequence number of the set in force (0: none published yet)
PLANT_SEQ = 17   #: seqlock sequence of the plant box
PLANT_SEEN = 18  #: sequence number of the plant parameters in force
PLANT_TAKEN_K = 19   #: sample from which the last plant parameters act (-1: the first ones)
PLANT_ID = 20    #: id of the plant parameters in force (0: those of the start)
NONFINITE = 21   #: samples whose position reading was not finite (command held)
N_CTL = 22

IDLE, RUNNING, FINISHED = 0, 1, 2

# controller and sensor state (float64), kept between runs
H_U = 0          #: applied output u(k-1) of the PID
H_NE = 1         #: error history length kept (as IncrementalPid: max len(q) - 1 seen)
H_NDU = 2        #: increment history length kept (max len(r) - 1 seen)
H_LAST_POS = 3   #: last position reading
H_LAST_K = 4     #: sample of the last reading (-1: none)
H_APPLIED = 5    #: D/A output held since the last sample
H_COMMAND = 6    #: last command (held over a sample whose reading is not finite)
H_E = 7
H_DU = H_E + MAX_TAPS
H_SIZE = H_DU + MAX_TAPS

# record flags
FLAG_LATE = 1
FLAG_SKIPPED = 2
FLAG_SATURATED = 4
FLAG_NEW_GAINS = 8
FLAG_NEW_PLANT = 16
FLAG_BAD_READ = 32

RECORD_DTYPE = np.dtype([
    ('k', np.int64), ('stamp_ns', np.int64), ('wake_ns', np.int64), ('compute_ns', np.int64),
    ('position', np.float64), ('velocity', np.float64), ('force', np.float64),
    ('command', np.float64), ('applied', np.float64), ('reference', np.float64),
    ('error', np.float64), ('dither', np.float64), ('gains_id', np.int64),
    ('flags', np.int64)])
"""One row per sample: the record ring's and :meth:`RealtimeRunner.drain`'s dtype."""

# reference kinds and layout (float64): kind, offset, amplitude, frequency, time, duty, phase
REF_SINE, REF_STEP, REF_SQUARE, REF_MULTISINE = 0, 1, 2, 3
DITHER_NONE, DITHER_PRBS, DITHER_NOISE = 0, 1, 2
EDGE_EPS = 1e-9

# sensor block (float64)
S_SAMPLE_TIME, S_POS_SIGMA, S_POS_IN, S_POS_OUT = 0, 1, 2, 3
S_FORCE_SIGMA, S_FORCE_IN, S_FORCE_OUT = 4, 5, 6
S_ADC_LSB, S_ADC_LO, S_ADC_HI, S_DAC_LSB, S_DAC_LO, S_DAC_HI = 7, 8, 9, 10, 11, 12
S_SIZE = 13

_MIX = (0x9E3779B97F4A7C15, 0xBF58476D1CE4E5B9, 0x94D049BB133111EB, 0x2545F4914F6CDD1D)


def _njit_inline(func: Callable) -> Callable:
    """Return ``func`` for inlining into the loop (unchanged without numba)."""
    return func if numba is None else numba.njit(inline='always', nogil=True)(func)


@_njit_inline
def _quantise(volts, lsb, lo, hi):
    """Return ``volts`` saturated and rounded half-to-even to the codes (sensors.quantise)."""
    code = np.rint(volts / lsb)
    if code < lo:
        code = lo
    elif code > hi:
        code = hi
    return code * lsb


@_njit_inline
def _clip(value, low, high):
    """Return ``value`` clamped to ``[low, high]`` (the comparison order of control.pid)."""
    return low if value < low else high if value > high else value


@_njit_inline
def _splitmix64(x):
    """Return the splitmix64 hash of a uint64 (signals._splitmix64)."""
    z = x + np.uint64(_MIX[0])
    z = (z ^ (z >> np.uint64(30))) * np.uint64(_MIX[1])
    z = (z ^ (z >> np.uint64(27))) * np.uint64(_MIX[2])
    return z ^ (z >> np.uint64(31))


@_njit_inline
def _reference(t, ref, lines):
    """Return the reference at ``t`` with the formulas of signals.Sine/Step/Square/Multisine."""
    kind = int(ref[0])
    offset, amplitude, frequency = ref[1], ref[2], ref[3]
    if kind == REF_SINE:
        return offset + amplitude * np.sin(2.0 * np.pi * frequency * t + ref[6])
    if kind == REF_STEP:
        edge = ref[4] - EDGE_EPS * max(abs(ref[4]), 1.0)
        return offset + amplitude * (1.0 if t >= edge else 0.0)
    if kind == REF_SQUARE:
        cycles = t * frequency + ref[6] + EDGE_EPS
        frac = cycles - np.floor(cycles)
        return offset + amplitude * (1.0 if frac < ref[5] else -1.0)
    total = 0.0
    n = lines.shape[1]
    for i in range(n):
        total = total + np.sin(2.0 * np.pi * lines[0, i] * t + lines[1, i])
    return offset + amplitude / n * total


@_njit_inline
def _dither(t, dither, bits, seed):
    """Return the dither at ``t`` (signals.Prbs / signals.Noise; 0 without one)."""
    kind = int(dither[0])
    if kind == DITHER_NONE:
        return 0.0
    amplitude, clock, offset = dither[1], dither[2], dither[3]
    idx = np.int64(np.floor(t / clock + EDGE_EPS))
    if kind == DITHER_PRBS:
        bit = bits[idx % bits.shape[0]]
        return offset + amplitude * (2.0 * bit - 1.0)
    stream = np.uint64(seed) * np.uint64(_MIX[3])
    key = _splitmix64(stream + np.uint64(idx))
    unit = np.float64(_splitmix64(key) >> np.uint64(11)) / float(2 ** 53)
    return offset + amplitude * (2.0 * unit - 1.0)


@_njit_inline
def _box_write(ctl, seq, box, values):
    """Write ``values`` into ``box`` under the seqlock of ``ctl[seq]`` (odd while written)."""
    ctl[seq] += 1
    fence()
    for j in range(values.shape[0]):
        box[j] = values[j]
    fence()
    ctl[seq] += 1
    fence()


@_njit_inline
def _take(ctl, seq, seen, box, staged):
    """
    Copy a new complete set from ``box`` into ``staged``: 1 if taken, 0 if none, -1 if torn.

    New: ``ctl[seq]`` even and not ``ctl[seen]``; complete: ``ctl[seq]`` unchanged over
    the copy. A torn copy counts in ``ctl[TORN]`` and is retried at the next cycle.
    """
    fence()
    s1 = ctl[seq]
    if s1 == ctl[seen] or (s1 & 1) != 0:
        return 0
    fence()
    for j in range(box.shape[0]):
        staged[j] = box[j]
    fence()
    if ctl[seq] != s1:
        ctl[TORN] += 1
        return -1
    ctl[seen] = s1
    return 1


def _publish(ctl, seq, box, values):
    """Write ``values`` into ``box`` under the seqlock ``ctl[seq]`` (compiled: with fences)."""
    _box_write(ctl, seq, box, values)


def _loop(ctl, box, active, ring, hist, x, packed, h, substeps, sensor, rng, ref, lines,
          dither, bits, seed, u_min, u_max, closed_loop, period_ns, n_max, realtime,
          sched_k, sched_box, fake_late, pbox, psched_k, psched_box):
    """Run cycles until ``ctl[STOP]`` or ``n_max`` cycles (module docstring); return cycles."""
    staged = np.empty(BOX_SIZE)
    pstaged = np.empty(pbox.shape[0])
    k = ctl[NEXT_K]
    start = ctl[START_NS]
    if realtime and start <= 0:
        start = clock_ns() + period_ns - k * period_ns   # sample k due one period from now
        ctl[START_NS] = start
    sample_time = sensor[S_SAMPLE_TIME]
    n_sched = sched_k.shape[0]
    si = 0
    while si < n_sched and sched_k[si] < k:
        si += 1
    n_psched = psched_k.shape[0]
    pi = 0
    while pi < n_psched and psched_k[pi] < k:
        pi += 1
    n_fake = fake_late.shape[0]
    capacity = ring.shape[0]
    applied = hist[H_APPLIED]
    cycles = 0
    ctl[STATE] = RUNNING
    fence()
    while n_max < 0 or cycles < n_max:
        if ctl[STOP] != 0:
            break
        deadline = start + k * period_ns
        if realtime:
            sleep_until(deadline)
            now = clock_ns()
            began = now
        else:
            now = deadline + (fake_late[cycles] if cycles < n_fake else 0)
            began = clock_ns()
        wake = now - deadline
        flags = 0
        if wake > period_ns:
            flags |= FLAG_LATE | FLAG_SKIPPED
            ctl[LATE] += 1
            skip = wake // period_ns
            for _ in range(skip):
                rk4_sample(x, applied, packed, h, substeps)
            k += skip
            ctl[SKIPPED] += skip

        # the plant box (a simulated stand's parameters change between samples)
        while pi < n_psched and psched_k[pi] <= k:
            _box_write(ctl, PLANT_SEQ, pbox, psched_box[pi])
            pi += 1
        if _take(ctl, PLANT_SEQ, PLANT_SEEN, pbox, pstaged) > 0:
            for j in range(packed.shape[0]):
                packed[j] = pstaged[j + 1]
            ctl[PLANT_TAKEN_K] = k
            ctl[PLANT_ID] = np.int64(pstaged[0])
            flags |= FLAG_NEW_PLANT

        # read (TestStand._read: noise in a fixed order, then the A/D)
        z0 = rng.standard_normal()
        z1 = rng.standard_normal()
        rng.standard_normal()
        rng.standard_normal()
        position = _quantise((x[L.X] + sensor[S_POS_SIGMA] * z0) * sensor[S_POS_IN],
                             sensor[S_ADC_LSB], sensor[S_ADC_LO],
                             sensor[S_ADC_HI]) * sensor[S_POS_OUT]
        force = _quantise((rod_force(x, packed) + sensor[S_FORCE_SIGMA] * z1)
                          * sensor[S_FORCE_IN], sensor[S_ADC_LSB], sensor[S_ADC_LO],
                          sensor[S_ADC_HI]) * sensor[S_FORCE_OUT]
        good = np.isfinite(position)
        if not good:
            velocity = np.nan
            ctl[NONFINITE] += 1
            flags |= FLAG_BAD_READ
        elif hist[H_LAST_K] < 0.0:
            velocity = 0.0
        else:
            velocity = (position - hist[H_LAST_POS]) / (sample_time * (k - hist[H_LAST_K]))
        if good:
            hist[H_LAST_POS] = position
            hist[H_LAST_K] = k

        # the gains box, at the cycle boundary
        while si < n_sched and sched_k[si] <= k:
            _box_write(ctl, SEQ, box, sched_box[si])
            si += 1
        if _take(ctl, SEQ, SEEN, box, staged) > 0:
            for j in range(BOX_SIZE):
                active[j] = staged[j]
            ctl[TAKEN_K] = k
            ctl[GAINS_ID] = np.int64(active[BOX_ID])
            ctl[PICKUPS] += 1
            hist[H_NE] = max(hist[H_NE], active[BOX_NQ] - 1.0)
            hist[H_NDU] = max(hist[H_NDU], active[BOX_NR] - 1.0)
            flags |= FLAG_NEW_GAINS

        # reference, dither and the MIAC's law
        t = (k * period_ns) * 1e-9
        r = _reference(t, ref, lines)
        w = _dither(t, dither, bits, seed)
        e = r - position
        if not good:
            command = hist[H_COMMAND]       # hold: the controller's state stays untouched
        elif closed_loop:
            nq = int(active[BOX_NQ])
            nr = int(active[BOX_NR])
            du = active[BOX_Q] * e
            for j in range(1, nq):
                du += active[BOX_Q + j] * hist[H_E + j - 1]
            filt = 0.0
            for i in range(1, nr):
                filt -= active[BOX_R + i] * hist[H_DU + i - 1]
            du += filt
            u_prev = hist[H_U]
            u = _clip(u_prev + du, u_min, u_max)
            ne = int(hist[H_NE])
            for j in range(ne - 1, 0, -1):
                hist[H_E + j] = hist[H_E + j - 1]
            if ne > 0:
                hist[H_E] = e
            ndu = int(hist[H_NDU])
            for j in range(ndu - 1, 0, -1):
                hist[H_DU + j] = hist[H_DU + j - 1]
            if ndu > 0:
                hist[H_DU] = u - u_prev
            hist[H_U] = u
            command = _clip(u + w, u_min, u_max)
        else:
            command = _clip(r + w, u_min, u_max)
        hist[H_COMMAND] = command
        if command <= u_min or command >= u_max:
            flags |= FLAG_SATURATED
            ctl[SATURATED] += 1

        # write: the D/A output held over the sample
        applied = _quantise(command * FULL_SCALE_VOLTS, sensor[S_DAC_LSB], sensor[S_DAC_LO],
                            sensor[S_DAC_HI]) / FULL_SCALE_VOLTS
        rk4_sample(x, applied, packed, h, substeps)

        # the record
        full = ctl[WRITE] - ctl[READ] >= capacity
        if full:
            ctl[OVERFLOW] += 1
        else:
            rec = ring[ctl[WRITE] % capacity]
            rec.k = k
            rec.stamp_ns = start + k * period_ns
            rec.wake_ns = wake
            rec.position = position
            rec.velocity = velocity
            rec.force = force
            rec.command = command
            rec.applied = applied
            rec.reference = r
            rec.error = e
            rec.dither = w
            rec.gains_id = ctl[GAINS_ID]
            rec.flags = flags
            rec.compute_ns = clock_ns() - began
            fence()
            ctl[WRITE] += 1
        k += 1
        cycles += 1
        ctl[NEXT_K] = k
        ctl[CYCLES] += 1
        fence()
    hist[H_APPLIED] = applied
    ctl[STATE] = FINISHED
    fence()
    return cycles


def _digest() -> str:
    """Return a digest of the sources compiled into the loop (plant, clock, this file)."""
    digest = hashlib.sha1(SOURCE_DIGEST.encode())
    for name in ('rtclock.py', 'realtime.py'):
        digest.update((Path(__file__).parent / name).read_bytes())
    return digest.hexdigest()[:12]


def _compile(func: Callable) -> Callable:
    """
    Return ``func`` compiled ``nogil``, cached under a name that carries the source digest.

    numba's cache watches only this file; the plant kernels inlined into the loop live
    elsewhere, hence the digest in the name (as ``plant.jit.compile_kernel``).
    """
    if numba is None:  # pragma: no cover - numba is a declared dependency
        return func
    clone = types.FunctionType(func.__code__, func.__globals__, func.__name__,
                               func.__defaults__, func.__closure__)
    clone.__module__ = func.__module__
    clone.__doc__ = func.__doc__
    clone.__qualname__ = f'{func.__qualname__}_{_digest()}'
    return numba.njit(cache=True, nogil=True, fastmath=False)(clone)


run_loop = _compile(_loop)
publish = _compile(_publish)


# --------------------------------------------------------------------- packing (Python side)
def pack_sensor(params: PlantParams) -> np.ndarray:
    """
    Return the sensor block of ``params``: the numbers ``TestStand`` converts with.

    Each entry is formed with the expression of plant.sensors (``Transducer.convert``,
    ``quantise``, ``dac_output``), so the loop's A/D and D/A give the same bits.
    """
    s = np.zeros(S_SIZE)
    s[S_SAMPLE_TIME] = params.sample_time
    s[S_POS_SIGMA] = params.position_noise
    s[S_POS_IN] = FULL_SCALE_VOLTS / params.position_range
    s[S_POS_OUT] = params.position_range / FULL_SCALE_VOLTS
    s[S_FORCE_SIGMA] = params.force_noise
    s[S_FORCE_IN] = FULL_SCALE_VOLTS / params.force_range
    s[S_FORCE_OUT] = params.force_range / FULL_SCALE_VOLTS
    for lsb, lo, hi, bits in ((S_ADC_LSB, S_ADC_LO, S_ADC_HI, params.adc_bits),
                              (S_DAC_LSB, S_DAC_LO, S_DAC_HI, params.dac_bits)):
        s[lsb] = 2.0 * FULL_SCALE_VOLTS / 2 ** bits
        s[lo] = -2 ** (bits - 1)
        s[hi] = 2 ** (bits - 1) - 1
    return s


def pack_reference(signal) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return ``(ref, lines)`` for the loop from a Sine, Step, Square or Multisine.

    ``lines`` holds the multisine's frequencies and phases (2 x n; 2 x 1 of zeros
    otherwise). Another signal raises ValueError.
    """
    ref = np.zeros(7)
    lines = np.zeros((2, 1))
    if isinstance(signal, Sine):
        ref[:] = (REF_SINE, signal.offset, signal.amplitude, signal.frequency, 0.0, 0.0,
                  signal.phase)
    elif isinstance(signal, Step):
        ref[:] = (REF_STEP, signal.offset, signal.amplitude, 0.0, signal.time, 0.0, 0.0)
    elif isinstance(signal, Square):
        ref[:] = (REF_SQUARE, signal.offset, signal.amplitude, signal.frequency, 0.0,
                  signal.duty, signal.phase)
    elif isinstance(signal, Multisine):
        ref[:] = (REF_MULTISINE, signal.offset, signal.amplitude, 0.0, 0.0, 0.0, 0.0)
        lines = np.array([signal.frequencies, signal._phi], dtype=float)
    else:
        raise ValueError(f'the loop computes a sine, step, square or multisine reference, '
                         f'got {type(signal).__name__}')
    return ref, lines


def pack_dither(signal) -> Tuple[np.ndarray, np.ndarray, int]:
    """
    Return ``(dither, bits, seed)`` for the loop from None, a Prbs or a Noise.

    ``bits`` is the PRBS period (the generator's own bits, so the sequence is the same);
    another signal raises ValueError.
    """
    dither = np.zeros(4)
    bits = np.zeros(1, dtype=np.int8)
    seed = 0
    if signal is None:
        dither[0] = DITHER_NONE
    elif isinstance(signal, Prbs):
        dither[:] = (DITHER_PRBS, signal.amplitude, signal.clock, signal.offset)
        bits = np.ascontiguousarray(signal._bits, dtype=np.int8)
    elif isinstance(signal, Noise):
        dither[:] = (DITHER_NOISE, signal.amplitude, signal.sample_time, signal.offset)
        seed = int(signal.seed)
    else:
        raise ValueError(f'the loop computes a PRBS or noise dither, got '
                         f'{type(signal).__name__}')
    return dither, bits, seed


def coefficient_set(q, r=(1.0,), set_id: int = 0) -> np.ndarray:
    """
    Return the gains-box image of the controller ``(1 - z^-1) R~ u = Q e``.

    ValueError (with the reason) unless ``q`` and ``r`` are finite, ``r`` monic, and both
    at most :data:`MAX_TAPS` long.
    """
    q = np.asarray(tuple(q), dtype=float)
    r = np.asarray(tuple(r), dtype=float)
    if not 1 <= q.size <= MAX_TAPS or not np.all(np.isfinite(q)):
        raise ValueError(f'q must be 1..{MAX_TAPS} finite numbers, got {tuple(q)!r}')
    if not 1 <= r.size <= MAX_TAPS or not np.all(np.isfinite(r)) or r[0] != 1.0:
        raise ValueError(f'r must be 1..{MAX_TAPS} finite numbers with r[0] == 1, '
                         f'got {tuple(r)!r}')
    box = np.zeros(BOX_SIZE)
    box[BOX_ID] = set_id
    box[BOX_NQ] = q.size
    box[BOX_NR] = r.size
    box[BOX_Q:BOX_Q + q.size] = q
    box[BOX_R:BOX_R + r.size] = r
    return box


def plant_image(params: PlantParams, set_id: int) -> np.ndarray:
    """Return the plant-box image of ``params``: the id, then ``params.packed()``."""
    return np.concatenate([[float(set_id)], params.packed()])


def new_control_block() -> np.ndarray:
    """Return a fresh control block (no gains yet, nothing written)."""
    ctl = np.zeros(N_CTL, dtype=np.int64)
    ctl[TAKEN_K] = -1
    ctl[GAINS_ID] = -1
    ctl[PLANT_TAKEN_K] = -1
    return ctl


def new_history(u0: float = 0.0) -> np.ndarray:
    """Return a fresh controller and sensor state with the output ``u0`` before sample 0."""
    hist = np.zeros(H_SIZE)
    hist[H_U] = u0
    hist[H_COMMAND] = u0
    hist[H_LAST_K] = -1.0
    return hist


def counters(ctl: np.ndarray) -> Dict[str, Any]:
    """Return the control block's counters by name."""
    names = {'overflow': OVERFLOW, 'late': LATE, 'skipped': SKIPPED, 'next_k': NEXT_K,
             'taken_k': TAKEN_K, 'saturated': SATURATED, 'gains_id': GAINS_ID,
             'pickups': PICKUPS, 'cycles': CYCLES, 'torn': TORN, 'written': WRITE,
             'read': READ, 'start_ns': START_NS, 'state': STATE,
             'plant_taken_k': PLANT_TAKEN_K, 'plant_id': PLANT_ID, 'nonfinite': NONFINITE}
    return {name: int(ctl[i]) for name, i in names.items()}


__all__ = ['RECORD_DTYPE', 'MAX_TAPS', 'run_loop', 'publish', 'plant_image', 'pack_sensor',
           'pack_reference', 'pack_dither', 'coefficient_set', 'new_control_block',
           'new_history', 'counters']
