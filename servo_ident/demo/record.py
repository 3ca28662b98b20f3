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

"""One recorded run (:class:`Trace`) and the ROS recorder that fills it."""

from dataclasses import dataclass, field
import math
import time
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from servo_ident.demo.scenarios import COLUMNS, DemoError, READER_DEPTH
from servo_ident.loop.estimate import from_fields


@dataclass
class Trace:
    """
    One recorded run.

    Attributes
    ----------
    label : str
        ``'miac'`` or ``'fixed'``.
    state : numpy.ndarray
        ``/servo/miac/state`` rows, one per control cycle (:data:`COLUMNS`).
    theta, lam, error : numpy.ndarray
        The identifier's outputs, one row per update; ``theta_k`` is the index of the sample
        each estimate came from (its stamp over the sample time).
    status : dict
        The MIAC's last ``/diagnostics`` key/values.
    wall : float
        Wall seconds from the first to the last recorded cycle.
    change_time : float
        Sample time at which the plant change was requested (nan: none).

    """

    label: str
    state: np.ndarray
    theta_k: np.ndarray
    theta: np.ndarray
    lam: np.ndarray
    error: np.ndarray
    theta_labels: List[str]
    status: Dict[str, str]
    wall: float
    change_time: float
    extra: Dict[str, Any] = field(default_factory=dict)

    def column(self, name: str) -> np.ndarray:
        """Return one column of the state by name."""
        return self.state[:, COLUMNS.index(name)]

    @property
    def loop_rate(self) -> float:
        """Return control cycles per wall second."""
        return (len(self.state) - 1) / self.wall if self.wall > 0 else math.nan

    def theta_before(self, t: float) -> Optional[np.ndarray]:
        """Return the last theta that arrived before sample time ``t`` (None if none)."""
        if not len(self.theta):
            return None
        times = self.column('time')
        k = int(np.searchsorted(times, t))
        idx = int(np.searchsorted(self.theta_k, k, side='right')) - 1
        return None if idx < 0 else self.theta[idx]

    def theta_mean(self, t0: float, t1: float) -> Optional[np.ndarray]:
        """Return the mean theta of the updates that arrived in ``[t0, t1)`` (None if none)."""
        times = self.column('time')
        k0, k1 = int(np.searchsorted(times, t0)), int(np.searchsorted(times, t1))
        inside = (self.theta_k >= k0) & (self.theta_k < k1)
        return self.theta[inside].mean(axis=0) if np.any(inside) else None


class Recorder:
    """Record the MIAC state, the identifier outputs and the last MIAC status on ``node``."""

    def __init__(self, node, sample_time: float = 1e-3) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64, Float64MultiArray
        self._ts_ns = int(round(sample_time * 1e9))
        qos = QoSProfile(depth=READER_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        self.rows: List[Sequence[float]] = []
        self.theta: List[Sequence[float]] = []
        self.theta_k: List[int] = []
        self.theta_labels: List[str] = []
        self.lam: List[float] = []
        self.error: List[float] = []
        self.status: Dict[str, str] = {}
        self.statuses: Dict[str, Dict[str, str]] = {}
        self.first_wall = math.nan
        self.last_wall = math.nan
        node.create_subscription(Float64MultiArray, '/servo/miac/state', self._on_state, qos)
        node.create_subscription(JointState, '/servo/ident/model', self._on_model, qos)
        node.create_subscription(Float64, '/servo/ident/error',
                                 lambda m: self.error.append(m.data), qos)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, qos)

    @property
    def time(self) -> float:
        """Return the sample time of the last recorded cycle (-inf before the first)."""
        return self.rows[-1][0] if self.rows else -math.inf

    def _on_state(self, msg) -> None:
        now = time.monotonic()
        if not self.rows:
            self.first_wall = now
        self.last_wall = now
        self.rows.append(msg.data.tolist())

    def _on_model(self, msg) -> None:
        from servo_ident.nodes.common import stamp_to_ns
        est, _ = from_fields(stamp_to_ns(msg.header.stamp), msg.name, msg.position)
        if est is None:
            return
        if not self.theta_labels:
            self.theta_labels = list(msg.name[:est.na + est.nb])
        self.theta.append(est.theta.tolist())
        self.theta_k.append(est.stamp_ns // self._ts_ns)
        self.lam.append(est.lam)

    def _on_diagnostics(self, msg) -> None:
        for s in msg.status:
            fields = {kv.key: kv.value for kv in s.values}
            fields['_message'] = s.message
            self.statuses[s.name] = fields
            if s.name == 'miac: controller':
                self.status = fields

    def trace(self, label: str, change_time: float, duration: float) -> Trace:
        """Return the recording as a :class:`Trace`, cut at ``duration``."""
        state = np.array(self.rows, dtype=float).reshape(-1, len(COLUMNS))
        keep = state[:, 0] < duration - 1e-9 if len(state) else np.zeros(0, bool)
        n = int(np.count_nonzero(keep))
        state = state[keep]
        k = np.array(self.theta_k, dtype=int)
        m = int(np.count_nonzero(k < n))   # the estimates of the recorded samples
        m_all = min(m, len(self.lam), len(self.error))
        if m_all == 0:
            raise DemoError(f'{label}: no identified model was recorded')
        theta = np.array(self.theta[:m_all], dtype=float).reshape(m_all, -1)
        labels = self.theta_labels or [f'theta{i + 1}' for i in range(theta.shape[1])]
        wall = self.last_wall - self.first_wall if len(state) > 1 else math.nan
        plant = self.statuses.get('plant: test stand', {})
        keys = ('lockstep_timeouts', 'commands', 'nonfinite_dropped', 'watchdog_trips')
        extra = {key: parsed(plant[key]) for key in keys if key in plant}
        return Trace(label, state, k[:m_all], theta, np.array(self.lam[:m_all]),
                     np.array(self.error[:m_all]), labels, dict(self.status), wall,
                     change_time, {'plant': extra})


def parsed(text: str):
    """Return a diagnostics value as int or float when it is one, else the text."""
    try:
        value = float(text)
    except ValueError:
        return text
    return int(value) if value.is_integer() and 'e' not in text and '.' not in text \
        else value
