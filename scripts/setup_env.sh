#!/usr/bin/env bash
# scripts/setup_env.sh -- create/refresh the project's Python+ROS 2 Jazzy environment.
#
#   1. .venv/ (python3 -m venv) with requirements/requirements.txt pinned by
#      requirements/constraints.txt (ROS 2 Jazzy comes from PyPI as ros-jazzy-* wheels;
#      the venv root is the ROS prefix).
#   2. Rewrites the wheel build host's Python/NumPy include paths in the CMake
#      export files under .venv/share (else CMake: "Imported target ... includes
#      non-existent path").
#   3. colcon build --symlink-install of ros2_ws/ (sea_msgs, sea_control, sea_sim).
#
# Idempotent. Stamp files make a no-change re-run take well under a second:
#   .venv/.sea-stamps/install          hash of requirements files + base interpreter
#   ros2_ws/install/.sea-build-stamp   hash of sea_msgs/, package files, config/ listing
# Python sources need no rebuild (--symlink-install = develop mode).
#
# Usage: scripts/setup_env.sh [--force | --rebuild]
#   --force    reinstall requirements and rebuild the workspace
#   --rebuild  rebuild the workspace only
# Env:  PYTHON=python3.11   base interpreter for the venv (default: python3)
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
WS="$ROOT/ros2_ws"
REQ="$ROOT/requirements/requirements.txt"
CON="$ROOT/requirements/constraints.txt"
STAMP_DIR="$VENV/.sea-stamps"
INSTALL_STAMP="$STAMP_DIR/install"
BUILD_STAMP="$WS/install/.sea-build-stamp"
BASE_PY="${PYTHON:-python3}"

FORCE_INSTALL=0
FORCE_BUILD=0
for a in "$@"; do
  case "$a" in
    --force) FORCE_INSTALL=1; FORCE_BUILD=1 ;;
    --rebuild) FORCE_BUILD=1 ;;
    -h|--help) sed -n '2,24p' "$0"; exit 0 ;;
    *) echo "setup_env.sh: unknown argument: $a" >&2; exit 2 ;;
  esac
done

T0=$(date +%s%N)
log() { printf '[setup_env] %s\n' "$*"; }
die() { printf '[setup_env] ERROR: %s\n' "$*" >&2; exit 1; }

hash_files() {  # sha256 over the names and contents of the given files (sorted)
  local f
  for f in "$@"; do
    printf '%s\n' "${f#"$ROOT"/}"
    if [ -f "$f" ]; then sha256sum < "$f"; else echo "<missing>"; fi
  done | sha256sum | cut -d' ' -f1
}

# ---------------------------------------------------------------- 0. checks
for f in "$REQ" "$CON"; do [ -f "$f" ] || die "missing $f"; done
command -v "$BASE_PY" >/dev/null 2>&1 || die "base interpreter '$BASE_PY' not found (set PYTHON=...)"
BASE_PY_ID="$("$BASE_PY" -c 'import sys,sysconfig; print(sys.version.split()[0], sys.base_prefix, sysconfig.get_paths()["include"])')" \
  || die "'$BASE_PY' does not run"
case "$BASE_PY_ID" in
  3.11.*) ;;
  *) log "WARNING: base python is ${BASE_PY_ID%% *}; the ros-jazzy-* wheels here were tested with CPython 3.11" ;;
esac
for tool in cmake make g++; do
  command -v "$tool" >/dev/null 2>&1 || die "'$tool' not found: a C/C++ toolchain and CMake are needed to build sea_msgs"
done

# ---------------------------------------------------------------- 1. venv + pip
if [ -d "$VENV" ] && ! "$VENV/bin/python" -c 'import sys' >/dev/null 2>&1; then
  log "existing .venv is broken (base interpreter moved?); recreating"
  rm -rf "$VENV"
fi
if [ ! -x "$VENV/bin/python" ]; then
  log "creating .venv with $BASE_PY (${BASE_PY_ID%% *})"
  "$BASE_PY" -m venv "$VENV" || die "python -m venv failed (Debian: apt-get install python3-venv)"
  FORCE_INSTALL=1
fi
PY="$VENV/bin/python"

INSTALL_HASH="$( { hash_files "$REQ" "$CON"; echo "$BASE_PY_ID"; } | sha256sum | cut -d' ' -f1)"
if [ "$FORCE_INSTALL" = 1 ] || [ ! -f "$INSTALL_STAMP" ] || [ "$(cat "$INSTALL_STAMP")" != "$INSTALL_HASH" ]; then
  log "installing requirements into .venv (pinned by requirements/constraints.txt; ~1 min on a fresh venv)"
  rm -f "$INSTALL_STAMP"
  # (this machine's pip.conf names two absent local indexes: drop that noise, keep real errors)
  "$PY" -m pip install --quiet --progress-bar off -r "$REQ" -c "$CON" 2>&1 \
    | { grep -v "^WARNING: Location 'file://.*' is ignored: it is neither a file nor a directory" || true; } \
    || die "pip install failed (see the pip output above)"
  NEED_FIX=1
  FORCE_BUILD=1
else
  log "requirements up to date (.venv)"
  NEED_FIX=0
fi

# ---------------------------------------------------------------- 2. CMake include-path fix
if [ "$NEED_FIX" = 1 ] || [ ! -f "$INSTALL_STAMP" ]; then
  "$PY" - "$VENV" <<'PYEOF' || die "CMake include-path fix failed"
import os
import re
import sys
import sysconfig

import numpy

PY_INC = sysconfig.get_paths()["include"]
NP_INC = numpy.get_include()

# A path element inside a CMake string/list: delimited by quotes, ';' or whitespace.
_EL = r'[^;"\s()]*'
PY_RE = re.compile(r'(?<![^;"\s(])(/' + _EL + r'/include/python3\.\d+[a-z]*)(?=[;"\s)]|$)')
NP_RE = re.compile(r'(?<![^;"\s(])(/' + _EL + r'/numpy/(?:_core|core)/include)(?=[;"\s)]|$)')
INC_DIRS_RE = re.compile(r'INTERFACE_INCLUDE_DIRECTORIES\s+"([^"]*)"')


def fix_text(text):
    n = 0

    def sub(new):
        def _r(m):
            nonlocal n
            if m.group(1) == new:
                return m.group(1)
            n += 1
            return new
        return _r

    text = PY_RE.sub(sub(PY_INC), text)
    text = NP_RE.sub(sub(NP_INC), text)
    return text, n


def main(argv):
    prefix = os.path.abspath(argv[1] if len(argv) > 1 else sys.prefix)
    share = os.path.join(prefix, "share")
    if not os.path.isdir(share):
        print(f"fix_cmake_paths: no {share}", file=sys.stderr)
        return 1
    for inc, what in ((PY_INC, "Python.h"), (NP_INC, "numpy/arrayobject.h")):
        if not os.path.isfile(os.path.join(inc, what)):
            print(f"fix_cmake_paths: ERROR {what} not found under {inc}", file=sys.stderr)
            return 1
    changed_files = changed_paths = 0
    missing = []
    for root, _dirs, files in os.walk(share):
        for fn in files:
            if not fn.endswith(".cmake"):
                continue
            path = os.path.join(root, fn)
            try:
                with open(path, encoding="utf-8") as f:
                    text = f.read()
            except (UnicodeDecodeError, OSError):
                continue
            if "include" not in text:
                continue
            new, n = fix_text(text)
            if n:
                tmp = path + ".tmp-fix"
                with open(tmp, "w", encoding="utf-8") as f:
                    f.write(new)
                os.replace(tmp, path)
                changed_files += 1
                changed_paths += n
            # report any absolute include dir that still does not exist
            for m in INC_DIRS_RE.finditer(new):
                for el in m.group(1).split(";"):
                    if el.startswith("/") and "$" not in el and not os.path.exists(el):
                        missing.append((path, el))
    print(f"fix_cmake_paths: rewrote {changed_paths} include path(s) in {changed_files} file(s) "
          f"under {share} -> {PY_INC} , {NP_INC}")
    if missing:
        for path, el in missing:
            print(f"fix_cmake_paths: ERROR non-existent include dir {el} in {path}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
PYEOF
  mkdir -p "$STAMP_DIR"
  echo "$INSTALL_HASH" > "$INSTALL_STAMP"
fi

# ---------------------------------------------------------------- 3. colcon build
for p in sea_msgs sea_control sea_sim; do
  [ -e "$WS/src/$p/package.xml" ] || die "ros2_ws/src/$p/package.xml not found (symlink ros2_ws/src/$p -> ../../$p broken?)"
done
BUILD_INPUTS=()
while IFS= read -r -d '' f; do BUILD_INPUTS+=("$f"); done < <(
  {
    find "$ROOT/sea_msgs" -type f -not -name '*~' -print0
    for p in sea_control sea_sim; do
      find "$ROOT/$p" -maxdepth 2 \( -name package.xml -o -name setup.py -o -name setup.cfg \
        -o -path "$ROOT/$p/resource/*" -o -path "$ROOT/$p/launch/*" \) -type f -print0
    done
  } | LC_ALL=C sort -z
)
BUILD_HASH="$( {
  hash_files "${BUILD_INPUTS[@]}"
  # data_files are globbed at build time: a new/removed config file needs a rebuild
  (cd "$ROOT" && find -L config -type f 2>/dev/null | LC_ALL=C sort)
  find "$WS/src" -mindepth 1 -maxdepth 1 -printf '%f -> %l\n' | LC_ALL=C sort
  cat "$INSTALL_STAMP"
} | sha256sum | cut -d' ' -f1)"

if [ "$FORCE_BUILD" = 0 ] && [ -f "$BUILD_STAMP" ] && [ -f "$WS/install/setup.bash" ] \
   && [ "$(cat "$BUILD_STAMP")" = "$BUILD_HASH" ]; then
  log "ros2_ws up to date"
else
  log "building ros2_ws (colcon build --symlink-install)"
  rm -f "$BUILD_STAMP"
  # --symlink-install leaves links to files since renamed or removed (a moved
  # launch file or module): colcon stops on them ("doesn't exist"), so drop them
  find "$WS/build" "$WS/install" -xtype l -delete 2>/dev/null || true
  (
    cd "$WS"
    export VIRTUAL_ENV="$VENV"
    export PATH="$VENV/bin:$PATH"
    unset PYTHONHOME PYTHONPATH COLCON_PREFIX_PATH
    # Hermetic: the venv root is the only underlay (pitfall: else "No 'rosidl_typesupport_c' found").
    export AMENT_PREFIX_PATH="$VENV"
    export CMAKE_PREFIX_PATH="$VENV"
    colcon build --symlink-install --base-paths src \
      --event-handlers summary+ \
      --cmake-args -DPython3_EXECUTABLE="$PY" -DPYTHON_EXECUTABLE="$PY" \
                   -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release
  ) || die "colcon build failed; logs: ros2_ws/log/latest_build/<package>/stdout_stderr.log"
  # sanity: the generated message package imports in the runtime environment
  "$ROOT/scripts/run.sh" python -c 'from sea_msgs.msg import ActuatorState, ForceReference, MotorTorqueCommand, DisturbanceEstimate' \
    || die "build finished but 'from sea_msgs.msg import ...' fails (LD_LIBRARY_PATH/AMENT_PREFIX_PATH? see scripts/env.sh)"
  echo "$BUILD_HASH" > "$BUILD_STAMP"
fi

log "environment ready in $(( ($(date +%s%N) - T0) / 1000000 )) ms. Use: scripts/run.sh CMD...  or  source scripts/env.sh"
