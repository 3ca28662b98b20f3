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
The closed-loop demo: plant + identifier + MIAC, then the same scenario with a fixed PID.

    servo-ident demo --out-dir demo_out [--duration 20] [--scenario pressure_drop]
                     [--processes] [--bag BAG]

Both runs use ``config/demo.yaml`` (one section per node) with the plant in lockstep:

1. **MIAC**: the position follows the paper's sine around mid-stroke with a small PRBS
   dither on the command; at ``change_time`` the plant changes inside plant.md's ranges
   (default ``pressure_drop``: load mass 100 -> 300 kg and supply 10 -> 4 MPa).
2. **Fixed PID**: the same rule and design targets applied once to the model the identifier
   had at the end of the nominal phase of run 1 (``tuning: model``), then frozen; the same
   reference, dither, noise seed and plant change. This is the honest baseline: designed on
   the same data, with the same rule, never detuned.

In-process (default) all nodes share one context and executor
(``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF``: isolated); ``--processes`` runs them as three
processes (``python -m servo_ident.nodes.<node>``) on a fresh ``ROS_DOMAIN_ID`` with
``LOCALHOST`` discovery and records from this process. Written to ``--out-dir``:
``tracking.png`` (position vs reference, error, sliding RMS), ``command.png``, ``gains.png``
(gains, predicted pole radius, decision source), the paper's figures of the identifier in
both runs ``theta.png`` (theta-hat), ``lambda.png`` (the forgetting factor), ``errors.png``
(``|e|`` and its autocorrelation), ``summary.json`` (:func:`summarise`) and ``traces.npz``
(the recorded arrays).

``--bag BAG`` records the runs as rosbag2 (sqlite3, :mod:`servo_ident.recording`) through
the nodes' ``record`` parameter, every message each node publishes from the first sample
(``/clock`` excepted): in-process, ``BAG`` is one bag of the MIAC run with every topic and
``BAG/fixed_pid`` one of the fixed-PID run; with ``--processes`` each process writes its
own bag, ``BAG/plant``, ``BAG/identifier``, ``BAG/miac`` and ``BAG/fixed_pid/<node>``.
``servo-ident identify BAG --u /servo/applied_command:position[0] --y
/servo/joint_states:position[0] --method awrls --order 3`` (``BAG/plant`` with
``--processes``) then reproduces the identifier's on-line theta exactly.

Why the change matters for a position servo: the valve flow gain grows with
``sqrt(p_S - p_L)``, so the velocity gain of the cylinder (the integrator of the position
loop) falls to about 0.65 of nominal at 4 MPa, and the fixed PID's loop gain with it: its
crossover drops and, with integral action on an integrating plant, the error of a sine
grows about as the inverse of the loop gain. The hydraulic natural frequency
``w_h^2 = (beta/m)(A_A^2/V_A + A_B^2/V_B)`` falls with ``sqrt(1/m)`` (59 -> 34 Hz), which
lowers the gain the resonance allows. The MIAC re-identifies the slower, weaker plant and
restores the designed closed-loop poles.
"""

import argparse
from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence

import numpy as np


def _default_params() -> Path:
    """Return config/demo.yaml of the source tree, or of the installed package share."""
    source = Path(__file__).resolve().parents[1] / 'config' / 'demo.yaml'
    if source.exists():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('servo_ident')) / 'config' / 'demo.yaml'
    except Exception:          # no ament index (plain pip install): report the source path
        return source


DEFAULT_PARAMS = _default_params()

#: Plant changes at ``change_time`` (PlantParams fields), all inside plant.md's ranges.
SCENARIOS = {
    'pressure_drop': {'mass': 300.0, 'supply_pressure': 4e6},
    'pressure_rise': {'mass': 300.0, 'supply_pressure': 20e6},
    'mass': {'mass': 300.0},
    'none': {},
}
SCENARIO_TEXT = {
    'pressure_drop': 'load mass 100 -> 300 kg, supply 10 -> 4 MPa: velocity gain ~0.65x, '
                     'resonance 59 -> 34 Hz',
    'pressure_rise': 'load mass 100 -> 300 kg, supply 10 -> 20 MPa: velocity gain ~1.4x '
                     'while the resonance falls to 34 Hz (the fixed loop loses its margin)',
    'mass': 'load mass 100 -> 300 kg: resonance 59 -> 34 Hz, velocity gain unchanged',
    'none': 'no change (nominal plant throughout)',
}
#: Columns of ``/servo/miac/state`` (servo_ident.nodes.miac.STATE_LABELS), by name.
COLUMNS = ('time', 'reference', 'position', 'error', 'command', 'dither', 'kp', 'ki', 'kd',
           'radius', 'source', 'saturated', 'cost_us')
SOURCE_NAMES = ('safe', 'adapted', 'held', 'model', 'manual')
BASELINE_MODELS = ('mean', 'last')
NODE_NAMES = ('plant', 'identifier', 'miac', 'demo_recorder')
READER_DEPTH = 10000
STALL_SECONDS = 60.0
CHANGE_RESEND_SECONDS = 2.0
"""Wall seconds before the plant-change request of a --processes run is sent again."""


class DemoError(Exception):
    """A demo run that cannot go on; the message is one line for the user."""


# ------------------------------------------------------------------------ configuration
def demo_settings(params_file: os.PathLike) -> Dict[str, Any]:
    """Return the ``demo`` section of the parameter file (``{}`` when absent)."""
    import yaml
    try:
        with open(params_file) as f:
            doc = yaml.safe_load(f) or {}
    except OSError as exc:
        raise DemoError(f'cannot read {params_file}: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise DemoError(f'{params_file} is not valid YAML: {" ".join(str(exc).split())}') \
            from None
    section = doc.get('demo', {}) or {}
    return dict(section.get('ros__parameters', {}) or {})


def reference_signal_of(params_file: os.PathLike):
    """Return the MIAC's reference as configured in ``params_file`` (a pure Signal)."""
    import yaml

    from servo_ident.nodes.miac import reference_generator, SPECS
    with open(params_file) as f:
        doc = yaml.safe_load(f) or {}
    cfg = {s.name: s.default for s in SPECS}
    cfg.update((doc.get('miac') or {}).get('ros__parameters', {}) or {})
    return reference_generator(cfg).reference_signal


def unique_domain_id() -> int:
    """Return a ROS domain id for ``--processes`` that other runs are unlikely to use."""
    return 101 + (os.getpid() * 7919 + int(time.time())) % 100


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
        The identifier's outputs, one row per update; ``theta_k`` is the number of control
        cycles recorded when each arrived (the sample index up to a few samples).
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

    def __init__(self, node) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Float64, Float64MultiArray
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
        node.create_subscription(Float64MultiArray, '/servo/ident/theta', self._on_theta, qos)
        node.create_subscription(Float64, '/servo/ident/lambda',
                                 lambda m: self.lam.append(m.data), qos)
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

    def _on_theta(self, msg) -> None:
        if not self.theta_labels and msg.layout.dim:
            self.theta_labels = msg.layout.dim[0].label.split(',')
        self.theta.append(msg.data.tolist())
        self.theta_k.append(len(self.rows))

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
        m = int(np.count_nonzero(k <= n))
        m_all = min(m, len(self.lam), len(self.error))
        if m_all == 0:
            raise DemoError(f'{label}: no identified model was recorded')
        theta = np.array(self.theta[:m_all], dtype=float).reshape(m_all, -1)
        labels = self.theta_labels or [f'theta{i + 1}' for i in range(theta.shape[1])]
        wall = self.last_wall - self.first_wall if len(state) > 1 else math.nan
        plant = self.statuses.get('plant: test stand', {})
        keys = ('lockstep_timeouts', 'commands', 'nonfinite_dropped', 'watchdog_trips')
        extra = {key: _parsed(plant[key]) for key in keys if key in plant}
        return Trace(label, state, k[:m_all], theta, np.array(self.lam[:m_all]),
                     np.array(self.error[:m_all]), labels, dict(self.status), wall,
                     change_time, {'plant': extra})


# ------------------------------------------------------------------------ running
def _parameters(values: Mapping[str, Any]):
    from rclpy.parameter import Parameter
    return [Parameter(k, value=v) for k, v in values.items()]


def _executor(context):
    try:
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    except ImportError:       # pragma: no cover - older rclpy
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)


class _Progress:
    """A tqdm bar over control cycles (or nothing)."""

    def __init__(self, total: int, label: str, enabled: bool) -> None:
        self.bar = None
        self.done = 0
        if enabled:
            from tqdm import tqdm
            self.bar = tqdm(total=total, desc=label, unit=' samples', unit_scale=True,
                            dynamic_ncols=True, leave=True)

    def update(self, done: int) -> None:
        if self.bar is not None and done - self.done >= 200:
            self.bar.update(done - self.done)
            self.done = done

    def close(self, done: int) -> None:
        if self.bar is not None:
            self.bar.update(max(done - self.done, 0))
            self.bar.close()


def run_in_process(label: str, params_file: os.PathLike, duration: float, change_time: float,
                   change: Mapping[str, float], miac_overrides: Mapping[str, Any], *,
                   progress: bool = False, context=None, executor=None,
                   hook: Optional[Callable[[int, Dict[str, Any]], None]] = None,
                   domain_id: Optional[int] = None, verbose: bool = True,
                   bag: Optional[os.PathLike] = None) -> Trace:
    """
    Run one scenario with the three nodes in this process, lockstep; return its Trace.

    ``context`` / ``executor``: an existing context and executor (the test harness); by
    default a fresh isolated context with the EventsExecutor. ``hook(k, nodes)`` is called
    after every executor step with the plant's sample index and the nodes by name
    (``plant``, ``identifier``, ``miac``, ``recorder``): tests stop the identifier with it.
    ``verbose=False`` keeps the nodes' INFO messages off stderr. ``bag``: one rosbag2 of
    every node's output (the nodes' shared ``record`` path). The nodes are destroyed
    before returning.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.logging import LoggingSeverity
    from rclpy.node import Node

    from servo_ident.nodes.identifier import Identifier
    from servo_ident.nodes.miac import Miac
    from servo_ident.nodes.plant import Plant

    own = context is None
    if own:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'OFF'
        context = Context()
        rclpy.init(context=context, domain_id=domain_id or unique_domain_id())
        executor = _executor(context)
    cli = ['--ros-args', '--params-file', str(params_file)]
    record = {'record': str(bag)} if bag is not None else {}
    nodes: Dict[str, Any] = {}
    if not verbose:
        for name in NODE_NAMES:
            rclpy.logging.get_logger(name).set_level(LoggingSeverity.WARN)
    try:
        nodes['plant'] = Plant(context=context, cli_args=cli, parameter_overrides=_parameters(
            {'mode': 'lockstep', **record}))
        nodes['identifier'] = Identifier(context=context, cli_args=cli,
                                         parameter_overrides=_parameters(record))
        nodes['miac'] = Miac(context=context, cli_args=cli,
                             parameter_overrides=_parameters({**miac_overrides, **record}))
        nodes['recorder_node'] = Node('demo_recorder', context=context)
        recorder = Recorder(nodes['recorder_node'])
        nodes['recorder'] = recorder
        for name in ('recorder_node', 'plant', 'identifier', 'miac'):
            executor.add_node(nodes[name])
        plant = nodes['plant']
        ts = plant.stand.params.sample_time
        n_total = int(round(duration / ts))
        k_change = int(round(change_time / ts)) if change else None
        bar = _Progress(n_total, label, progress)
        last_k, last_wall = -1, time.monotonic()
        changed = False
        while plant.stand.k <= n_total:
            executor.spin_once(timeout_sec=0.05)
            k = plant.stand.k
            if k_change is not None and not changed and k >= k_change:
                results = plant.set_parameters(_parameters(change))
                bad = [r.reason for r in results if not r.successful]
                if bad:
                    raise DemoError(f'plant change {dict(change)} refused: {bad[0]}')
                changed = True
            if hook is not None:
                hook(k, nodes)
            if k != last_k:
                last_k, last_wall = k, time.monotonic()
                bar.update(len(recorder.rows))
            elif time.monotonic() - last_wall > STALL_SECONDS:
                raise DemoError(f'{label}: the loop stalled at sample {k}')
        if 'miac' in nodes:
            nodes['miac'].publish_diagnostics()
        end = time.monotonic() + 0.2
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        bar.close(len(recorder.rows))
        return recorder.trace(label, change_time if change else math.nan, duration)
    finally:
        _teardown([nodes.get(name) for name in ('miac', 'identifier', 'plant', 'recorder_node')],
                  executor, own)
        if own:
            context.try_shutdown()
        if not verbose:
            for name in NODE_NAMES:
                rclpy.logging.get_logger(name).set_level(LoggingSeverity.UNSET)


def _teardown(nodes, executor, own: bool) -> None:
    """
    Take the nodes out of the executor, let it drain, then destroy them.

    A shared executor (the tests') may still hold events of the removed nodes; they are
    dispatched while the nodes still exist, never after their destruction.
    """
    nodes = [n for n in nodes if n is not None]
    for node in nodes:
        try:
            executor.remove_node(node)
        except Exception:           # already removed (a hook took the identifier out)
            pass
    if own:
        executor.shutdown()
    else:
        for _ in range(50):
            executor.spin_once(timeout_sec=0.0)
    from servo_ident.nodes import common
    common.destroy(*nodes)


def _format_value(v: Any) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return f'{v:.17e}'
    if isinstance(v, (list, tuple)):
        return '[' + ','.join(_format_value(x) for x in v) + ']'
    return str(v)


def _log_name(label: str, node: str) -> str:
    return f'{label.lower().replace(" ", "_")}_{node}.log'


def run_processes(label: str, params_file: os.PathLike, duration: float, change_time: float,
                  change: Mapping[str, float], miac_overrides: Mapping[str, Any], *,
                  progress: bool = False, log_dir: Optional[Path] = None,
                  domain_id: Optional[int] = None, bag: Optional[os.PathLike] = None) -> Trace:
    """
    Run one scenario as three processes over DDS; record and change the plant from here.

    The processes run on ``domain_id`` (default a fresh one) with ``LOCALHOST`` discovery;
    their output goes to ``log_dir/<label>_<node>.log`` (``miac_plant.log``, ...). The plant
    change is a set-parameters call to ``/plant`` when the recorded sample time reaches
    ``change_time``. ``bag``: a directory in which each process records its output into
    ``<bag>/<node>`` (its ``record`` parameter).
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.parameter_client import AsyncParameterClient

    domain = domain_id or unique_domain_id()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    executor = _executor(context)
    node = Node('demo_recorder', context=context)
    recorder = Recorder(node)
    executor.add_node(node)
    procs: Dict[str, subprocess.Popen] = {}
    logs = {}
    try:
        base = ['--ros-args', '--params-file', str(params_file)]
        commands = {
            'plant': base + ['-p', 'mode:=lockstep'],
            'identifier': base,
            'miac': base + [a for k, v in miac_overrides.items()
                            for a in ('-p', f'{k}:={_format_value(v)}')],
        }
        if bag is not None:
            Path(bag).mkdir(parents=True, exist_ok=True)
            for name in commands:
                commands[name] += ['-p', f'record:={Path(bag) / name}']

        def start(name):
            out = subprocess.DEVNULL
            if log_dir is not None:
                log_dir.mkdir(parents=True, exist_ok=True)
                logs[name] = open(log_dir / _log_name(label, name), 'w')
                out = logs[name]
            procs[name] = subprocess.Popen(
                [sys.executable, '-m', f'servo_ident.nodes.{name}'] + commands[name],
                env=env, stdout=out, stderr=subprocess.STDOUT)

        # identifier and MIAC first; the plant (which starts the lockstep loop as soon as it
        # sees them) only once this recorder has discovered their outputs and heard their
        # first /diagnostics (both send one a wall second while idle): seeing a publisher
        # does not mean it has matched this reader yet, and a reader matched late misses
        # the first samples (or, in a short run, all of them)
        start('identifier')
        start('miac')
        end = time.monotonic() + STALL_SECONDS
        while not (node.count_publishers('/servo/miac/state') > 0
                   and node.count_publishers('/servo/ident/theta') > 0
                   and 'identifier: estimator' in recorder.statuses
                   and 'miac: controller' in recorder.statuses):
            executor.spin_once(timeout_sec=0.05)
            for name, proc in procs.items():
                if proc.poll() is not None:
                    raise DemoError(f'{label}: the {name} process exited with status '
                                    f'{proc.returncode} at start-up')
            if time.monotonic() > end:
                raise DemoError(f'{label}: identifier and MIAC not discovered within '
                                f'{STALL_SECONDS:g} s')
        start('plant')
        client = AsyncParameterClient(node, 'plant')
        bar = _Progress(int(round(duration / 1e-3)), label, progress)
        future = None
        sent = 0.0
        started = time.monotonic()
        last_n, last_wall = 0, started
        while recorder.time < duration - 1e-9:
            executor.spin_once(timeout_sec=0.05)
            for name, proc in procs.items():
                if proc.poll() is not None:
                    raise DemoError(f'{label}: the {name} process exited with status '
                                    f'{proc.returncode}'
                                    + (f' (see {log_dir / _log_name(label, name)})'
                                       if log_dir else ''))
            if change and recorder.time >= change_time and (
                    future is None and client.services_are_ready()
                    or future is not None and not future.done()
                    and time.monotonic() - sent > CHANGE_RESEND_SECONDS):
                # (re)send only to a discovered service: a request sent before the plant's
                # parameter service is matched is lost, and the change is idempotent
                future = client.set_parameters(_parameters(change))
                sent = time.monotonic()
            n = len(recorder.rows)
            if n != last_n:
                last_n, last_wall = n, time.monotonic()
                bar.update(n)
            elif time.monotonic() - last_wall > STALL_SECONDS + (30.0 if n == 0 else 0.0):
                raise DemoError(f'{label}: no control cycle for {STALL_SECONDS:g} s '
                                f'(recorded {n})')
        if future is not None:
            end = time.monotonic() + 10.0
            while not future.done() and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
            result = future.result() if future.done() else None
            if result is None or not all(r.successful for r in result.results):
                raise DemoError(f'{label}: the plant change {dict(change)} was not applied')
        end = time.monotonic() + 1.0   # a last diagnostics message
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        bar.close(len(recorder.rows))
        return recorder.trace(label, change_time if change else math.nan, duration)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in procs.values():
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for f in logs.values():
            f.close()
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()


# ------------------------------------------------------------------------ evaluation
def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan


def metrics(trace: Trace, change_time: float, duration: float,
            settle: Optional[float] = None) -> Dict[str, Any]:
    """
    Return the tracking figures of one run.

    ``tracking_rms_before`` over ``[settle, change_time)`` (``settle`` defaults to half the
    nominal phase, which leaves the MIAC's start-up on safe gains out; the same window for
    both runs); ``tracking_rms_after`` and ``max_abs_error_after`` over ``[change_time,
    duration)`` including the re-adaptation; ``tracking_rms_after_settled`` over the second
    half of it; ``saturation_fraction`` over the whole run.
    """
    t = trace.column('time')
    e = trace.column('error')
    tc = change_time if math.isfinite(change_time) else duration / 2.0
    settle = tc / 2.0 if settle is None else settle
    before = (t >= settle) & (t < tc)
    after = t >= tc
    settled = t >= tc + (duration - tc) / 2.0
    tail = t >= duration - 0.1 * duration
    kp, ki, kd = (trace.column(c) for c in ('kp', 'ki', 'kd'))
    out = {
        'tracking_rms_before': _rms(e[before]),
        'tracking_rms_after': _rms(e[after]),
        'tracking_rms_after_settled': _rms(e[settled]),
        'max_abs_error_after': float(np.max(np.abs(e[after]))) if after.any() else math.nan,
        'max_abs_error_after_start': (float(np.max(np.abs(e[t >= settle])))
                                      if (t >= settle).any() else math.nan),
        'tracking_rms_last_10_percent': _rms(e[tail]),
        'saturation_fraction': float(np.mean(trace.column('saturated'))) if len(t) else 0.0,
        'samples': int(len(t)),
        'loop_rate_hz': trace.loop_rate,
        'gains_final': [float(kp[-1]), float(ki[-1]), float(kd[-1])] if len(t) else [],
        'cost_median_us': float(np.median(trace.column('cost_us'))) if len(t) else math.nan,
        'cost_p99_us': (float(np.percentile(trace.column('cost_us'), 99)) if len(t)
                        else math.nan),
        'cost_max_us': float(np.max(trace.column('cost_us'))) if len(t) else math.nan,
        'source_fraction': {name: float(np.mean(trace.column('source') == code))
                            for code, name in enumerate(SOURCE_NAMES)
                            if np.any(trace.column('source') == code)},
    }
    status = trace.status
    for key in ('accepted_cycles', 'rejected_cycles', 'unstable_applied_cycles',
                'outside_radius_cycles', 'max_radius_applied', 'last_decision',
                'last_rejection'):
        if key in status:
            out[key] = _parsed(status[key])
    out['rejections'] = {k[len('rejections: '):]: _parsed(v) for k, v in status.items()
                         if k.startswith('rejections: ')}
    out['plant'] = dict(trace.extra.get('plant', {}))
    return out


def _parsed(text: str):
    try:
        value = float(text)
    except ValueError:
        return text
    return int(value) if value.is_integer() and 'e' not in text and '.' not in text \
        else value


def summarise(miac: Trace, fixed: Trace, *, change_time: float, duration: float,
              scenario: str, change: Mapping[str, float], theta_nominal: Sequence[float],
              reference_amplitude: float, mode: str) -> Dict[str, Any]:
    """Return the summary.json content: both runs' figures, ratios and the acceptance."""
    m = metrics(miac, change_time, duration)
    f = metrics(fixed, change_time, duration)
    ratio_before = m['tracking_rms_before'] / f['tracking_rms_before']
    ratio_after = f['tracking_rms_after'] / m['tracking_rms_after']
    bound = 0.5 * abs(reference_amplitude)
    stable = bool(m['max_abs_error_after_start'] < bound
                  and m['tracking_rms_last_10_percent'] < 5.0 * m['tracking_rms_before'])
    unstable_applied = int(m.get('unstable_applied_cycles', 0) or 0)
    final_theta = miac.theta[-1].tolist() if len(miac.theta) else []
    return {
        'scenario': {'name': scenario, 'description': SCENARIO_TEXT.get(scenario, ''),
                     'change': dict(change), 'change_time': change_time,
                     'duration': duration, 'mode': mode},
        'miac': m,
        'fixed': f,
        'ratio_before_miac_over_fixed': ratio_before,
        'ratio_after_fixed_over_miac': ratio_after,
        'acceptance': {
            'stable_throughout': stable,
            'stable_definition': f'|e| < {bound:g} m after the start-up and the RMS of the '
                                 'last 10 % below 5x the nominal RMS',
            'no_unstable_gains_applied': unstable_applied == 0,
            'before_within_10_percent': bool(ratio_before <= 1.1),
            'after_at_most_half_of_fixed': bool(ratio_after >= 2.0),
        },
        'identified_theta': {'labels': miac.theta_labels,
                             'nominal': [float(v) for v in theta_nominal],
                             'final': final_theta},
        'gains_final': {'miac': m['gains_final'], 'fixed': f['gains_final']},
        'loop_rate_hz': {'miac': m['loop_rate_hz'], 'fixed': f['loop_rate_hz']},
    }


# ------------------------------------------------------------------------ figures
def _mark_change(ax, change_time: float) -> None:
    if math.isfinite(change_time):
        ax.axvline(change_time, color='0.3', linestyle=':', linewidth=1.2)


def _sliding_rms(t: np.ndarray, e: np.ndarray, window: float) -> np.ndarray:
    if len(t) < 2:
        return np.abs(e)
    n = max(int(round(window / np.median(np.diff(t)))), 1)
    c = np.cumsum(np.r_[0.0, np.square(e)])
    idx = np.arange(len(e)) + 1
    lo = np.maximum(idx - n, 0)
    return np.sqrt((c[idx] - c[lo]) / (idx - lo))


def _sample_time(times: np.ndarray) -> float:
    return float(np.median(np.diff(times))) if len(times) > 1 else 1e-3


def write_figures(miac: Trace, fixed: Trace, out_dir: Path, change_time: float,
                  title: str) -> List[Path]:
    """Write tracking, command, gains and identification PNGs; return their paths."""
    from matplotlib.figure import Figure

    from servo_ident.report import plot_errors, plot_lambda, plot_theta, Run

    paths = []
    runs = ((miac, 'MIAC', 'C0'), (fixed, 'fixed PID', 'C3'))

    fig = Figure(figsize=(12, 9), layout='constrained')
    ax_y, ax_e, ax_r = fig.subplots(3, 1, sharex=True)
    t = miac.column('time')
    ax_y.plot(t, 1e3 * miac.column('reference'), color='k', linewidth=1.0, label='reference')
    for tr, name, color in runs:
        ax_y.plot(tr.column('time'), 1e3 * tr.column('position'), color=color, linewidth=0.9,
                  label=f'position, {name}', alpha=0.85)
        ax_e.plot(tr.column('time'), 1e3 * tr.column('error'), color=color, linewidth=0.6,
                  label=name, alpha=0.8)
        ax_r.plot(tr.column('time'), 1e3 * _sliding_rms(tr.column('time'), tr.column('error'),
                                                        1.0),
                  color=color, linewidth=1.4, label=name)
    for ax in (ax_y, ax_e, ax_r):
        _mark_change(ax, change_time)
        ax.grid(True, alpha=0.3)
    ax_y.set_ylabel('position [mm]')
    ax_y.legend(loc='upper right', fontsize=9, ncol=3)
    ax_y.set_title('Position against the reference', fontsize=10, loc='left')
    settle = 0.5 * change_time if math.isfinite(change_time) else 1.0
    late = np.concatenate([np.abs(1e3 * tr.column('error')[tr.column('time') >= settle])
                           for tr, _, _ in runs])
    lim = float(np.percentile(late, 99.5)) if late.size else 1.0
    ax_e.set_ylim(-2 * lim, 2 * lim)
    ax_e.set_ylabel('error r - y [mm]')
    ax_e.legend(loc='upper right', fontsize=9)
    ax_e.set_title('Tracking error (start-up transient clipped)', fontsize=10, loc='left')
    ax_r.set_ylabel('RMS over 1 s [mm]')
    ax_r.set_xlabel('time [s]')
    ax_r.set_ylim(0, 1.5 * lim)
    ax_r.legend(loc='upper left', fontsize=9)
    ax_r.set_title('Sliding RMS of the tracking error (dotted: plant change)', fontsize=10,
                   loc='left')
    fig.suptitle(title, fontsize=11)
    paths.append(out_dir / 'tracking.png')
    fig.savefig(paths[-1], dpi=110)

    fig = Figure(figsize=(12, 4.5), layout='constrained')
    ax = fig.subplots()
    for tr, name, color in runs:
        ax.plot(tr.column('time'), tr.column('command'), color=color, linewidth=0.5,
                label=name, alpha=0.7)
    ax.axhline(1.0, color='k', linestyle='--', linewidth=0.8)
    ax.axhline(-1.0, color='k', linestyle='--', linewidth=0.8, label='valve limits')
    _mark_change(ax, change_time)
    ax.set_xlabel('time [s]')
    ax.set_ylabel('valve command (1 = 10 V)')
    ax.set_title('Valve command, dither included', fontsize=10, loc='left')
    ax.legend(loc='upper right', fontsize=9)
    ax.grid(True, alpha=0.3)
    paths.append(out_dir / 'command.png')
    fig.savefig(paths[-1], dpi=110)

    fig = Figure(figsize=(12, 9), layout='constrained')
    axes = fig.subplots(5, 1, sharex=True, gridspec_kw={'height_ratios': (1, 1, 1, 1, 0.6)})
    for ax, col, unit in zip(axes[:3], ('kp', 'ki', 'kd'), ('1/m', '1/(m s)', 's/m')):
        values = []
        for tr, name, color in runs:
            ax.plot(tr.column('time'), tr.column(col), color=color, linewidth=1.0, label=name)
            values.append(tr.column(col)[tr.column('time') >= 1.0])
        late = np.concatenate(values)
        if late.size:      # the range after the first second: start-up spikes may leave it
            lo, hi = np.percentile(late, [0.2, 99.8])
            pad = 0.15 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.1
            ax.set_ylim(lo - pad, hi + pad)
        ax.set_ylabel(f'{col} [{unit}]')
        ax.grid(True, alpha=0.3)
        _mark_change(ax, change_time)
    axes[0].legend(loc='upper left', fontsize=9)
    axes[0].set_title('Gains in use: parallel gains of Q (the controller also has R~, see '
                      '/diagnostics); range of t >= 1 s, start-up spikes clipped', fontsize=10,
                      loc='left')
    ax = axes[3]
    for tr, name, color in runs:
        ax.plot(tr.column('time'), tr.column('radius'), color=color, linewidth=1.0,
                label=name)
    ax.axhline(1.0, color='k', linestyle='--', linewidth=0.8, label='unit circle')
    ax.legend(loc='upper left', fontsize=9, ncol=3)
    radius = np.concatenate([tr.column('radius') for tr, _, _ in runs])
    finite = radius[np.isfinite(radius)]
    if finite.size:
        ax.set_ylim(max(0.0, float(np.percentile(finite, 1)) - 0.01),
                    max(1.005, min(float(np.max(finite)) + 0.005, 1.05)))
    ax.set_ylabel('pole radius')
    ax.set_title('Largest closed-loop pole of the running gains, predicted with the newest '
                 'identified model of each run', fontsize=10, loc='left')
    ax.grid(True, alpha=0.3)
    _mark_change(ax, change_time)
    ax = axes[4]
    ax.plot(miac.column('time'), miac.column('source'), color='C0', linewidth=1.0,
            drawstyle='steps-post')
    ax.set_yticks(range(len(SOURCE_NAMES)), SOURCE_NAMES, fontsize=8)
    ax.set_ylim(-0.5, 2.5)
    ax.set_ylabel('MIAC')
    ax.set_xlabel('time [s]')
    ax.grid(True, alpha=0.3)
    _mark_change(ax, change_time)
    paths.append(out_dir / 'gains.png')
    fig.savefig(paths[-1], dpi=110)

    identified = [(tr, name) for tr, name, _ in runs if len(tr.theta) > 10]
    if identified:
        id_runs = []
        for tr, name in identified:
            times = tr.column('time')
            k = np.rint(times[np.clip(tr.theta_k, 0, len(times) - 1)] / _sample_time(times))
            id_runs.append(Run(f'identifier, {name} run', 'awrls', k.astype(int), tr.theta,
                               tr.lam, tr.error))
        k_change = (f', plant change at k = {int(round(change_time / _sample_time(t)))}'
                    if math.isfinite(change_time) else '')
        paths.append(plot_theta(id_runs, miac.theta_labels, out_dir / 'theta.png',
                                title=f'Parameter estimates theta-hat (AWRLS, ARX(3)) in '
                                      f'closed loop{k_change}'))
        paths.append(plot_lambda(id_runs, out_dir / 'lambda.png',
                                 title=f'Forgetting factor of each update{k_change}'))
        settle = int(round(0.5 * change_time / _sample_time(t))) if math.isfinite(
            change_time) else 500
        paths.append(plot_errors(id_runs, out_dir / 'errors.png', from_k=settle,
                                 title=f'A-priori prediction error and its autocorrelation'
                                       f'{k_change}'))
    return paths


# ------------------------------------------------------------------------ command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``servo-ident demo`` options to ``parser``."""
    parser.add_argument('--params', default=str(DEFAULT_PARAMS), metavar='YAML',
                        help='combined parameter file of the three nodes (default '
                             'config/demo.yaml); its demo section holds the defaults below')
    parser.add_argument('--duration', type=float, metavar='S',
                        help='simulated seconds per run (default from the file, 20)')
    parser.add_argument('--change-time', type=float, metavar='S',
                        help='simulated second of the plant change (default half the run)')
    parser.add_argument('--scenario', choices=tuple(SCENARIOS),
                        help='plant change (default pressure_drop: ' +
                             SCENARIO_TEXT['pressure_drop'] + ')')
    parser.add_argument('--baseline-model', choices=BASELINE_MODELS,
                        help='nominal model the fixed PID is designed from: mean (default) = '
                             "the mean estimate over the second half of the MIAC run's "
                             'nominal phase, last = its last estimate before the change')
    parser.add_argument('--processes', action='store_true',
                        help='run plant, identifier and MIAC as three processes over DDS')
    parser.add_argument('--out-dir', default='demo_out', metavar='DIR',
                        help='directory for the figures and summary.json (default demo_out)')
    parser.add_argument('--bag', metavar='BAG',
                        help='record the runs as rosbag2: BAG (MIAC run, every topic) and '
                             'BAG/fixed_pid; with --processes BAG/<node> and '
                             'BAG/fixed_pid/<node>')
    parser.add_argument('--quiet', action='store_true', help='no progress bar, no text')
    parser.add_argument('--verbose', action='store_true',
                        help="the nodes' log messages on stderr (in-process; with --processes "
                             'they are in DIR/logs)')


def run_demo(params_file: os.PathLike, out_dir: os.PathLike, *, duration: float = 20.0,
             change_time: Optional[float] = None, scenario: str = 'pressure_drop',
             processes: bool = False, progress: bool = True, figures: bool = True,
             baseline_model: str = 'mean', verbose: bool = False,
             runner_options: Optional[Mapping[str, Any]] = None,
             bag: Optional[os.PathLike] = None) -> Dict[str, Any]:
    """
    Run both scenarios and write the figures and ``summary.json``; return the summary.

    The fixed PID is designed from the nominal model of the MIAC run: ``baseline_model =
    'mean'`` (default) the mean of the identifier's estimates over the second half of the
    nominal phase (the window of ``tracking_rms_before``), ``'last'`` its last estimate before
    the change (one draw of a fluctuating estimate). ``runner_options`` go to the in-process
    runner (``context``, ``executor``, ``hook``). ``bag``: record the runs there (module
    docstring: layout).
    """
    if baseline_model not in BASELINE_MODELS:
        raise DemoError(f'baseline model must be one of {", ".join(BASELINE_MODELS)}')
    if not duration > 0.0:
        raise DemoError(f'duration must be > 0, got {duration}')
    change_time = duration / 2.0 if change_time is None else change_time
    if not 0.0 < change_time < duration:
        raise DemoError(f'change time {change_time} must lie inside the run (0, {duration})')
    if scenario not in SCENARIOS:
        raise DemoError(f'unknown scenario {scenario!r}; choose one of {", ".join(SCENARIOS)}')
    change = SCENARIOS[scenario]
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DemoError(f'cannot create {out}: {exc.strerror}') from None
    params_file = Path(params_file)
    if not params_file.exists():
        raise DemoError(f'parameter file {params_file} not found')
    bag = None if bag is None else Path(bag).expanduser()
    if bag is not None and bag.exists():
        raise DemoError(f'bag {bag} exists already: give a new path')
    bags = {0: bag, 1: None if bag is None else bag / 'fixed_pid'}

    def run(label, overrides, domain_offset):
        if processes:
            return run_processes(label, params_file, duration, change_time, change, overrides,
                                 progress=progress, log_dir=out / 'logs',
                                 domain_id=unique_domain_id() + domain_offset,
                                 bag=bags[domain_offset])
        return run_in_process(label, params_file, duration, change_time, change, overrides,
                              progress=progress, verbose=verbose, bag=bags[domain_offset],
                              **dict(runner_options or {}))

    miac = run('MIAC', {'tuning': 'adaptive'}, 0)
    if baseline_model == 'last':
        theta_nominal = miac.theta_before(change_time)
    else:
        theta_nominal = miac.theta_mean(change_time / 2.0, change_time)
    if theta_nominal is None:
        raise DemoError('the identifier published no theta during the nominal phase')
    fixed = run('fixed PID', {'tuning': 'model',
                              'model_theta': [float(v) for v in theta_nominal]}, 1)
    miac.label, fixed.label = 'miac', 'fixed'
    import yaml
    with open(params_file) as f:
        doc = yaml.safe_load(f) or {}
    miac_params = (doc.get('miac') or {}).get('ros__parameters', {}) or {}
    summary = summarise(miac, fixed, change_time=change_time, duration=duration,
                        scenario=scenario, change=change, theta_nominal=theta_nominal,
                        reference_amplitude=float(miac_params.get('reference_amplitude',
                                                                  0.03)),
                        mode='processes' if processes else 'in-process')
    summary['identified_theta']['nominal_from'] = (
        'last estimate before the change' if baseline_model == 'last' else
        f'mean estimate over [{change_time / 2.0:g}, {change_time:g}) s')
    if figures:
        title = (f'MIAC vs fixed PID ({"three processes" if processes else "in-process"}, '
                 f'lockstep); at t = {change_time:g} s: {SCENARIO_TEXT[scenario]}')
        if len(title) > 110:
            head, _, tail = title.partition('; ')
            title = f'{head}\n{tail}'

        summary['figures'] = [p.name for p in write_figures(miac, fixed, out, change_time,
                                                            title)]
    np.savez_compressed(out / 'traces.npz', columns=np.array(COLUMNS),
                        theta_labels=np.array(miac.theta_labels),
                        **{f'{tr.label}_{part}': getattr(tr, part) for tr in (miac, fixed)
                           for part in ('state', 'theta_k', 'theta', 'lam', 'error')})
    with open(out / 'summary.json', 'w') as f:
        json.dump(summary, f, indent=2, default=_json_default)
        f.write('\n')
    summary['_traces'] = (miac, fixed)
    return summary


def _json_default(obj):
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f'cannot serialise {type(obj).__name__}')


def report_lines(summary: Mapping[str, Any]) -> List[str]:
    """Return the text summary printed at the end of the demo."""
    m, f = summary['miac'], summary['fixed']
    acc = summary['acceptance']
    lines = [f'scenario {summary["scenario"]["name"]}: {summary["scenario"]["description"]}',
             f'{"":24s}{"MIAC":>12s}{"fixed PID":>12s}']
    for key, scale, unit in (('tracking_rms_before', 1e3, 'mm'),
                             ('tracking_rms_after', 1e3, 'mm'),
                             ('tracking_rms_after_settled', 1e3, 'mm'),
                             ('max_abs_error_after', 1e3, 'mm'),
                             ('saturation_fraction', 1.0, ''),
                             ('loop_rate_hz', 1.0, 'Hz')):
        lines.append(f'{key + (f" [{unit}]" if unit else ""):24s}{m[key] * scale:12.4g}'
                     f'{f[key] * scale:12.4g}')
    lines.append(f'before: MIAC / fixed = {summary["ratio_before_miac_over_fixed"]:.3f} '
                 f'(target <= 1.1: {"met" if acc["before_within_10_percent"] else "NOT met"})')
    lines.append(f'after: fixed / MIAC = {summary["ratio_after_fixed_over_miac"]:.3f} '
                 f'(target >= 2: {"met" if acc["after_at_most_half_of_fixed"] else "NOT met"})')
    lines.append(f'MIAC stable throughout: {acc["stable_throughout"]}; gain sets applied that '
                 f'the model predicted unstable: {m.get("unstable_applied_cycles", "n/a")}')
    lines.append(f'per-cycle cost (retune + guard + PID): median {m["cost_median_us"]:.0f} us, '
                 f'p99 {m["cost_p99_us"]:.0f} us, max {m["cost_max_us"]:.0f} us')
    for run, r in (('MIAC', m), ('fixed PID', f)):
        timeouts = r.get('plant', {}).get('lockstep_timeouts', 0)
        if timeouts:
            lines.append(f'WARNING: {run} run: {timeouts} lockstep timeouts: the plant held a '
                         'command, and each one delays every later command by a sample')
    return lines


def run_cli(args: argparse.Namespace) -> int:
    """Run ``servo-ident demo`` from parsed arguments; return the exit status."""
    try:
        settings = demo_settings(args.params)
        duration = args.duration if args.duration is not None else float(
            settings.get('duration', 20.0))
        change_time = args.change_time if args.change_time is not None else (
            float(settings['change_time']) if settings.get('change_time') else None)
        scenario = args.scenario or str(settings.get('scenario', 'pressure_drop'))
        baseline = args.baseline_model or str(settings.get('baseline_model', 'mean'))
        summary = run_demo(args.params, args.out_dir, duration=duration,
                           change_time=change_time, scenario=scenario,
                           processes=args.processes, baseline_model=baseline,
                           verbose=args.verbose, bag=args.bag,
                           progress=not args.quiet and sys.stderr.isatty())
    except DemoError as exc:
        print(f'servo-ident: error: {exc}', file=sys.stderr)
        return 1
    if not args.quiet:
        for line in report_lines(summary):
            print(line)
        print(f'wrote {", ".join(summary.get("figures", []))} and summary.json to '
              f'{args.out_dir}' + (f'; the runs as rosbag2 to {args.bag}' if args.bag else ''))
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the demo as ``python -m servo_ident.demo``."""
    parser = argparse.ArgumentParser(prog='servo-ident demo', description=__doc__.split(
        '\n\n')[0].strip())
    add_arguments(parser)
    return run_cli(parser.parse_args(argv))


if __name__ == '__main__':
    raise SystemExit(main())
