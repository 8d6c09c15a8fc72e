#!/usr/bin/env bash
# scripts/install_ros_host.sh -- install and build the SEA stack on a ROS 2 Jazzy host:
# Ubuntu 24.04 with the ROS apt repository and ros-jazzy-* installed, or the ros:jazzy
# image (docker/Dockerfile runs this script). NOT for this development machine (Debian
# 12, ROS 2 from PyPI): that is scripts/setup_env.sh. See docs/ros-host.md.
#
# Steps, in order (each idempotent; a re-run does only what is missing):
#   1. register   rosdep init (if never run); rosdep/sea.yaml registered as
#                 /etc/ros/rosdep/sources.list.d/50-sea.list ("yaml file://..."); rosdep update
#   2. rosdep     apt-get update; rosdep install --from-paths sea_msgs sea_control sea_sim
#                 --ignore-src -y, the apt keys (rosdistro's); the sea-*-pip keys are skipped
#                 here (--skip-keys) and installed by step 3 into the venv: rosdep's pip
#                 installer would pip-install into the system python, which PEP 668 forbids
#   3. pip        python3 -m venv --system-site-packages $SEA_VENV; pip install of the pip
#                 set (the sea-*-pip keys the package.xml files use, pinned in
#                 rosdep/sea.yaml) constrained by requirements/constraints.txt minus numpy
#                 and the ros-*/colcon-* wheels (apt's NumPy 1.26 stays: ROS's apt message
#                 modules and sea_msgs are compiled against it)
#   4. build      colcon build in ros2_ws/, run by the venv's python (python -m colcon): the
#                 console scripts' shebangs then point at the venv, so `ros2 run` finds
#                 the pip packages
#   then:         source /opt/ros/jazzy/setup.bash && source ros2_ws/install/setup.bash
#                 ros2 run sea_control controller --ros-args -p mode:=mpc_dob
#
# Usage: scripts/install_ros_host.sh [--dry-run | --check] [--deps-only | --build-only]
#   (none)        run steps 1-4 (uses sudo for apt/rosdep/etc unless run as root)
#   --dry-run     print the commands of steps 1-4 without running anything
#   --check       runs anywhere (no ROS, no network, no root): validates rosdep/sea.yaml,
#                 that every key in the package.xml files is a standard rosdep key (the
#                 STANDARD_KEYS list below) or a key of rosdep/sea.yaml, that every pin
#                 in rosdep/sea.yaml matches requirements/constraints.txt; prints the pip set
#   --host-constraints  print the constraints step 3 uses (requirements/constraints.txt
#                 without numpy and the ros-*/colcon-* wheels, plus numpy<2)
#   --deps-only   steps 1-3 (docker/Dockerfile: a layer that only package.xml changes redo)
#   --build-only  step 4
# Env: SEA_VENV (default: $HOME/.venvs/sea-jazzy), ROS_DISTRO (default: jazzy),
#      PYTHON (interpreter for --check; default: python3, else the repo's .venv)
#
# UNTRIED: steps 1-4 have not been run anywhere yet (the development machine has no ROS
# apt install, no rosdep, no Docker). Only --check and --dry-run have been run.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SEA_YAML="$ROOT/rosdep/sea.yaml"
CONSTRAINTS="$ROOT/requirements/constraints.txt"
WS="$ROOT/ros2_ws"
PACKAGES=(sea_msgs sea_control sea_sim)
ROS_DISTRO="${ROS_DISTRO:-jazzy}"
ROS_SETUP="/opt/ros/$ROS_DISTRO/setup.bash"
SEA_VENV="${SEA_VENV:-$HOME/.venvs/sea-jazzy}"
ROSDEP_LIST="/etc/ros/rosdep/sources.list.d/50-sea.list"
ROSDEP_DEFAULT_LIST="/etc/ros/rosdep/sources.list.d/20-default.list"

# Standard rosdep keys the package.xml files may use: ROS 2 Jazzy packages
# (rosdistro jazzy/distribution.yaml) and python3-* keys (rosdistro rosdep/python.yaml),
# each checked present in ros/rosdistro 8468e88 (2026-08-22). A key not here and not in
# rosdep/sea.yaml fails --check (and tests/test_manifests.py, which reads this list).
# BEGIN STANDARD_KEYS
STANDARD_KEYS=(
  ament_cmake ament_index_python builtin_interfaces diagnostic_msgs launch launch_ros
  lifecycle_msgs rcl_interfaces rclpy rosgraph_msgs rosidl_default_generators
  rosidl_default_runtime sensor_msgs std_msgs std_srvs
  python3-hypothesis python3-matplotlib python3-numpy python3-packaging python3-pytest
  python3-pytest-xdist python3-tqdm python3-yaml
)
# END STANDARD_KEYS
# Also standard but deliberately not used (too old on Ubuntu 24.04; see rosdep/sea.yaml):
# python3-scipy (1.11 < 1.15), python3-can (4.1 < 4.6), python3-msgpack (1.0).

MODE=install
STEPS="register rosdep pip build"
for a in "$@"; do
  case "$a" in
    --dry-run) MODE=dry-run ;;
    --check) MODE=check ;;
    --host-constraints) MODE=host-constraints ;;
    --deps-only) STEPS="register rosdep pip" ;;
    --build-only) STEPS="build" ;;
    -h|--help) sed -n '2,39p' "$0"; exit 0 ;;
    *) echo "install_ros_host.sh: unknown argument: $a (see --help)" >&2; exit 2 ;;
  esac
done

log() { printf '[install_ros_host] %s\n' "$*"; }
die() { printf '[install_ros_host] ERROR: %s\n' "$*" >&2; exit 1; }

# A python with PyYAML for the manifest tool (a ROS host has python3-yaml; here: .venv).
pick_python() {
  local c
  for c in "${PYTHON:-}" python3 "$ROOT/.venv/bin/python"; do
    [ -n "$c" ] || continue
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import yaml' >/dev/null 2>&1; then
      echo "$c"; return 0
    fi
  done
  die "no python with PyYAML found (apt-get install python3-yaml, or set PYTHON=...)"
}

# The manifest tool: reads the package.xml files, rosdep/sea.yaml and the constraints.
#   manifest check        validate (exit 1 on a problem) and print the pip set
#   manifest pip-keys     the sea-*-pip keys the package.xml files use, space separated
#   manifest pip-set      their pinned pip requirements, one a line
#   manifest constraints  requirements/constraints.txt for a ROS host (stdout)
manifest() {
  "$PY" - "$1" "$ROOT" "${STANDARD_KEYS[*]}" "${PACKAGES[*]}" <<'PYEOF'
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import yaml

cmd, root, standard, packages = sys.argv[1], Path(sys.argv[2]), set(sys.argv[3].split()), sys.argv[4].split()
DEP_TAGS = ("depend", "build_depend", "buildtool_depend", "build_export_depend",
            "exec_depend", "test_depend", "doc_depend")
# Kept from apt on a ROS host (ROS's apt-built message modules use NumPy's C API), and the
# PyPI-only ROS wheels / colcon of the development machine: not pinned on a ROS host.
HOST_UNPINNED = re.compile(r"^(numpy|ros-.*|colcon-.*)$", re.I)
errors = []


def norm(name):
    return re.sub(r"[-_.]+", "-", name).lower()


def split_req(req):
    m = re.match(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(\[[^\]]*\])?\s*(.*)$", req)
    return (m.group(1), m.group(3).strip()) if m else (req, "")


def load_constraints():
    pins = {}
    for line in (root / "requirements" / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, spec = split_req(line)
            pins[norm(name)] = spec
    return pins


def load_sea():
    try:
        data = yaml.safe_load((root / "rosdep" / "sea.yaml").read_text())
    except (OSError, yaml.YAMLError) as err:
        errors.append(f"rosdep/sea.yaml: does not load: {err}")
        return {}
    if not isinstance(data, dict):
        errors.append("rosdep/sea.yaml: not a mapping of rosdep keys")
        return {}
    pip = {}
    for key, rule in data.items():
        if key in standard:
            errors.append(f"rosdep/sea.yaml: {key} is a standard rosdep key; do not redefine it")
        if not isinstance(rule, dict) or not rule:
            errors.append(f"rosdep/sea.yaml: {key}: no OS rules")
            continue
        lists = []
        for os_name in ("ubuntu", "debian"):
            r = rule.get(os_name)
            pkgs = r.get("pip", {}).get("packages") if isinstance(r, dict) and isinstance(r.get("pip"), dict) else None
            if not (isinstance(pkgs, list) and pkgs and all(isinstance(p, str) for p in pkgs)):
                errors.append(f"rosdep/sea.yaml: {key}: {os_name} needs 'pip: packages: [...]'")
                continue
            lists.append(pkgs)
        if len(lists) == 2 and lists[0] != lists[1]:
            errors.append(f"rosdep/sea.yaml: {key}: ubuntu and debian pip packages differ")
        if lists:
            pip[key] = lists[0]
    return pip


def used_keys():
    used = {}
    for pkg in packages:
        path = root / pkg / "package.xml"
        try:
            tree = ET.parse(path)
        except (OSError, ET.ParseError) as err:
            errors.append(f"{pkg}/package.xml: {err}")
            continue
        for tag in DEP_TAGS:
            for el in tree.getroot().iter(tag):
                used.setdefault((el.text or "").strip(), set()).add(f"{pkg}/package.xml")
    return used


pins = load_constraints()
sea = load_sea()
used = used_keys()
for key, where in sorted(used.items()):
    if key in packages:
        continue   # a package of this workspace (--ignore-src)
    if key not in standard and key not in sea:
        errors.append(f"{', '.join(sorted(where))}: key {key!r} is neither a standard rosdep key "
                      "(STANDARD_KEYS in scripts/install_ros_host.sh) nor in rosdep/sea.yaml")
for key, reqs in sorted(sea.items()):
    for req in reqs:
        name, spec = split_req(req)
        pin = pins.get(norm(name))
        if not spec.startswith("==") or pin is None or spec != pin:
            errors.append(f"rosdep/sea.yaml: {key}: {req!r} is not pinned as in "
                          f"requirements/constraints.txt ({name}{pin or ' not pinned there'})")
used_pip = sorted(k for k in sea if k in used)
pip_set = [req for k in used_pip for req in sea[k]]

if cmd == "pip-keys":
    print(" ".join(used_pip))
elif cmd == "pip-set":
    print("\n".join(pip_set))
elif cmd == "constraints":
    print("# requirements/constraints.txt for a ROS 2 Jazzy host, written by scripts/install_ros_host.sh:")
    print("# without numpy (apt's, <2: ROS's apt message modules are built on it) and the ros-*/colcon-* wheels.")
    for line in (root / "requirements" / "constraints.txt").read_text().splitlines():
        s = line.split("#", 1)[0].strip()
        if s and HOST_UNPINNED.match(norm(split_req(s)[0])):
            continue
        print(line)
    print("numpy<2")
elif cmd == "check":
    unused = sorted(set(sea) - set(used))
    for key in unused:
        print(f"note: rosdep/sea.yaml: {key} is used by no package.xml")
    print(f"package.xml keys: {len(used)} ({sum(1 for k in used if k in standard)} standard, "
          f"{sum(1 for k in used if k in sea)} from rosdep/sea.yaml, "
          f"{sum(1 for k in used if k in packages)} workspace packages)")
    print("pip set (rosdep/sea.yaml, pinned as in requirements/constraints.txt):")
    for req in pip_set:
        print(f"  {req}")
if errors:
    for e in errors:
        print(f"ERROR: {e}", file=sys.stderr)
    sys.exit(1)
if cmd == "check":
    print("check: OK")
PYEOF
}

PY="$(pick_python)"

if [ "$MODE" = check ]; then
  log "check (no ROS needed): $SEA_YAML, ${PACKAGES[*]/%//package.xml}, $CONSTRAINTS"
  manifest check
  exit $?
fi
if [ "$MODE" = host-constraints ]; then manifest constraints; exit $?; fi

PIP_KEYS="$(manifest pip-keys)" || die "manifest check failed; run: $0 --check"
mapfile -t PIP_SET < <(manifest pip-set)

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

# run CMD...: print it; run it unless --dry-run
run() {
  printf '+'; printf ' %q' "$@"; printf '\n'
  if [ "$MODE" != dry-run ]; then "$@"; fi
}
# source the ROS underlay (its setup.bash breaks under set -u)
ros_env() {
  if [ "$MODE" = dry-run ]; then printf '+ source %s\n' "$ROS_SETUP"; return 0; fi
  [ -f "$ROS_SETUP" ] || die "$ROS_SETUP not found: install ROS 2 $ROS_DISTRO first (apt: ros-$ROS_DISTRO-ros-base, ros-dev-tools)"
  set +u
  # shellcheck disable=SC1090
  source "$ROS_SETUP"
  set -u
}
need_apt() {  # need_apt CHECK-COMMAND apt-package...: install the packages if the check fails
  local check="$1"; shift
  if [ "$MODE" = dry-run ] || ! bash -c "$check" >/dev/null 2>&1; then
    run $SUDO apt-get install -y --no-install-recommends "$@"
  fi
}

step_register() {
  log "1. rosdep: register rosdep/sea.yaml, rosdep update"
  APT_UPDATED=1
  run $SUDO apt-get update
  need_apt "command -v rosdep" python3-rosdep
  if [ "$MODE" = dry-run ] || [ ! -f "$ROSDEP_DEFAULT_LIST" ]; then
    printf '  (only if %s is missing)\n' "$ROSDEP_DEFAULT_LIST"
    run $SUDO rosdep init
  fi
  local line="yaml file://$SEA_YAML"
  if [ "$MODE" = dry-run ] || [ "$(cat "$ROSDEP_LIST" 2>/dev/null || true)" != "$line" ]; then
    printf '+ echo %q | %s tee %q\n' "$line" "${SUDO:-}" "$ROSDEP_LIST"
    if [ "$MODE" != dry-run ]; then
      $SUDO mkdir -p "$(dirname "$ROSDEP_LIST")"
      echo "$line" | $SUDO tee "$ROSDEP_LIST" >/dev/null
    fi
  fi
  # rosdep update as the user who runs rosdep install (not with sudo)
  run rosdep update --rosdistro "$ROS_DISTRO"
  local k
  for k in $PIP_KEYS; do   # the registration took: each sea key resolves to pip
    run rosdep resolve "$k" --rosdistro "$ROS_DISTRO"
  done
}

step_rosdep() {
  log "2. rosdep install (apt keys; the sea-*-pip keys are step 3)"
  [ "${APT_UPDATED:-0}" = 1 ] || run $SUDO apt-get update
  ros_env
  local skip=() k
  for k in $PIP_KEYS; do skip+=(--skip-keys "$k"); done
  printf '+ cd %q\n' "$ROOT"
  (cd "$ROOT" && run rosdep install --from-paths "${PACKAGES[@]}" --ignore-src -y \
      --rosdistro "$ROS_DISTRO" "${skip[@]}")
}

step_pip() {
  log "3. pip: the pip set into $SEA_VENV (--system-site-packages: sees apt's ROS and NumPy)"
  need_apt "python3 -c 'import ensurepip, venv'" python3-venv
  if [ "$MODE" = dry-run ] || [ ! -x "$SEA_VENV/bin/python" ]; then
    run python3 -m venv --system-site-packages "$SEA_VENV"
  fi
  run touch "$SEA_VENV/COLCON_IGNORE"
  # colcon from apt, run by the venv's python in step 4 (the ros:jazzy image has it)
  need_apt "'$SEA_VENV/bin/python' -c 'import colcon_core'" python3-colcon-common-extensions
  printf '+ %s --host-constraints > %q\n' "$0" "$SEA_VENV/sea-constraints.txt"
  if [ "$MODE" != dry-run ]; then manifest constraints > "$SEA_VENV/sea-constraints.txt"; fi
  run "$SEA_VENV/bin/python" -m pip install --disable-pip-version-check \
      -c "$SEA_VENV/sea-constraints.txt" "${PIP_SET[@]}"
  printf '+ %s -c <import the pip set; numpy < 2, scipy >= 1.15, python-can >= 4.6>\n' "$SEA_VENV/bin/python"
  [ "$MODE" = dry-run ] || "$SEA_VENV/bin/python" -c 'import numpy, scipy, osqp, can, cantools, mcap, mcap_ros2, zstandard, lz4, msgpack, dask.distributed
v = lambda s: tuple(int(p) for p in s.split(".")[:2])
assert v(numpy.__version__) < (2, 0), f"numpy {numpy.__version__}: apt NumPy 1.x expected"
assert v(scipy.__version__) >= (1, 15), f"scipy {scipy.__version__} < 1.15"
assert v(can.__version__) >= (4, 6), f"python-can {can.__version__} < 4.6"
print("venv ok: numpy", numpy.__version__, "scipy", scipy.__version__, "osqp", osqp.__version__,
      "python-can", can.__version__, "cantools", cantools.__version__)'
}

step_build() {
  log "4. colcon build (the venv's python runs colcon)"
  ros_env
  printf '+ cd %q\n' "$WS"
  (cd "$WS" && run "$SEA_VENV/bin/python" -m colcon build --base-paths src \
      --event-handlers console_direct+ --cmake-args -DBUILD_TESTING=OFF)
}

log "mode: $MODE; steps: $STEPS; venv: $SEA_VENV; ROS $ROS_DISTRO"
for s in $STEPS; do "step_$s"; done

cat <<EOF

Then, in each shell that runs the stack:
  source $ROS_SETUP
  source $WS/install/setup.bash
  ros2 run sea_control controller --ros-args -p mode:=mpc_dob
EOF
