#!/usr/bin/env bash
# scripts/run.sh CMD [ARGS...] -- run CMD inside the project environment
# (.venv + ROS 2 Jazzy from PyPI + ros2_ws overlay; see scripts/env.sh).
# Example: scripts/run.sh python -m pytest -q tests
set -euo pipefail
if [ "$#" -eq 0 ]; then
  echo "usage: scripts/run.sh CMD [ARGS...]" >&2
  exit 2
fi
# shellcheck source=env.sh
source "$(dirname "${BASH_SOURCE[0]}")/env.sh" || exit 1
exec "$@"
