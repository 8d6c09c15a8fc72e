# scripts/env.sh -- source me (bash):  source scripts/env.sh
# Activates .venv (the venv root is the ROS 2 Jazzy prefix), puts it on
# AMENT_PREFIX_PATH / CMAKE_PREFIX_PATH, sources ros2_ws/install/setup.bash
# (sea_msgs, sea_control, sea_sim; sets LD_LIBRARY_PATH/PYTHONPATH for them) and
# defaults ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and OPENBLAS_NUM_THREADS=1.
# Safe to source from scripts running with `set -euo pipefail` (colcon's
# setup.bash is not: it reads unset COLCON_TRACE etc.), and safe to source twice.
# Create the environment first with `make setup` (scripts/setup_env.sh).

# Remember the caller's shell options, relax them while sourcing third-party scripts.
# (Not "$(set +o)": a command substitution does not see errexit.)
_sea_saved_flags="$-"
_sea_saved_pipefail=0
if shopt -qo pipefail 2>/dev/null; then _sea_saved_pipefail=1; fi
set +e +u
set +o pipefail 2>/dev/null || true

_sea_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_sea_ok=1
if [ ! -x "$_sea_root/.venv/bin/python" ]; then
  echo "scripts/env.sh: ERROR: $_sea_root/.venv missing; run 'make setup' (scripts/setup_env.sh)" >&2
  _sea_ok=0
elif [ ! -f "$_sea_root/ros2_ws/install/setup.bash" ]; then
  echo "scripts/env.sh: ERROR: ros2_ws/install/setup.bash missing; run 'make setup' (scripts/setup_env.sh)" >&2
  _sea_ok=0
fi

# prepend DIR to the colon-separated variable NAME, without duplicates
_sea_prepend() {
  local _name="$1" _dir="$2" _cur
  eval "_cur=\"\${$_name:-}\""
  case ":$_cur:" in
    *":$_dir:"*) _cur="$(printf '%s' ":$_cur:" | sed "s#:$_dir:#:#g; s#^:##; s#:\$##")" ;;
  esac
  if [ -n "$_cur" ]; then eval "export $_name=\"\$_dir:\$_cur\""; else eval "export $_name=\"\$_dir\""; fi
}

if [ "$_sea_ok" = 1 ]; then
  # --- venv (equivalent of .venv/bin/activate, without its prompt handling)
  export VIRTUAL_ENV="$_sea_root/.venv"
  unset PYTHONHOME
  _sea_prepend PATH "$VIRTUAL_ENV/bin"
  hash -r 2>/dev/null

  # --- ROS prefix = venv root (else CMake: "No 'rosidl_typesupport_c' found")
  _sea_prepend AMENT_PREFIX_PATH "$VIRTUAL_ENV"
  _sea_prepend CMAKE_PREFIX_PATH "$VIRTUAL_ENV"

  # --- workspace overlay (colcon): AMENT_PREFIX_PATH, PYTHONPATH, LD_LIBRARY_PATH, PATH
  : "${COLCON_TRACE:=}"
  . "$_sea_root/ros2_ws/install/setup.bash"
  [ -z "$COLCON_TRACE" ] && unset COLCON_TRACE
  # `ros2 run PKG EXE` stand-in (this machine has no ros2cli); a real ros2 wins
  command -v ros2 >/dev/null 2>&1 || _sea_prepend PATH "$_sea_root/scripts/bin"
  # drop empty elements (colcon leaves e.g. a trailing ':' in LD_LIBRARY_PATH = current dir)
  for _sea_v in PATH LD_LIBRARY_PATH PYTHONPATH AMENT_PREFIX_PATH CMAKE_PREFIX_PATH; do
    eval "_sea_x=\"\${$_sea_v:-}\""
    _sea_x="$(printf '%s' "$_sea_x" | sed 's#::*#:#g; s#^:##; s#:$##')"
    if [ -n "$_sea_x" ]; then eval "export $_sea_v=\"\$_sea_x\""; else unset "$_sea_v"; fi
  done
  unset _sea_v _sea_x

  # --- ROS 2 defaults (override by exporting before sourcing)
  export ROS_DISTRO="${ROS_DISTRO:-jazzy}"
  export ROS_VERSION="${ROS_VERSION:-2}"
  export ROS_PYTHON_VERSION="${ROS_PYTHON_VERSION:-3}"
  export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
  export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
  # numpy's OpenBLAS on one thread (override by exporting before sourcing): every
  # matrix here is tiny (a 4-state plant, loops of a few dozen states), so its threads
  # only add hand-offs, and beside the process pools of the offline tools (one worker
  # per core) they oversubscribe the cores: a process must set this before it loads
  # numpy (docs/benchmarks.md, "BLAS threads")
  export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
  export SEA_ROOT="$_sea_root"
  export SEA_ENV=1
fi

unset -f _sea_prepend
case "$_sea_saved_flags" in *e*) set -e ;; esac
case "$_sea_saved_flags" in *u*) set -u ;; esac
if [ "$_sea_saved_pipefail" = 1 ]; then set -o pipefail; fi
unset _sea_saved_flags _sea_saved_pipefail _sea_root
if [ "$_sea_ok" = 1 ]; then unset _sea_ok; true; else unset _sea_ok; false; fi
