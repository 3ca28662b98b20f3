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

"""The README stays true: its parameter tables are the nodes' declared specs."""

from pathlib import Path
import sys

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'scripts'))

import param_tables  # noqa: E402, I100


def test_readme_parameter_tables_match_the_declared_specs():
    readme = (ROOT / 'README.md').read_text()
    assert param_tables.render(readme) == readme, (
        'README parameter tables are stale: run .venv/bin/python scripts/param_tables.py')


def test_readme_keeps_exactly_two_set_up_commands():
    readme = (ROOT / 'README.md').read_text()
    block = readme.split('## The two commands', 1)[1].split('```bash', 1)[1].split('```', 1)[0]
    commands = [line.split('#')[0].strip() for line in block.splitlines()]
    assert [c for c in commands if c] == ['scripts/main.sh', 'scripts/test.sh']
    assert (ROOT / '.ci' / 'run').read_text().count('scripts/test.sh') == 1
