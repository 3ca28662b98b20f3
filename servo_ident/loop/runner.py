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
:class:`RealtimeRunner`: the compiled loop (:mod:`.realtime`) on its own thread.

The loop runs as one ``nogil`` call for the whole run; Python talks to it only through
shared arrays: :meth:`RealtimeRunner.set_gains` writes the gains box (seqlock),
:meth:`RealtimeRunner.drain` takes the records written since the last drain,
:meth:`RealtimeRunner.stop` raises the stop flag. The identifier, the redesign and the
telemetry publishers run beside it, in other threads, at their own pace (docs/design.md,
"The real-time loop").

:meth:`RealtimeRunner.replay` runs the SAME compiled cycle without sleeping, on the calling
thread, with gain changes at given samples and optionally a fake wake-up lateness per cycle:
for tests, and to regenerate a run exactly.

SCHED_FIFO: the loop thread asks for ``os.SCHED_FIFO`` at ``priority`` for itself and keeps
the default policy when that is not permitted; :attr:`RealtimeRunner.scheduler` says which.
"""

import os
import threading
import time
from typing import Any, Dict, Mapping, Optional, Sequence, Union

import numpy as np

from servo_ident.control.design import Design
from servo_ident.loop import realtime as rt
from servo_ident.plant.params import PlantParams
from servo_ident.plant.stand import TestStand
from servo_ident.reference import ReferenceGenerator

MODES = ('closed_loop', 'open_loop')

#: Plant parameters that cannot change while the loop runs: the sampling, the converters and
#: transducers (the loop's sensor block) and the state's layout.
FIXED_PARAMS = ('sample_time', 'substeps', 'dac_bits', 'adc_bits', 'position_range',
                'position_noise', 'force_range', 'force_noise', 'pressure_range',
                'pressure_noise')

Gains = Union[Design, Sequence[float]]


def _coefficients(gains: Gains, r: Optional[Sequence[float]]):
    """Return ``(q, r)`` of a Design or of a ``q`` sequence (``r`` default ``(1.0,)``)."""
    if isinstance(gains, Design):
        if r is not None:
            raise ValueError('give r inside the Design, not beside it')
        return gains.q, gains.r
    return gains, (1.0,) if r is None else r


class RealtimeRunner:
    """
    The simulated stand closed by the MIAC's PID law in one compiled loop (module docstring).

    Parameters
    ----------
    params : PlantParams, optional
        The stand (default set); its ``sample_time`` is the loop's period.
    seed : int
        Measurement-noise seed (the same sequence as ``TestStand(params, seed)``).
    x0 : array_like, optional
        Initial state (default: ``TestStand``'s, mid-stroke at rest).
    generator : ReferenceGenerator, optional
        Reference and dither (default: a zero reference without dither).
    gains : Design or sequence of float, optional
        The first controller (``q``, with ``r``); id 0. Required in closed loop.
    r : sequence of float, optional
        ``R~`` when ``gains`` is a ``q`` sequence.
    mode : str
        ``'closed_loop'`` (``u = PID(r, y)``) or ``'open_loop'`` (``u = r``).
    u_min, u_max : float
        Command limits (normalised valve command).
    u0 : float
        PID output before the first sample.
    ring_capacity : int
        Records the ring holds between two drains.
    priority : int or None
        SCHED_FIFO priority to ask for (None: do not ask).

    """

    def __init__(self, params: Optional[PlantParams] = None, *, seed: int = 0, x0=None,
                 generator: Optional[ReferenceGenerator] = None,
                 gains: Optional[Gains] = None, r: Optional[Sequence[float]] = None,
                 mode: str = 'closed_loop', u_min: float = -1.0, u_max: float = 1.0,
                 u0: float = 0.0, ring_capacity: int = 1 << 16,
                 priority: Optional[int] = 80) -> None:
        stand = TestStand(params, seed=seed, x0=x0)   # validates params, seed and x0
        self.params = stand.params
        if mode not in MODES:
            raise ValueError(f'mode must be one of {", ".join(MODES)}, got {mode!r}')
        if not (np.isfinite(u_min) and np.isfinite(u_max) and u_min < u_max):
            raise ValueError(f'u_min must be < u_max, both finite, got {u_min!r}, {u_max!r}')
        if not np.isfinite(u0):
            raise ValueError(f'u0 must be finite, got {u0!r}')
        if isinstance(ring_capacity, bool) or not isinstance(ring_capacity, int) \
                or ring_capacity < 1:
            raise ValueError(f'ring_capacity must be a positive integer, got {ring_capacity!r}')
        if mode == 'closed_loop' and gains is None:
            raise ValueError('closed loop needs the first gains')
        generator = ReferenceGenerator('sine', amplitude=0.0) if generator is None else generator
        self.mode = mode
        self.period_ns = round(self.params.sample_time * 1e9)
        self._x = stand.state
        self._packed = self.params.packed()
        self._sensor = rt.pack_sensor(self.params)
        self._rng = np.random.default_rng(int(seed))
        self._ref, self._lines = rt.pack_reference(generator.reference_signal)
        self._dither, self._bits, self._seed = rt.pack_dither(generator.dither_signal)
        self._u_min, self._u_max = float(u_min), float(u_max)
        self._ctl = rt.new_control_block()
        self._box = np.zeros(rt.BOX_SIZE)
        self._pbox = rt.plant_image(self.params, 0)
        self._plant_id = 0
        self._active = np.zeros(rt.BOX_SIZE)
        self._ring = np.zeros(ring_capacity, dtype=rt.RECORD_DTYPE)
        self._hist = rt.new_history(min(max(float(u0), self._u_min), self._u_max))
        self._priority = priority
        self._lock = threading.Lock()
        self._drain_lock = threading.Lock()
        self._next_id = 0
        self._thread: Optional[threading.Thread] = None
        self._error: Optional[BaseException] = None
        self.scheduler = 'not started'
        self.native_id: Optional[int] = None
        if gains is not None:
            self.set_gains(gains, r)
        self._warm_up()

    # ------------------------------------------------------------------ shared state
    def set_gains(self, gains: Gains, r: Optional[Sequence[float]] = None) -> int:
        """
        Hand the controller ``gains`` (a Design, or ``q`` with ``r``) to the loop; return its id.

        The loop takes it at the start of its next cycle (``counters['taken_k']``); a set
        written over before the loop saw it is superseded. ValueError (with the reason) for
        non-finite, non-monic or over-long coefficients.
        """
        q, r = _coefficients(gains, r)
        with self._lock:
            image = rt.coefficient_set(q, r, self._next_id)
            rt.publish(self._ctl, rt.SEQ, self._box, image)
            self._next_id += 1
            return self._next_id - 1

    def set_plant_params(self, **changes: Any) -> PlantParams:
        """
        Change the simulated stand's parameters from the next sample on; return the new set.

        As ``TestStand.set_params`` between two steps (the state carries over); the loop
        takes them before its next read (``counters['plant_taken_k']``). ValueError for an
        invalid value, for a field of :data:`FIXED_PARAMS`, and for switching the regulated
        supply on or off (the state's layout); the stand is then left as it was.
        """
        with self._lock:
            new = self._checked_params(changes)
            self._plant_id += 1
            rt.publish(self._ctl, rt.PLANT_SEQ, self._pbox, rt.plant_image(new, self._plant_id))
            self.params = new
            return new

    def plant_params_problem(self, **changes: Any) -> Optional[str]:
        """Return why :meth:`set_plant_params` would refuse ``changes``, or None."""
        try:
            self._checked_params(changes)
        except ValueError as exc:
            return str(exc)
        return None

    def _checked_params(self, changes: Mapping[str, Any]) -> PlantParams:
        """Return the parameters with ``changes``, or raise ValueError (the reason)."""
        fixed = sorted(set(changes) & set(FIXED_PARAMS))
        if fixed:
            raise ValueError(f'{", ".join(fixed)} cannot change while the loop runs')
        new = self.params.replace(**changes)
        if new.n_states != self.params.n_states:
            raise ValueError('the regulated supply cannot be switched on or off in the loop')
        return new

    def drain(self) -> np.ndarray:
        """Return the records written since the last call, oldest first, as ``RECORD_DTYPE``."""
        with self._drain_lock:
            ctl = self._ctl
            write = int(ctl[rt.WRITE])
            read = int(ctl[rt.READ])
            rows = self._ring[np.arange(read, write) % self._ring.shape[0]]
            ctl[rt.READ] = write
            return rows

    @property
    def counters(self) -> Dict[str, Any]:
        """Return the loop's counters by name: late, skipped, overflow, taken_k, gains_id, ..."""
        out = rt.counters(self._ctl)
        out['scheduler'] = self.scheduler
        return out

    @property
    def state(self) -> np.ndarray:
        """Return a copy of the plant state: consistent only while the loop is not running."""
        return self._x.copy()

    def thread_cpu_ns(self) -> Optional[int]:
        """Return the CPU time the loop thread has used [ns], or None when it is not running."""
        if not self.running:
            return None
        try:
            return time.clock_gettime_ns(time.pthread_getcpuclockid(self._thread.ident))
        except (AttributeError, OSError):  # the thread ended meanwhile, or no such clock
            return None

    @property
    def running(self) -> bool:
        """Return True while the loop thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    # ------------------------------------------------------------------ real time
    def start(self, start_ns: Optional[int] = None) -> None:
        """
        Start the loop thread; sample 0 is due at ``start_ns`` (CLOCK_MONOTONIC ns).

        Default: the next sample is due one period after the loop thread begins (after a
        replay, stamps then continue from that sample). A runner starts once.
        """
        if self._thread is not None:
            raise RuntimeError('the loop has already been started')
        self._ctl[rt.START_NS] = 0 if start_ns is None else int(start_ns)
        self._thread = threading.Thread(target=self._thread_main, name='servo_ident_rt',
                                        daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> Dict[str, Any]:
        """Raise the stop flag, join the thread, and return the counters."""
        self._ctl[rt.STOP] = 1
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise RuntimeError(f'the loop did not stop within {timeout} s')
        if self._error is not None:
            raise RuntimeError('the loop thread failed') from self._error
        return self.counters

    def _thread_main(self) -> None:
        """Ask for SCHED_FIFO, then run the compiled loop until the stop flag."""
        self.native_id = threading.get_native_id()
        self.scheduler = self._set_scheduler()
        try:
            self._run(-1, True)
        except Exception as exc:  # handed to stop()
            self._error = exc

    def _set_scheduler(self) -> str:
        """Return the policy the loop thread runs under, SCHED_FIFO when permitted."""
        if self._priority is None or not hasattr(os, 'sched_setscheduler'):
            return 'SCHED_OTHER'
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(self._priority)))
        except (OSError, ValueError) as exc:
            return f'SCHED_OTHER (SCHED_FIFO {self._priority} refused: {exc.strerror or exc})'
        return f'SCHED_FIFO {self._priority}'

    def __enter__(self) -> 'RealtimeRunner':
        """Return the runner (``with RealtimeRunner(...) as loop: loop.start() ...``)."""
        return self

    def __exit__(self, *exc) -> None:
        """Stop the loop thread if it was started."""
        if self._thread is not None:
            self.stop()

    # ------------------------------------------------------------------ replay
    def replay(self, n_samples: int, changes: Optional[Mapping[int, Gains]] = None,
               fake_late: Optional[Sequence[int]] = None, *, start_ns: Optional[int] = None,
               plant_changes: Optional[Mapping[int, Mapping[str, Any]]] = None,
               drain: bool = True) -> np.ndarray:
        """
        Run ``n_samples`` cycles of the same compiled loop without sleeping; return records.

        ``changes`` maps a sample index to the gains that take effect at that sample (a
        Design or ``(q, r)``; ids follow on from :meth:`set_gains`'), ``plant_changes`` a
        sample index to :meth:`set_plant_params` keywords (cumulative). ``fake_late[i]`` is
        the wake-up lateness [ns] cycle ``i`` pretends to have (late policy: module
        docstring of :mod:`.realtime`). ``start_ns`` sets sample 0's deadline (stamps are
        ``start_ns + k T``; default 0, or what an earlier run set). With ``drain=False`` the
        cycles run in one call and the records stay in the ring (an empty array is returned),
        as when the consumer falls behind. Not while the loop thread runs.
        """
        if self.running:
            raise RuntimeError('replay while the loop thread runs')
        if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 0:
            raise ValueError(f'n_samples must be a non-negative integer, got {n_samples!r}')
        keys = sorted((changes or {}).keys())
        images = []
        for k in keys:
            value = changes[k]
            q, r = _coefficients(value, None) if isinstance(value, Design) else value
            images.append(rt.coefficient_set(q, r, self._next_id))
            self._next_id += 1
        sched_k = np.array(keys, dtype=np.int64)
        sched_box = np.array(images).reshape(len(keys), rt.BOX_SIZE)
        pkeys = sorted((plant_changes or {}).keys())
        pimages = []
        for k in pkeys:
            self.params = self._checked_params(plant_changes[k])
            self._plant_id += 1
            pimages.append(rt.plant_image(self.params, self._plant_id))
        plant = (np.array(pkeys, dtype=np.int64),
                 np.array(pimages).reshape(len(pkeys), self._pbox.size))
        late = np.asarray(fake_late if fake_late is not None else (), dtype=np.int64)
        if start_ns is not None:
            self._ctl[rt.START_NS] = int(start_ns)
        if not drain:
            self._run(n_samples, False, (sched_k, sched_box), late, plant)
            return np.zeros(0, rt.RECORD_DTYPE)
        out = []
        done = 0
        step = self._ring.shape[0]
        while done < n_samples:
            n = min(step, n_samples - done)
            self._run(n, False, (sched_k, sched_box), late[done:done + n], plant)
            out.append(self.drain())
            done += n
        return np.concatenate(out) if out else np.zeros(0, rt.RECORD_DTYPE)

    # ------------------------------------------------------------------ internals
    def _run(self, n_max: int, realtime: bool, gains_schedule=None, fake_late=None,
             plant_schedule=None) -> int:
        """Call the compiled loop on this runner's arrays (schedules: ``(k, images)``)."""
        sched_k, sched_box = gains_schedule or (np.zeros(0, np.int64),
                                                np.zeros((0, rt.BOX_SIZE)))
        psched_k, psched_box = plant_schedule or (np.zeros(0, np.int64),
                                                  np.zeros((0, self._pbox.size)))
        if fake_late is None:
            fake_late = np.zeros(0, np.int64)
        return rt.run_loop(self._ctl, self._box, self._active, self._ring, self._hist,
                           self._x, self._packed, self.params.substep, self.params.substeps,
                           self._sensor, self._rng, self._ref, self._lines, self._dither,
                           self._bits, self._seed, self._u_min, self._u_max,
                           self.mode == 'closed_loop', self.period_ns, n_max, realtime,
                           sched_k, sched_box, fake_late, self._pbox, psched_k, psched_box)

    def _warm_up(self) -> None:
        """Compile (or load) the loop for these argument types with a zero-cycle run."""
        self._run(0, False)
