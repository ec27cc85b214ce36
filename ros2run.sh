#!/usr/bin/env bash
# The `ros2 run PKG EXE [ARGS...]` experience without ros2cli: runs the executable that
# `ros2 run` would resolve (PREFIX/lib/PKG/EXE on AMENT_PREFIX_PATH).  When ros2cli is
# installed (a sourced /opt/ros/jazzy), it simply delegates to `ros2 run`.
set -euo pipefail
if [ $# -lt 2 ]; then
  echo "usage: ./ros2run.sh PKG EXE [ARGS...]   (e.g. ./ros2run.sh k4_formation_sim simulator --ros-args --params-file config/paper_example.yaml)" >&2
  exit 2
fi
here="$(cd "$(dirname "$0")" && pwd)"
# shellcheck source=scripts/k4env.sh
. "$here/scripts/k4env.sh"
k4_ready || k4_setup
pkg="$1"; exe="$2"; shift 2
if command -v ros2 >/dev/null 2>&1; then
  exec ros2 run "$pkg" "$exe" "$@"
fi
if path="$(k4_exe "$pkg" "$exe")"; then
  exec "$path" "$@"
fi
echo "ros2run.sh: no executable '$exe' in package '$pkg' (searched AMENT_PREFIX_PATH)" >&2
exit 2
