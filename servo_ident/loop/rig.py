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
The rig interface: what the sampling loop needs from a test stand (no ROS imports).

A rig is two calls, made once per sample ``k`` in this order (docs/design.md, "The real-time
loop": read -> update -> write)::

    sample = rig.read()          # the A/D readings at t_k
    applied = rig.write(u_k)     # the D/A holds u_k over [t_k, t_k + T_s)

:class:`SimulatedRig` implements it over :class:`~servo_ident.plant.TestStand` (docs/plant.md,
"Sampled interface"); a real stand's driver implements the same two calls over its A/D and
D/A cards. The scheduler (:mod:`servo_ident.loop.scheduler`) decides *when* the calls are
made and which stamp the sample carries; the rig only does the I/O.
"""

from dataclasses import dataclass
import math
from typing import Optional, Protocol, runtime_checkable

import numpy as np

from servo_ident.plant import Measurement, PlantParams, TestStand


@dataclass(frozen=True)
class RigSample:
    """
    One reading of the rig's transducers.

    Attributes
    ----------
    stamp_ns : int
        The rig's own time of the reading [ns] (a real rig: its acquisition clock; the
        simulated rig: the stand's simulated time ``k T_s``). The loop publishes its own
        sample-grid stamp (:mod:`servo_ident.loop.scheduler`); this one is for the rig's
        bookkeeping and for tests.
    position : float
        Piston position [m].
    velocity : float
        Piston velocity [m/s] (the simulated rig: backward difference of the position).
    force : float
        Measured load (rod) force [N].
    applied_command : float
        The normalised command (-1..1 = +-10 V) the D/A has been holding up to this reading:
        the value the previous :meth:`Rig.write` returned, 0.0 before the first write.
    pressure_a, pressure_b : float
        Chamber pressures [Pa]; NaN on a rig without pressure transducers.

    """

    stamp_ns: int
    position: float
    velocity: float
    force: float
    applied_command: float
    pressure_a: float = math.nan
    pressure_b: float = math.nan


@runtime_checkable
class Rig(Protocol):
    """The two calls a sampling loop makes on a test stand, once per sample."""

    def read(self) -> RigSample:
        """
        Return the readings of the current sample.

        Calling it again before :meth:`write` returns the same reading (one A/D conversion
        per sample).
        """

    def write(self, command: float) -> float:
        """
        Hold ``command`` (finite, normalised -1..1) on the valve until the next sample.

        Returns the value actually held (after the D/A's saturation and quantisation) and
        ends the current sample: the next :meth:`read` is the next sample's.
        """


class SimulatedRig:
    """
    The rig interface over the simulated stand (:class:`~servo_ident.plant.TestStand`).

    ``read`` is :meth:`TestStand.measure`, ``write`` is :meth:`TestStand.step`: a loop of
    ``read``/``write`` is the stand's own loop, step for step and with the same noise.
    """

    def __init__(self, stand: TestStand) -> None:
        self._stand = stand
        self._applied = 0.0
        self._last: Optional[Measurement] = None

    @classmethod
    def build(cls, params: Optional[PlantParams] = None, seed: int = 0,
              x0: Optional[np.ndarray] = None) -> 'SimulatedRig':
        """Return a rig over a new ``TestStand(params, seed, x0)``."""
        return cls(TestStand(params, seed=seed, x0=x0))

    @property
    def stand(self) -> TestStand:
        """Return the simulated test stand: its state, parameters and run-time changes."""
        return self._stand

    @property
    def last(self) -> Optional[Measurement]:
        """Return the stand's full record of the last completed sample (None before one)."""
        return self._last

    def read(self) -> RigSample:
        """Return the stand's readings of the current sample (docs/plant.md, sampled)."""
        m = self._stand.measure()
        return RigSample(stamp_ns=int(round(m.t * 1e9)), position=m.position,
                         velocity=m.velocity, force=m.force, applied_command=self._applied,
                         pressure_a=m.pressure_a, pressure_b=m.pressure_b)

    def write(self, command: float) -> float:
        """Apply ``command`` over one sample (RK4) and return the D/A output held."""
        self._last = self._stand.step(command)
        self._applied = self._last.applied_command
        return self._applied
