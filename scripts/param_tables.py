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
Write (or check) the README's parameter tables from the declared specs and options.

The specs that the nodes declare (``SPECS`` in each node module) and the estimator options
that each method module declares (``OPTIONS``, ``servo_ident.options``) are the single
sources: this script renders them as Markdown between ``<!-- params:NODE -->`` and
``<!-- /params:NODE -->`` markers, and between ``<!-- options:estimators -->`` and
``<!-- /options:estimators -->``, in README.md. ``--check`` exits 1 when the README is out
of date (the tests run it).

Usage: ``python scripts/param_tables.py [--check]``
"""

import importlib
from pathlib import Path
import re
import sys

ROOT = Path(__file__).resolve().parents[1]
NODES = ('plant', 'identifier', 'miac')


def _cell(value) -> str:
    if isinstance(value, (list, tuple)):
        text = '[' + ', '.join(str(v) for v in value) + ']'
    elif isinstance(value, float):
        text = f'{value:g}'
        if text.lstrip('-').isdigit():
            text += '.0'  # YAML needs the decimal point for a double
    else:
        text = str(value) if value != '' else "''"
    return f'`{text}`'


def _range(spec) -> str:
    if spec.choices:
        return ' \\| '.join(spec.choices)
    if spec.low is not None and spec.high is not None:
        if isinstance(spec.default, int):
            return f'[{int(spec.low)}, {int(spec.high)}]'
        return f'[{spec.low:g}, {spec.high:g}]'
    return ''


def table(specs) -> str:
    """Return the Markdown table of one node's parameter specs."""
    rows = ['| parameter | type | default | range | run time | description |',
            '|---|---|---|---|---|---|']
    for s in specs:
        kind = type(s.default).__name__ if not isinstance(s.default, (list, tuple)) \
            else 'array'
        text = ' '.join(s.description.split()).replace('|', '\\|')
        rows.append(f'| `{s.name}` | {kind} | {_cell(s.default)} | {_range(s)} | '
                    f'{"no" if s.read_only else "yes"} | {text} |')
    return '\n'.join(rows)


def _option_default(opt) -> str:
    if opt.default is None:
        return 'none'
    return _cell(opt.default)


def options_table() -> str:
    """Return the Markdown table of the estimator options (``docs/estimators.md``)."""
    from servo_ident.estimation import estimator_options
    from servo_ident.estimation.base import COMMON_OPTIONS
    from servo_ident.estimation.methods import option_owners
    common = {o.name for o in COMMON_OPTIONS}
    rows = ['| option | methods | CLI flag | ROS parameter | default | range | unit | '
            'description |', '|---|---|---|---|---|---|---|---|']
    for o in estimator_options():
        owners = 'all' if o.name in common else ', '.join(option_owners(o.name))
        rng = ' \\| '.join(o.choices) if o.choices else o.interval
        unit = '' if o.unit in ('', '1') else o.unit
        text = ' '.join(o.doc.split()).replace('|', '\\|')
        rows.append(f'| `{o.name}` | {owners} | `{o.cli_flag}` | `{o.param_name}` | '
                    f'{_option_default(o)} | {rng} | {unit} | {text} |')
    return '\n'.join(rows)


def render(readme: str) -> str:
    """Return ``readme`` with every node's table block and the options table regenerated."""
    pattern = re.compile(r'(<!-- options:estimators -->\n).*?(<!-- /options:estimators -->)',
                         re.S)
    if not pattern.search(readme):
        raise SystemExit('param_tables: README.md has no <!-- options:estimators --> block')
    readme = pattern.sub(lambda m: m.group(1) + options_table() + '\n' + m.group(2), readme)
    for node in NODES:
        specs = importlib.import_module(f'servo_ident.nodes.{node}').SPECS
        pattern = re.compile(rf'(<!-- params:{node} -->\n).*?(<!-- /params:{node} -->)', re.S)
        if not pattern.search(readme):
            raise SystemExit(f'param_tables: README.md has no <!-- params:{node} --> block')
        readme = pattern.sub(lambda m: m.group(1) + table(specs) + '\n' + m.group(2), readme)
    return readme


def main(argv) -> int:
    """Regenerate README.md, or with --check report whether it is up to date."""
    path = ROOT / 'README.md'
    old = path.read_text()
    new = render(old)
    if '--check' in argv:
        if new != old:
            print('README.md parameter tables are out of date: run '
                  'python scripts/param_tables.py', file=sys.stderr)
            return 1
        return 0
    path.write_text(new)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
