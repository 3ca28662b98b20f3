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
``compose``: several nodes in one process (servo_ident/nodes/compose.py).

The process runs on its own ROS domain with LOCALHOST discovery, watched by a probe
(test_faults.Processes); the loop it closes is checked by what it publishes.
"""

import signal
import subprocess
import sys

import pytest
from rosutil import assert_one_line_error, start_with_params_file
from test_faults import Processes, ROOT

DEMO = str(ROOT / 'config' / 'demo.yaml')


def test_the_whole_loop_runs_in_one_process_and_stops_on_sigint(tmp_path):
    run = Processes(46, tmp_path)
    try:
        run.start('compose', 'sample_time:=0.001', params_file=DEMO,
                  args_before=['plant', 'identifier', 'miac'])
        names = ('plant: test stand', 'identifier: estimator', 'miac: controller')

        def closed():
            _, miac = run.status('miac: controller')
            return (all(run.status(n)[0] is not None for n in names)
                    and int(miac.get('cycles', 0)) > 500
                    and int(miac.get('models_received', 0)) > 0)
        # lockstep (demo.yaml): the plant only advances on the MIAC's commands, which come
        # from the same process; the identifier's estimates reach the MIAC
        assert run.spin_until(closed, 60.0), run.log('compose').read_text()
        proc = run.procs['compose']
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=15.0) == 0
        assert 'Traceback' not in run.log('compose').read_text()
    finally:
        run.close()


def test_a_bad_parameter_of_one_node_is_one_line_naming_it(tmp_path):
    # the identifier (built first) logs its start; the refused miac ends it in one line
    proc = start_with_params_file('compose', 'miac:\n  ros__parameters:\n    radius: 3.0\n',
                                  tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert lines[:-1] == [ln for ln in lines[:-1] if '[INFO]' in ln], proc.stderr
    proc.stderr = lines[-1]
    assert_one_line_error(proc, 'compose', ['compose: error: miac: ', 'radius out of range'])


@pytest.mark.parametrize('nodes, words', [
    (['plant', 'valve'], ["unknown node 'valve'"]),
    (['miac', 'miac'], ['each node at most once']),
])
def test_bad_node_names_are_refused(nodes, words):
    proc = subprocess.run([sys.executable, '-m', 'servo_ident.nodes.compose', *nodes],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert all(w in proc.stderr for w in words), proc.stderr
    assert 'Traceback' not in proc.stderr
