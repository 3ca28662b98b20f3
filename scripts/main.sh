#!/usr/bin/env bash
# The main job: set up .venv if needed, then identify the shared measured hydraulic data set
# and write the report (figures + summary.json) to report/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup_venv.sh
data="${SERVO_IDENT_DATA:-$root/../shared/data/hydraulic_actuator.csv}"
exec .venv/bin/servo-ident paper "$data" --out-dir report "$@"
