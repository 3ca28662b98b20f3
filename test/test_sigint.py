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
Ctrl-C ends every node process cleanly: exit 0, no traceback, no [FATAL] line.

Each node runs as ``python -m servo_ident.nodes.<node>`` (this tree, on PYTHONPATH), is
interrupted once it has logged its constructor's last line, right away or after spinning a
while, and must leave nothing on stderr that looks like a crash.
"""

import os
from pathlib import Path
import subprocess
import sys

import pytest
from rosutil import interrupt_when_ready

ROOT = Path(__file__).resolve().parents[1]
READY = {
    'plant': 'physics ready',       # the constructor's last log line, per node
    'identifier': 'identifying',
    'miac': '[miac]',
}


def _env() -> dict:
    """Return the environment: this tree first on the path, no discovery beyond the process."""
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='OFF',
                PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get('PYTHONPATH', '')]))


def _run_script(script: str) -> subprocess.CompletedProcess:
    """Run ``script`` in a fresh Python; the result's ``text`` is stdout + stderr."""
    done = subprocess.run([sys.executable, '-c', script], env=_env(), capture_output=True,
                          text=True, timeout=120)
    done.text = done.stdout + done.stderr
    return done


@pytest.mark.slow
@pytest.mark.parametrize('settle', [0.0, 1.5])
@pytest.mark.parametrize('node', sorted(READY))
def test_sigint_exits_zero_without_a_traceback_or_fatal_line(tmp_path, node, settle):
    proc = subprocess.Popen([sys.executable, '-m', f'servo_ident.nodes.{node}'],
                            stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            env=_env(), cwd=str(tmp_path))
    out, err = interrupt_when_ready(proc, proc.stderr, lambda line: READY[node] in line,
                                    settle=settle, timeout=120.0)
    text = out + err
    assert proc.returncode == 0, text
    assert 'Traceback' not in text and '[FATAL]' not in text, text
    assert 'Error' not in err, text


#: A process whose executor gets a SIGINT in the middle of its constructor, every time.
_SIGINT_INSIDE_THE_EXECUTOR = """
import os, signal, sys, time
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from servo_ident.nodes import common

class Interrupted(SingleThreadedExecutor):
    def __init__(self):
        super().__init__()
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.5)   # where the signal would land without signals_held
        print('constructor finished', flush=True)

sys.exit(common.run_nodes([lambda: Node('victim')], None, 'victim', Interrupted))
"""


def test_a_sigint_inside_the_executors_constructor_waits_for_it_to_finish():
    """The race the test above can meet by chance, made certain: build, then stop quietly."""
    done = _run_script(_SIGINT_INSIDE_THE_EXECUTOR)
    assert done.returncode == 0, done.text
    assert 'constructor finished' in done.stdout, done.text
    assert 'Traceback' not in done.text and 'Exception ignored' not in done.text, done.text


#: A process whose spin meets a Ctrl-C that comes out of a C++ call as a RuntimeError.
_SIGINT_AS_A_RUNTIME_ERROR = """
import os, signal, sys, time
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from servo_ident.nodes import common

class Converted(SingleThreadedExecutor):
    def spin(self):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5.0)
        except KeyboardInterrupt:   # what pybind11 made of it inside take_message
            raise RuntimeError('Unable to convert call argument to Python object') from None

sys.exit(common.run_nodes([lambda: Node('victim')], None, 'victim', Converted))
"""


def test_a_sigint_turned_into_another_exception_inside_the_spin_is_still_a_clean_stop():
    """Seen in CI: a KeyboardInterrupt inside rclpy's C++ take came out as RuntimeError."""
    done = _run_script(_SIGINT_AS_A_RUNTIME_ERROR)
    assert done.returncode == 0, done.text
    assert 'Traceback' not in done.text, done.text
