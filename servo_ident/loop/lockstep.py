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
The closed loop in lockstep through the cores alone: rig -> MIAC -> rig -> identifier.

This is what the three nodes do in lockstep (docs/design.md, "Time"), without ROS: per sample
``k`` (stamp ``k T_s``) the rig is read, the MIAC core computes the command from the position
(with the estimate of sample ``k - MODEL_LAG``, :mod:`servo_ident.loop.miac`), the rig holds
the command over the sample and returns what its D/A applied, and the identifier core takes
the pair ``(u_k, y_k)`` by stamp; the estimate it produces goes to the MIAC. Because each
core selects its inputs by stamp, the nodes give the same sequences whatever order DDS
delivers the messages in; a test compares the two bit for bit.
"""

from dataclasses import dataclass, field
from typing import Callable, List, Mapping, Optional

import numpy as np

from servo_ident.loop.identifier import IdentifierCore
from servo_ident.loop.miac import MiacCore
from servo_ident.loop.rig import Rig


@dataclass
class LockstepRecord:
    """
    What one lockstep run produced.

    ``state`` holds one :meth:`~servo_ident.loop.miac.CycleRecord.state_row` per sample;
    ``estimate_k`` the sample index of each identifier update, with its ``theta``, forgetting
    factor ``lam`` and a-priori ``error``; ``applied`` the command the rig held per sample.
    """

    state: np.ndarray
    applied: np.ndarray
    estimate_k: np.ndarray
    theta: np.ndarray
    lam: np.ndarray
    error: np.ndarray
    labels: List[str] = field(default_factory=list)


def run_lockstep(rig: Rig, identifier: IdentifierCore, miac: MiacCore, n_samples: int,
                 sample_time_ns: int,
                 events: Optional[Mapping[int, Callable[[], None]]] = None,
                 on_cycle: Optional[Callable[[int], None]] = None) -> LockstepRecord:
    """
    Run ``n_samples`` samples of the loop (module docstring) and return what it produced.

    ``events[k]`` is called before sample ``k`` is read (the demo's plant change);
    ``on_cycle(k)`` after each sample (progress).
    """
    events = dict(events or {})
    rows: List[tuple] = []
    applied: List[float] = []
    est_k: List[int] = []
    thetas: List[np.ndarray] = []
    lams: List[float] = []
    errors: List[float] = []
    for k in range(n_samples):
        event = events.get(k)
        if event is not None:
            event()
        stamp = k * sample_time_ns
        y = rig.read().position
        record = miac.step(stamp, y)
        u = rig.write(record.command)
        rows.append(record.state_row())
        applied.append(u)
        steps = list(identifier.offer_y(stamp, y)) + list(identifier.offer_u(stamp, u))
        for step in steps:
            est = step.estimate
            miac.offer_model(est)
            est_k.append(est.stamp_ns // sample_time_ns)
            thetas.append(np.array(est.theta, dtype=float))
            lams.append(est.lam)
            errors.append(step.error)
        if on_cycle is not None:
            on_cycle(k)
    n_par = len(thetas[0]) if thetas else 0
    labels = list(identifier.structure.labels)
    return LockstepRecord(np.array(rows, dtype=float).reshape(len(rows), -1),
                          np.array(applied, dtype=float), np.array(est_k, dtype=np.int64),
                          np.array(thetas, dtype=float).reshape(len(thetas), n_par),
                          np.array(lams, dtype=float), np.array(errors, dtype=float), labels)
