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
The MIAC attached to the compiled loop: the 1 kHz layout without ROS (docs/design.md).

docs/design.md, "The real-time loop": sample -> PID step -> command is a direct call in
one loop thread at absolute deadlines (:class:`~servo_ident.loop.runner.RealtimeRunner`,
the MIAC core's reference, dither, limits and gains compiled in); the identifier and the
redesign run beside it and hand new gains over at a cycle boundary (the runner's seqlock
gains box). :class:`AttachedLoop` is that "beside": :meth:`AttachedLoop.drain` takes the
records the loop wrote since the last call and, per record in sample order,

1. offers ``(stamp, position)`` then ``(stamp, applied)`` to the
   :class:`~servo_ident.loop.identifier.IdentifierCore` (when one is attached; as
   :func:`~servo_ident.loop.lockstep.run_lockstep` does), and its estimates to the
   :class:`~servo_ident.loop.miac.MiacCore`;
2. runs the MIAC's redesign for that sample (:meth:`MiacCore.redesign_after`): the
   supervisor on the newest estimate, for every ``redesign_every``-th sample (by ``k``;
   1: every sample, as the MIAC node does; the supervisor's ``trust_cycles`` and
   ``max_rel_change`` count redesigns). With ``overrun_skip`` a record more than
   ``drain_period_ns`` older than the newest of its batch was queued behind a slow drain:
   its redesign is skipped (counted), as the node skips the redesign of a queued joint
   state;

and then hands the design to the loop when it changed (:meth:`RealtimeRunner.set_gains`;
the loop takes it at its next cycle, so the gains take effect one drain later than in the
MIAC node). The records keep the id of the gains that computed them; :attr:`designs` maps
every id to its design, radius and source.

Health (plant /diagnostics): :class:`~servo_ident.loop.scheduler.HealthMonitor` over the
records: a record flagged late (the loop woke more than one period after the deadline)
counts late, a gap in ``k`` counts its samples skipped; the same thresholds as the Python
loop. The command latency of a sample is ``wake_ns + compute_ns`` (the loop reads the sample
after its wake-up and writes the command at the end of the cycle); its distribution goes
into a :class:`~servo_ident.loop.latency.LatencyHistogram` (:meth:`AttachedLoop.summary`:
p50 / p99 / max).

Time: stamps are ``stamp_origin_ns + k T`` (the caller's clock at sample 0, e.g. ROS time;
the loop's own deadlines are on CLOCK_MONOTONIC); the cores see those stamps.
"""

from dataclasses import dataclass
import math
from typing import Any, Dict, List, Mapping, Optional

import numpy as np

from servo_ident.control.design import Design
from servo_ident.loop import realtime as rt
from servo_ident.loop.identifier import IdentifierCore, Step
from servo_ident.loop.latency import LatencyHistogram
from servo_ident.loop.miac import MiacCore, reference_generator
from servo_ident.loop.runner import RealtimeRunner
from servo_ident.loop.scheduler import HealthMonitor, HealthThresholds
from servo_ident.plant.params import PlantParams


@dataclass(frozen=True)
class GainsSet:
    """A coefficient set handed to the loop: the design, and the core's radius and source."""

    design: Design
    radius: float
    source: str


@dataclass
class Drained:
    """What one :meth:`AttachedLoop.drain` took: the records and the identifier's updates."""

    records: np.ndarray
    steps: List[Step]
    stamp_offset_ns: int
    """Add to a record's ``stamp_ns`` (CLOCK_MONOTONIC) for its stamp on the caller's clock."""

    def stamps(self) -> np.ndarray:
        """Return the records' stamps [ns] on the caller's clock."""
        return self.records['stamp_ns'] + self.stamp_offset_ns


class AttachedLoop:
    """
    The compiled loop closed by ``miac``'s law, with the identifier and the redesign beside.

    Parameters
    ----------
    params : PlantParams
        The simulated stand; ``sample_time`` is the loop's period and must equal the MIAC's
        (and the identifier's, unless 0).
    miac : MiacCore
        Realtime sync; its reference, dither, mode and limits are compiled into the loop and
        its design is the first gains.
    identifier : IdentifierCore, optional
        Fed with every record (None: the estimates come from elsewhere, offered to ``miac``).
    seed, x0 : as :class:`RealtimeRunner`.
    thresholds : HealthThresholds
        Of the health level (the plant's ``health_*`` parameters).
    drain_period_ns : int
        How often the caller drains [ns]; the queued-record limit of ``overrun_skip``.
    overrun_skip : bool
        Skip the redesign of queued records (module docstring).
    redesign_every : int
        Redesign for every n-th sample (module docstring).
    priority : int or None
        SCHED_FIFO priority of the loop thread (None: do not ask).
    ring_capacity : int
        Records the ring holds between two drains.

    """

    def __init__(self, params: PlantParams, miac: MiacCore,
                 identifier: Optional[IdentifierCore] = None, *, seed: int = 0, x0=None,
                 thresholds: HealthThresholds = HealthThresholds(),
                 drain_period_ns: int = 10_000_000, overrun_skip: bool = True,
                 redesign_every: int = 1, priority: Optional[int] = 80,
                 ring_capacity: int = 1 << 16) -> None:
        problem = attach_problem(params, miac.config,
                                 identifier.config if identifier is not None else None)
        if problem:
            raise ValueError(problem)
        cfg = miac.config
        self.miac = miac
        self.identifier = identifier
        self.runner = RealtimeRunner(params, seed=seed, x0=x0,
                                     generator=reference_generator(cfg), gains=miac.design,
                                     mode=cfg['mode'], u_min=cfg['u_min'],
                                     u_max=cfg['u_max'], ring_capacity=ring_capacity,
                                     priority=priority)
        self.period_ns = self.runner.period_ns
        self.drain_period_ns = int(drain_period_ns)
        self.overrun_skip = bool(overrun_skip)
        if isinstance(redesign_every, bool) or not isinstance(redesign_every, int) \
                or redesign_every < 1:
            raise ValueError(f'redesign_every must be a positive integer, got '
                             f'{redesign_every!r}')
        self.redesign_every = redesign_every
        self.health = HealthMonitor(thresholds)
        self.designs: Dict[int, GainsSet] = {0: GainsSet(miac.design, miac.radius,
                                                         miac.source)}
        self._sent = miac.design
        self.stamp_origin_ns = 0
        self._last_k = -1
        self.latency = LatencyHistogram()
        self.n_records = 0
        self.last_record: Optional[np.void] = None

    # -- real time ------------------------------------------------------------------------

    def start(self, stamp_origin_ns: int = 0) -> None:
        """Start the loop thread; sample 0's stamp is ``stamp_origin_ns`` (caller's clock)."""
        self.stamp_origin_ns = int(stamp_origin_ns)
        self.runner.start()

    def stop(self) -> Dict[str, Any]:
        """Stop the loop thread (after the cycle in progress); return its counters."""
        return self.runner.stop() if self.runner.running else self.runner.counters

    @property
    def running(self) -> bool:
        """Return True while the loop thread runs."""
        return self.runner.running

    # -- beside the loop ------------------------------------------------------------------

    def sync_gains(self) -> Optional[int]:
        """Hand the MIAC's design to the loop if it is not the one last handed; its id."""
        design = self.miac.design
        if design is self._sent:
            return None
        self._sent = design
        gains_id = self.runner.set_gains(design)
        self.designs[gains_id] = GainsSet(design, self.miac.radius, self.miac.source)
        return gains_id

    def drain(self) -> Drained:
        """Take the new records, feed the identifier and the redesign (module docstring)."""
        self.sync_gains()            # a run-time change of the MIAC's gains or rule
        rows = self.runner.drain()
        steps: List[Step] = []
        if rows.size:
            self._account(rows)
            ident, miac = self.identifier, self.miac
            origin = self.stamp_offset_ns
            newest = int(rows['k'][-1])
            queued = (self.drain_period_ns // self.period_ns) if self.overrun_skip else None
            every = self.redesign_every
            for k, stamp, y, u, flags in zip(rows['k'].tolist(), rows['stamp_ns'].tolist(),
                                             rows['position'].tolist(),
                                             rows['applied'].tolist(),
                                             rows['flags'].tolist()):
                stamp += origin
                if ident is not None:
                    new = list(ident.offer_y(stamp, y)) + list(ident.offer_u(stamp, u))
                    for step in new:
                        miac.offer_model(step.estimate)
                    steps.extend(new)
                overrun = queued is not None and newest - k > queued
                miac.redesign_after(stamp, bool(flags & rt.FLAG_SATURATED),
                                    redesign=k % every == 0 and not overrun, overrun=overrun)
            self.sync_gains()
        return Drained(rows, steps, self.stamp_offset_ns)

    @property
    def stamp_offset_ns(self) -> int:
        """Return what turns the loop's deadlines into stamps on the caller's clock."""
        return self.stamp_origin_ns - int(self.runner.counters['start_ns'])

    def _account(self, rows: np.ndarray) -> None:
        """Health (late flags, gaps in k) and the latency histogram of new records."""
        ks = rows['k']
        gaps = np.diff(np.concatenate(([self._last_k], ks))) - 1
        if self._last_k < 0:
            gaps[0] = ks[0]
        late = (rows['flags'] & rt.FLAG_LATE) != 0
        health = self.health
        for gap, is_late in zip(gaps.tolist(), late.tolist()):
            if gap > 0:
                health.record_skipped(gap)
            health.record(is_late)
        self._last_k = int(ks[-1])
        self.latency.add(rows['wake_ns'] + rows['compute_ns'])
        self.n_records += rows.size
        self.last_record = rows[-1]

    # -- figures --------------------------------------------------------------------------

    def summary(self) -> Dict[str, Any]:
        """Return the run's figures: samples, late, skipped, latency [us], scheduler."""
        c = self.runner.counters
        samples = c['next_k']
        return {'loop': 'compiled', 'rate_hz': 1e9 / self.period_ns, 'sample': samples,
                'cycles': c['cycles'], 'late_commands': c['late'],
                'skipped_samples': c['skipped'],
                'late_fraction': c['late'] / samples if samples else 0.0,
                'overflow': c['overflow'], 'torn': c['torn'], 'records': self.n_records,
                **self.latency.figures(), 'gains_id': c['gains_id'],
                'gains_taken_k': c['taken_k'], 'scheduler': c['scheduler']}


def attach_problem(params: PlantParams, miac: Mapping[str, Any],
                   identifier: Optional[Mapping[str, Any]] = None) -> Optional[str]:
    """Return why these cores cannot run on one compiled loop, or None when they can."""
    ts = params.sample_time
    if miac['sync'] != 'realtime':
        return (f"the compiled loop runs in real time: the MIAC's sync must be realtime, got "
                f"{miac['sync']!r}")
    if not math.isclose(miac['sample_time'], ts, rel_tol=1e-12):
        return (f"the MIAC's sample_time ({miac['sample_time']:g} s) must be the plant's "
                f'({ts:g} s)')
    if identifier is not None and identifier['sample_time'] != 0.0 \
            and not math.isclose(identifier['sample_time'], ts, rel_tol=1e-12):
        return (f"the identifier's sample_time ({identifier['sample_time']:g} s) must be the "
                f"plant's ({ts:g} s) or 0")
    try:
        reference_generator(miac)
        rt.pack_reference(reference_generator(miac).reference_signal)
        rt.pack_dither(reference_generator(miac).dither_signal)
    except ValueError as exc:
        return str(exc)
    return None
