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

"""The demo's runners: the three nodes in this process, or as three processes over DDS."""

import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any, Callable, Dict, Iterable, Mapping, Optional

from servo_ident.demo.record import Recorder, Trace
from servo_ident.demo.scenarios import (CHANGE_RESEND_SECONDS, DemoError, NODE_NAMES,
                                        STALL_SECONDS, unique_domain_id)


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
                   bag: Optional[os.PathLike] = None,
                   miac_events: Optional[Mapping[float, Mapping[str, Any]]] = None) -> Trace:
    """
    Run one scenario with the three nodes in this process, lockstep; return its Trace.

    ``context`` / ``executor``: an existing context and executor (the test harness); by
    default a fresh isolated context with the EventsExecutor. ``hook(k, nodes)`` is called
    after every executor step with the plant's sample index and the nodes by name
    (``plant``, ``identifier``, ``miac``, ``recorder``): tests stop the identifier with it.
    ``verbose=False`` keeps the nodes' INFO messages off stderr. ``bag``: one rosbag2 of
    every node's output (the nodes' shared ``record`` path). ``miac_events``: ``{t:
    parameters}``, set on the MIAC node at the sample ``t`` (the oracle's redesign). The
    nodes are destroyed before returning.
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
        recorder = Recorder(nodes['recorder_node'],
                            node_config(params_file, 'plant')['sample_time'])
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
        pending = sorted((int(round(t / ts)), dict(v)) for t, v in (miac_events or {}).items())
        while plant.stand.k <= n_total:
            executor.spin_once(timeout_sec=0.05)
            k = plant.stand.k
            # as in run_cores: right after the MIAC's command for sample k - 1 (this spin ran
            # that one callback), before the estimates of k - 1 or the sample k reach it
            while pending and nodes['miac'].core.time >= (pending[0][0] - 1.5) * ts:
                results = nodes['miac'].set_parameters(_parameters(pending.pop(0)[1]))
                bad = [r.reason for r in results if not r.successful]
                if bad:
                    raise DemoError(f'{label}: MIAC reconfiguration refused: {bad[0]}')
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
    recorder = Recorder(node, node_config(params_file, 'plant')['sample_time'])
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
                   and node.count_publishers('/servo/ident/model') > 0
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
        stop_processes(procs.values(), timeout=10.0)
        for f in logs.values():
            f.close()
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()


def stop_processes(procs: Iterable[subprocess.Popen], timeout: float) -> None:
    """
    Ctrl-C every process still running, then wait for each; kill one that outlives ``timeout``.

    All get their SIGINT first, so they shut down side by side rather than one by one.
    """
    procs = list(procs)
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in procs:
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def node_config(params_file: os.PathLike, node: str,
                overrides: Optional[Mapping[str, Any]] = None) -> Dict[str, Any]:
    """
    Return a node's configuration as the node itself would read it.

    The declared defaults (the node's ``SPECS``), then the node's section of
    ``params_file``, then ``overrides``; keys the node does not declare (``use_sim_time``)
    are left out.
    """
    import importlib

    import yaml
    module = {'plant': 'servo_ident.nodes.plant_config', 'identifier':
              'servo_ident.nodes.identifier', 'miac': 'servo_ident.nodes.miac_params'}[node]
    specs = importlib.import_module(module).SPECS
    cfg = {s.name: s.default for s in specs}
    with open(params_file) as f:
        doc = yaml.safe_load(f) or {}
    section = (doc.get(node) or {}).get('ros__parameters', {}) or {}
    cfg.update((k, v) for k, v in section.items() if k in cfg)
    cfg.update(overrides or {})
    return cfg


def run_cores(label: str, params_file: os.PathLike, duration: float, change_time: float,
              change: Mapping[str, float], miac_overrides: Mapping[str, Any], *,
              progress: bool = False,
              miac_events: Optional[Mapping[float, Mapping[str, Any]]] = None) -> Trace:
    """
    Run one scenario through the cores alone (:func:`servo_ident.loop.lockstep.run_lockstep`).

    The same configuration as :func:`run_in_process` (each node's section of
    ``params_file``, the plant in lockstep), and the same result: the nodes select their
    inputs by stamp, so they compute what the cores compute here, bit for bit (a test).
    ``miac_events``: ``{t: parameters}`` given to the MIAC core right after its command for
    the sample before ``t`` (the oracle's redesign: the first command it changes is the one
    for the changed plant's first sample), as :func:`run_in_process` does.
    """
    from servo_ident.loop.identifier import IdentifierCore
    from servo_ident.loop.lockstep import run_lockstep
    from servo_ident.loop.miac import MiacCore
    from servo_ident.loop.rig import SimulatedRig
    from servo_ident.nodes.common import diagnostic_status
    from servo_ident.nodes.plant_config import change_plant, plant_params
    from servo_ident.plant import initial_state

    plant_cfg = node_config(params_file, 'plant', {'mode': 'lockstep'})
    params = plant_params(plant_cfg)
    rig = SimulatedRig.build(params, seed=plant_cfg['seed'],
                             x0=initial_state(params, plant_cfg['initial_position']))
    from servo_ident.nodes.identifier import core_config
    identifier = IdentifierCore(core_config(node_config(params_file, 'identifier')))
    miac_cfg = node_config(params_file, 'miac', {**miac_overrides, 'sync': 'lockstep'})
    miac = MiacCore(miac_cfg)
    ts = params.sample_time
    ts_ns = int(round(ts * 1e9))
    n_total = int(round(duration / ts))
    events = {}
    if change:
        events[int(round(change_time / ts))] = lambda: change_plant(rig.stand, change)
    after_command = {max(int(round(t / ts)) - 1, 0): (
        lambda values=dict(values): _reconfigure(miac, values, label))
        for t, values in (miac_events or {}).items()}
    bar = _Progress(n_total, label, progress)
    start = time.monotonic()
    # one sample past the end, as the nodes run (the plant answers until its sample index
    # passes the end): the MIAC's counters then count the same cycles; the record is cut
    record = run_lockstep(rig, identifier, miac, n_total + 1, ts_ns, events,
                          on_cycle=lambda k: bar.update(k + 1), after_command=after_command)
    wall = time.monotonic() - start
    bar.close(n_total)
    fields = dict(miac.counters())
    for key, count in sorted(miac.rejections.items(), key=lambda kv: -kv[1])[:8]:
        fields[f'rejections: {key}'] = count
    status = {kv.key: kv.value for kv in
              diagnostic_status('miac: controller', 'servo', 0, '', fields).values}
    kept = record.estimate_k < n_total
    return Trace(label, record.state[:n_total], record.estimate_k[kept], record.theta[kept],
                 record.lam[kept], record.error[kept], record.labels, status, wall,
                 change_time if change else math.nan, {'plant': {}})


def _reconfigure(miac, values: Mapping[str, Any], label: str) -> None:
    """Reconfigure a MIAC core at run time; DemoError with the reason if it refuses."""
    problem = miac.reconfigure(values)
    if problem:
        raise DemoError(f'{label}: MIAC reconfiguration refused: {problem}')
