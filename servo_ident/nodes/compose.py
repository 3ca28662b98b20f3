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
Several servo_ident nodes in one process: the rclpy counterpart of a component container.

    ros2 run servo_ident compose identifier miac --ros-args --params-file config/demo.yaml

The named nodes (default ``identifier miac``; any of ``plant identifier miac``, each at most
once) are built in this process and spun by one executor; each reads its own section of the
params file, and ``-p`` overrides apply to all of them. Topics, parameters, services and
/diagnostics are exactly those of the separate executables. What it saves is the process
boundary: bench/bench_realtime.py (1 kHz, three runs of 20 s) measured the identifier and
the MIAC using 0.90 ms of CPU per sample composed against 1.22 ms as two processes, p50
latency 0.48-0.58 ms against 0.81-0.92 ms and 21-31 % late commands against 40-46 %.
"""

import sys
from typing import Optional, Sequence

from servo_ident.nodes import common
from servo_ident.nodes.identifier import Identifier
from servo_ident.nodes.miac import Miac
from servo_ident.nodes.plant import Plant

#: The nodes that can be composed, by executable name.
NODES = {'plant': Plant, 'identifier': Identifier, 'miac': Miac}
DEFAULT = ('identifier', 'miac')


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run ``compose [NODE ...] [--executor events|single] --ros-args ...``."""
    argv = list(sys.argv if args is None else args)
    parser = common.executor_parser(
        'compose', 'Run several servo_ident nodes in one process, on one executor.')
    parser.add_argument('nodes', nargs='*', metavar='NODE',
                        help=f'nodes to run, of {", ".join(NODES)} (default: '
                        f'{" ".join(DEFAULT)})')
    opts = common.parse_node_args(parser, argv)
    if opts is None:
        return 2
    names = opts.nodes or list(DEFAULT)
    unknown = [n for n in names if n not in NODES]
    if unknown:
        parser.error(f'unknown node {unknown[0]!r} (choose from {", ".join(NODES)})')
    if len(set(names)) != len(names):
        parser.error(f'each node at most once, got {" ".join(names)}')
    return common.run_nodes([NODES[n] for n in names], argv, 'compose',
                            common.executor_factory(opts.executor))


if __name__ == '__main__':
    raise SystemExit(main())
