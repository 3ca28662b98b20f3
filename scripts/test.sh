#!/usr/bin/env bash
# The whole test suite: set up .venv (with the dev tools) if needed, run pytest (unit,
# in-process integration and the ament flake8/pep257 tests), then build the package with colcon
# and run the installed executables from install/servo_ident/lib/servo_ident/, which is the
# layout `ros2 run servo_ident <exe>` uses.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup_venv.sh --dev
.venv/bin/python -m pytest -q "$@"
scripts/check_ros2_layout.sh
