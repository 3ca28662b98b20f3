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
The ``servo-ident`` command: offline ARX identification of recorded servo data.

Verbs:

* ``identify DATA`` - run one recursive estimator over a record; write the estimates
  (``--out``), a summary figure (``--plot``) and a JSON summary (``--json``);
* ``orders DATA`` - fit ARX(n, n, d), n = 1..N, by batch least squares on an estimation part
  and compare them on a validation part (table and figure);
* ``paper DATA --out-dir DIR`` (alias ``report``) - the seed paper's analysis in one go:
  RLS, WRLS and AWRLS overlaid, the batch LS reference, validation and the order comparison,
  written as figures, CSV files and ``summary.json``;
* ``demo`` - the closed-loop MIAC demo on the simulated stand (:mod:`servo_ident.demo`);
* ``watch`` - a live terminal view of the running nodes (:mod:`servo_ident.watch`).

DATA is a CSV file with a header row or a rosbag2 recording (see :mod:`servo_ident.data_io`).
Exit status: 0 on success, 1 for bad or unreadable data (or an output that cannot be
written), 2 for an invalid command line. Errors are one line on stderr, without traceback.

One module per verb (``identify``, ``orders``, ``paper``, ``demo``, ``watch``), each with
``add_parser(verbs)`` and ``run(args)``; :mod:`~servo_ident.cli.options` holds the shared
option definitions and :mod:`~servo_ident.cli.output` the writers and the progress bar.
"""

import argparse
import sys
from typing import Optional, Sequence

from servo_ident.cli import demo, identify, orders, paper, watch
from servo_ident.cli.options import CliError, Parser, PROG
from servo_ident.cli.output import write_estimates
from servo_ident.cli.records import run_record

__all__ = ['build_parser', 'CliError', 'main', 'PROG', 'run_record', 'write_estimates']


def build_parser(verb: Optional[str] = None) -> argparse.ArgumentParser:
    """
    Return the argument parser of ``servo-ident``.

    ``verb`` None builds every verb in full. Otherwise only that verb gets its options
    (and imports what they need); the others are listed with their help only, which is all
    that parsing a command line of ``verb`` (or a bare ``--help``) reads from them.
    """
    parser = Parser(
        prog=PROG,
        description="Offline ARX identification of a hydraulic servo drive (RLS, the paper's "
                    'WRLS and AWRLS, Kalman, normalised gradient, window LS) on recorded data.',
        epilog='Exit status: 0 ok, 1 bad or unreadable data, 2 invalid command line. '
               'Run "servo-ident VERB --help" for the options of a verb.')
    verbs = parser.add_subparsers(dest='verb', metavar='VERB', parser_class=Parser)
    verbs.required = True

    identify.add_parser(verbs)
    orders.add_parser(verbs)
    paper.add_parser(verbs)
    demo.add_parser(verbs, full=verb in (None, 'demo'))
    watch.add_parser(verbs)
    return parser


def _verb_of(argv: Sequence[str]) -> str:
    """Return the verb of a command line (its first word that is not an option), or ''."""
    return next((word for word in argv if not word.startswith('-')), '')


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the ``servo-ident`` command line; return the exit status."""
    words = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_verb_of(words))
    try:
        args = parser.parse_args(words)
        return args.func(args)
    except CliError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return err.status
    except SystemExit as exc:       # --help / --version
        return exc.code if isinstance(exc.code, int) else 0
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130
