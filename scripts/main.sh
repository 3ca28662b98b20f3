#!/usr/bin/env bash
# The main job: set up .venv if needed, run the closed-loop demo (plant + identifier + MIAC in
# lockstep, a plant change half-way, then the fixed-PID baseline) into demo_out/, then the
# paper's identification analysis of the shared measured hydraulic data set into report/.
# Extra arguments go to `servo-ident demo` (e.g. --duration 30 --processes).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup_venv.sh
.venv/bin/servo-ident demo --out-dir demo_out "$@"
data="${SERVO_IDENT_DATA:-$root/../shared/data/hydraulic_actuator.csv}"
if [ -f "$data" ]; then
  .venv/bin/servo-ident paper "$data" --out-dir report
else
  echo "main: $data not found: skipped the measured-data report (set SERVO_IDENT_DATA)" >&2
fi
