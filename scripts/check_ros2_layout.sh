#!/usr/bin/env bash
# Prove the `ros2 run` layout: colcon-build the package (colcon from the same venv as the
# Jazzy wheels), then run every installed executable from install/servo_ident/lib/servo_ident/
# the way `ros2 run servo_ident <exe> --ros-args --params-file config/<exe>.yaml` would.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
# shellcheck disable=SC1091
source .venv/bin/activate
colcon build --packages-select servo_ident --event-handlers console_direct- >/dev/null
set +u
# shellcheck disable=SC1091
source install/setup.bash
set -u
lib=install/servo_ident/lib/servo_ident
share=$(python -c "from ament_index_python.packages import get_package_share_directory as g; print(g('servo_ident'))")
echo "ros2 layout: package share at ${share#"$root"/}"
test -f "$share/package.xml"
test -f "$share/launch/servo_ident.launch.py"
"$lib/servo-ident" --help >/dev/null
echo "ros2 layout: $lib/servo-ident --help ok"
data="$root/../shared/data/hydraulic_actuator.csv"
if [ -f "$data" ]; then
  out=$(mktemp -d)
  "$lib/servo-ident" identify "$data" --u u --y p --na 3 --nb 2 --delay 0 --method rls \
    --stop 512 --json "$out/summary.json" >/dev/null
  test -s "$out/summary.json"
  rm -rf "$out"
  echo "ros2 layout: $lib/servo-ident identify <shared hydraulic data> ok"
fi
for exe in "$lib"/*; do
  name=$(basename "$exe")
  [ "$name" = servo-ident ] && continue
  cfg="$share/config/$name.yaml"
  # compose runs several nodes (default identifier + miac), each from its section of demo.yaml
  [ "$name" = compose ] && cfg="$share/config/demo.yaml"
  test -f "$cfg" || { echo "ros2 layout: no config/$name.yaml installed for $name" >&2; exit 1; }
  python scripts/check_node_exe.py "$exe" "$cfg"
done
