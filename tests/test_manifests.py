"""The package.xml files declare what the code needs, by keys a ROS 2 Jazzy host resolves.

(a) every third-party module imported under sea_control/ (and, separately, sea_sim/)
    maps (IMPORT_TO_KEY) to an exec_depend of that package, and every exec_depend is
    imported or listed in NOT_IMPORTED with the reason; the imports of tests/ map to a
    key some package.xml declares (exec or test);
(b) every key in every package.xml is a standard rosdep key (STANDARD_KEYS in
    scripts/install_ros_host.sh, read from there), a workspace package, or a key of
    rosdep/sea.yaml;
(c) every pip entry of rosdep/sea.yaml is pinned `==` as in requirements/constraints.txt.
The last tests plant a fault of each kind in a temporary copy and see each check fail.
Plain Python: no ROS, no network; the two script tests run bash.
"""
from __future__ import annotations

import ast
import functools
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = "scripts/install_ros_host.sh"
WORKSPACE = ("sea_msgs", "sea_control", "sea_sim")
PY_PACKAGES = ("sea_control", "sea_sim")
DEP_TAGS = ("depend", "build_depend", "buildtool_depend", "build_export_depend",
            "exec_depend", "test_depend", "doc_depend")
RUN_TAGS = ("depend", "exec_depend")

# import name -> rosdep key (standard, or rosdep/sea.yaml for the pip-only ones)
IMPORT_TO_KEY = {
    # ROS 2 (rosdep resolves them to ros-jazzy-* apt packages)
    "rclpy": "rclpy", "std_msgs": "std_msgs", "sensor_msgs": "sensor_msgs",
    "diagnostic_msgs": "diagnostic_msgs", "lifecycle_msgs": "lifecycle_msgs",
    "rcl_interfaces": "rcl_interfaces", "rosgraph_msgs": "rosgraph_msgs",
    "std_srvs": "std_srvs", "builtin_interfaces": "builtin_interfaces",
    "ament_index_python": "ament_index_python", "launch": "launch", "launch_ros": "launch_ros",
    # apt (standard rosdep keys; Ubuntu 24.04's versions suffice)
    "numpy": "python3-numpy", "yaml": "python3-yaml", "matplotlib": "python3-matplotlib",
    "tqdm": "python3-tqdm", "pytest": "python3-pytest", "hypothesis": "python3-hypothesis",
    "packaging": "python3-packaging",
    # pip (rosdep/sea.yaml): no rosdep key, or apt's is too old
    "scipy": "sea-python3-scipy-pip",          # >= 1.15 (tuning's rng=); apt 1.11
    "osqp": "sea-python3-osqp-pip",
    "can": "sea-python3-can-pip",              # python-can >= 4.6 (cantools 45); apt 4.1
    "cantools": "sea-python3-cantools-pip",
    "canopen": "sea-python3-canopen-pip",
    "mcap": "sea-python3-mcap-pip",
    "mcap_ros2": "sea-python3-mcap-ros2-support-pip",
    "zstandard": "sea-python3-zstandard-pip",
    "lz4": "sea-python3-lz4-pip",
    "msgpack": "sea-python3-msgpack-pip",
    "dask": "sea-python3-dask-distributed-pip",
    "rosbags": "sea-python3-rosbags-pip",      # tests only: an independent rosbag2 reader
    # workspace packages
    "sea_msgs": "sea_msgs", "sea_control": "sea_control", "sea_sim": "sea_sim",
}
# Imported, deliberately not declared.
OPTIONAL_IMPORTS = {
    "ray": "sea_sim.analysis.parallel --backend ray; without Ray it raises BackendUnavailable "
           "with the pip command",
}
# Declared run-time dependencies the code does not import.
NOT_IMPORTED = {
    "sea_control": {
        "std_msgs": "the MCAP recorder reads std_msgs/Header's .msg from the ament index",
        "sea-python3-msgpack-pip": "python-can's udp_multicast interface imports msgpack",
    },
    "sea_sim": {},
}
# Test dependencies the tests load without an import statement.
TEST_TOOLS = {"sea-python3-import-linter-pip": 'importorskip("importlinter")'}
# Version floors a pin must satisfy (why the apt package is not used).
MINIMUM = {"scipy": (1, 15), "python-can": (4, 6)}


# ------------------------------------------------------------------ helpers
def norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def split_req(req: str) -> tuple[str, str]:
    m = re.match(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(\[[^\]]*\])?\s*(.*)$", req)
    return m.group(1), m.group(3).strip()


def standard_keys(root: Path = ROOT) -> set[str]:
    text = (root / SCRIPT).read_text()
    m = re.search(r"# BEGIN STANDARD_KEYS\nSTANDARD_KEYS=\((.*?)\)\n# END STANDARD_KEYS", text, re.S)
    assert m, f"{SCRIPT}: no STANDARD_KEYS block"
    return set(m.group(1).split())


def manifest_keys(root: Path, pkg: str, tags=DEP_TAGS) -> dict[str, str]:
    """key -> tag, for the dependency tags of pkg/package.xml."""
    tree = ET.parse(root / pkg / "package.xml")
    return {(el.text or "").strip(): tag for tag in tags for el in tree.getroot().iter(tag)}


def sea_yaml(root: Path = ROOT) -> dict:
    return yaml.safe_load((root / "rosdep" / "sea.yaml").read_text())


def pins(root: Path = ROOT) -> dict[str, str]:
    out = {}
    for line in (root / "requirements" / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, spec = split_req(line)
            out[norm(name)] = spec
    return out


@functools.lru_cache(maxsize=None)
def third_party_imports(directory: Path, skip=("setup.py",),
                        skip_dirs=("test",)) -> dict[str, set[str]]:
    """top-level module -> files (relative to directory's parent) importing it, stdlib left out.
    A package's test/ folder (with the shared test helpers) is the tests' (test_depend), not
    the package's run-time imports."""
    found: dict[str, set[str]] = {}
    for path in sorted(directory.rglob("*.py")):
        rel_parts = path.relative_to(directory).parts
        if path.name in skip or "__pycache__" in path.parts or rel_parts[0] in skip_dirs:
            continue
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names:
                    found.setdefault(top, set()).add(str(path.relative_to(directory.parent)))
    return found


def undeclared(root: Path, pkg: str) -> list[str]:
    declared = manifest_keys(root, pkg, RUN_TAGS)
    problems = []
    for module, files in sorted(third_party_imports(root / pkg).items()):
        if module == pkg or module in OPTIONAL_IMPORTS:
            continue
        key = IMPORT_TO_KEY.get(module)
        if key is None:
            problems.append(f"{module} (imported in {sorted(files)[0]}) has no rosdep key in "
                            f"IMPORT_TO_KEY of tests/test_manifests.py; add it there and to "
                            f"{pkg}/package.xml")
            continue
        if key in WORKSPACE and pkg in manifest_keys(root, key, RUN_TAGS):
            continue   # an import against the package order (layering: not this test's job)
        if key not in declared:
            problems.append(f"{module} (imported in {sorted(files)[0]}) is not declared in "
                            f"{pkg}/package.xml: add <exec_depend>{key}</exec_depend>")
    return problems


def unused(root: Path, pkg: str) -> list[str]:
    imported = {IMPORT_TO_KEY.get(m) for m in third_party_imports(root / pkg)}
    return [f"{pkg}/package.xml declares {key} ({tag}) but nothing under {pkg}/ imports it "
            f"(and NOT_IMPORTED gives no reason)"
            for key, tag in sorted(manifest_keys(root, pkg, RUN_TAGS).items())
            if key not in imported and key not in NOT_IMPORTED[pkg]]


def unresolved(root: Path) -> list[str]:
    known = standard_keys(root) | set(sea_yaml(root)) | set(WORKSPACE)
    return [f"{pkg}/package.xml: <{tag}>{key}</{tag}> is neither a standard rosdep key "
            f"(STANDARD_KEYS in {SCRIPT}) nor a key of rosdep/sea.yaml"
            for pkg in WORKSPACE for key, tag in sorted(manifest_keys(root, pkg).items())
            if key not in known]


def pin_mismatches(root: Path) -> list[str]:
    have = pins(root)
    out = []
    for key, rule in sea_yaml(root).items():
        for os_name in ("ubuntu", "debian"):
            for req in rule[os_name]["pip"]["packages"]:
                name, spec = split_req(req)
                pin = have.get(norm(name))
                if pin is None or spec != pin:
                    out.append(f"rosdep/sea.yaml: {key} ({os_name}): {req!r}, but "
                               f"requirements/constraints.txt has {name}{pin or ' unpinned'}")
    return out


def run_script(root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(root / SCRIPT), *args], capture_output=True, text=True,
                          timeout=60, env={"PATH": "/usr/bin:/bin", "HOME": str(root),
                                           "PYTHON": sys.executable})


# ------------------------------------------------------------------ (a)
@pytest.mark.parametrize("pkg", PY_PACKAGES)
def test_every_import_is_declared(pkg):
    problems = undeclared(ROOT, pkg)
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("pkg", PY_PACKAGES)
def test_nothing_declared_is_unused(pkg):
    problems = unused(ROOT, pkg)
    assert not problems, "\n".join(problems)


# A package's test/ needs what that package declares (colcon test runs it alone); the
# repository's tests/ may use anything a workspace package declares.
TEST_DIRS = {"sea_control/test": ("sea_control",), "sea_sim/test": ("sea_sim", "sea_control"),
             "tests": WORKSPACE}
# the test helpers every test folder imports (shared_fixtures, launch_structure): on
# sys.path through pytest.ini's pythonpath
SHARED_TEST_HELPERS = "sea_control/test"


@pytest.mark.parametrize("test_dir", sorted(TEST_DIRS))
def test_imports_of_the_tests_are_declared(test_dir):
    declared = {k for pkg in TEST_DIRS[test_dir] for k in manifest_keys(ROOT, pkg)}
    local = {p.stem for d in (test_dir, SHARED_TEST_HELPERS) for p in (ROOT / d).glob("*.py")}
    problems = [f"{test_dir}/: {m} (in {sorted(f)[0]}) maps to {IMPORT_TO_KEY.get(m)!r}, "
                f"which no package.xml of {TEST_DIRS[test_dir]} declares (add a <test_depend>)"
                for m, f in sorted(third_party_imports(ROOT / test_dir, skip=(),
                                                       skip_dirs=()).items())
                if m not in local and m not in OPTIONAL_IMPORTS
                and m not in TEST_DIRS[test_dir]
                and IMPORT_TO_KEY.get(m) not in declared]
    assert not problems, "\n".join(problems)


def test_test_tools_are_declared_and_used():
    tests_text = "".join(p.read_text() for d in TEST_DIRS for p in (ROOT / d).glob("test_*.py")
                         if p.name != "test_manifests.py")
    for key, marker in TEST_TOOLS.items():
        assert marker in tests_text, f"{key}: no test uses it ({marker})"
        for pkg in PY_PACKAGES:
            assert manifest_keys(ROOT, pkg).get(key) == "test_depend", f"{pkg}: {key}"


def test_optional_imports_are_optional():
    """Each undeclared import sits in a try whose handler catches ImportError."""
    for module in OPTIONAL_IMPORTS:
        for pkg in PY_PACKAGES:
            for rel in third_party_imports(ROOT / pkg).get(module, ()):
                tree = ast.parse((ROOT / rel).read_text())
                guarded = [n for n in ast.walk(tree) if isinstance(n, ast.Try)
                           and any(isinstance(h.type, ast.Name) and h.type.id in
                                   ("ImportError", "ModuleNotFoundError") for h in n.handlers)
                           and any(isinstance(s, (ast.Import, ast.ImportFrom)) and
                                   module in ast.unparse(s) for b in n.body for s in ast.walk(b))]
                assert guarded, f"{rel} imports {module} (OPTIONAL_IMPORTS) outside a try/except ImportError"


# ------------------------------------------------------------------ (b)
def test_every_key_resolves():
    problems = unresolved(ROOT)
    assert not problems, "\n".join(problems)


def test_sea_yaml_is_a_pip_only_rosdep_source():
    data = sea_yaml()
    standard = standard_keys()
    assert isinstance(data, dict) and data
    for key, rule in data.items():
        assert key.startswith("sea-") and key.endswith("-pip"), key
        assert key not in standard, f"{key} redefines a standard key"
        assert set(rule) == {"ubuntu", "debian"}, key
        assert rule["ubuntu"] == rule["debian"], key
        assert set(rule["ubuntu"]) == {"pip"} and rule["ubuntu"]["pip"]["packages"], key


def test_every_sea_key_is_used():
    used = {k for pkg in WORKSPACE for k in manifest_keys(ROOT, pkg)}
    assert not sorted(set(sea_yaml()) - used)


# ------------------------------------------------------------------ (c)
def test_sea_yaml_pins_match_constraints():
    problems = pin_mismatches(ROOT)
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("dist", sorted(MINIMUM))
def test_pins_meet_the_floors(dist):
    version = tuple(int(p) for p in pins()[norm(dist)].lstrip("=").split(".")[:2])
    assert version >= MINIMUM[dist], f"{dist} {version} < {MINIMUM[dist]}"


# ------------------------------------------------------------------ the script
def test_script_check_mode():
    r = run_script(ROOT, "--check")
    assert r.returncode == 0, r.stdout + r.stderr
    listed = set(re.findall(r"^  (\S+==\S+)$", r.stdout, re.M))
    expected = {req for rule in sea_yaml().values() for req in rule["ubuntu"]["pip"]["packages"]}
    assert listed == expected
    assert "check: OK" in r.stdout


def test_script_dry_run_prints_the_steps_in_order():
    r = run_script(ROOT, "--dry-run")
    assert r.returncode == 0, r.stdout + r.stderr
    order = ["\n+ rosdep init", "50-sea.list", "\n+ rosdep update", "\n+ rosdep resolve sea-",
             "\n+ rosdep install --from-paths sea_msgs sea_control sea_sim --ignore-src -y",
             "-m venv --system-site-packages", "-m pip install", "-m colcon build",
             "\n  source /opt/ros/jazzy/setup.bash",
             "\n  ros2 run sea_control controller --ros-args -p mode:=mpc_dob"]
    at = [r.stdout.find(s) for s in order]
    assert all(i >= 0 for i in at), dict(zip(order, at))
    assert at == sorted(at), dict(zip(order, at))
    assert set(re.findall(r"--skip-keys (\S+)", r.stdout)) == set(sea_yaml())
    assert "numpy<2" not in r.stdout   # constraints are written, not printed, in a dry run


# ------------------------------------------------------------------ each check can fail
@pytest.fixture
def copy(tmp_path):
    for d in (*WORKSPACE, "rosdep", "requirements", "scripts"):
        shutil.copytree(ROOT / d, tmp_path / d, symlinks=True,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return tmp_path


def _edit(path: Path, old: str, new: str):
    text = path.read_text()
    assert old in text, (path, old)
    path.write_text(text.replace(old, new, 1))


def test_planted_undeclared_import_fails(copy):
    (copy / "sea_sim" / "sea_sim" / "planted.py").write_text(
        "def f():\n    import osqp\n    import zstandard.foo\n")
    problems = undeclared(copy, "sea_sim")
    assert any("osqp" in p and "sea_sim/package.xml" in p and "planted.py" in p for p in problems)
    assert any("zstandard" in p for p in problems)
    assert undeclared(ROOT, "sea_sim") == []


def test_planted_unknown_module_fails(copy):
    (copy / "sea_control" / "sea_control" / "planted.py").write_text("import torch\n")
    assert any("torch" in p and "IMPORT_TO_KEY" in p for p in undeclared(copy, "sea_control"))


def test_planted_unused_declaration_fails(copy):
    _edit(copy / "sea_sim" / "package.xml", "<exec_depend>rclpy</exec_depend>",
          "<exec_depend>rclpy</exec_depend>\n  <exec_depend>sensor_msgs</exec_depend>")
    assert any("sensor_msgs" in p for p in unused(copy, "sea_sim"))


def test_planted_unresolvable_key_fails(copy):
    _edit(copy / "sea_control" / "package.xml", "sea-python3-osqp-pip", "python3-osqp")
    assert any("python3-osqp" in p for p in unresolved(copy))
    r = run_script(copy, "--check")
    assert r.returncode == 1 and "python3-osqp" in r.stderr


def test_planted_pin_mismatch_fails(copy):
    _edit(copy / "requirements" / "constraints.txt", "osqp==1.1.3", "osqp==1.1.4")
    assert any("osqp" in p for p in pin_mismatches(copy))
    r = run_script(copy, "--check")
    assert r.returncode == 1 and "osqp" in r.stderr


def test_planted_bad_yaml_fails(copy):
    (copy / "rosdep" / "sea.yaml").write_text("sea-x-pip: [unclosed\n")
    r = run_script(copy, "--check")
    assert r.returncode == 1 and "does not load" in r.stderr


# ------------------------------------------------------------------ docker (static: no engine here)
def test_dockerignore_keeps_the_environment_and_outputs_out():
    lines = {l.strip() for l in (ROOT / ".dockerignore").read_text().splitlines()
             if l.strip() and not l.startswith("#")}
    for entry in (".venv", "ros2_ws/build", "ros2_ws/install", "ros2_ws/log", "results",
                  "recordings", ".git", "**/__pycache__", ".pytest_cache", ".hypothesis"):
        assert entry in lines, entry
    assert not any(l.startswith("ros2_ws/src") or l in ("ros2_ws", "config", "rosdep")
                   for l in lines)


def test_dockerfile_installs_through_the_host_script():
    text = (ROOT / "docker" / "Dockerfile").read_text()
    runs = " ".join(re.findall(r"^RUN ((?:.*\\\n)*.*)", text, re.M))
    assert re.search(r"^FROM ros:jazzy$", text, re.M)
    assert "scripts/install_ros_host.sh --deps-only" in runs
    assert "scripts/install_ros_host.sh --build-only" in runs
    assert "pip" not in runs and "colcon build" not in runs and "apt-get install" not in runs
    # the dependency layer copies every file the script reads for steps 1-3
    for path in ("scripts/install_ros_host.sh", "rosdep/", "requirements/constraints.txt",
                 *(f"{p}/package.xml" for p in WORKSPACE)):
        assert re.search(rf"^COPY {re.escape(path)} ", text, re.M), path


def test_compose_run_ends_with_the_plant():
    compose = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    text = (ROOT / "docker" / "compose.yaml").read_text()
    default = [n for n, s in compose["services"].items() if "profiles" not in s]
    assert default == ["stack"]
    assert compose["services"]["stack"]["command"][:4] == ["ros2", "run", "sea_sim", "bringup"]
    assert "--exit-code-from stack" in text and "--exit-code-from sim" in text
    for name, svc in compose["services"].items():
        for m in re.finditer(r"ros2 run (\w+) (\w+)", str(svc["command"]) if isinstance(
                svc["command"], str) else " ".join(svc["command"])):
            setup = (ROOT / m.group(1) / "setup.py").read_text()
            assert re.search(rf"'{m.group(2)} = ", setup), f"{name}: no {m.group(1)} {m.group(2)}"


def test_docs_commands_match_the_files():
    text = (ROOT / "docs" / "ros-host.md").read_text()
    for key, rule in sea_yaml().items():
        assert f"--skip-keys {key}" in text, key
        for req in rule["ubuntu"]["pip"]["packages"]:
            assert req in text, req
    for cmd in ("rosdep update", "rosdep install --from-paths sea_msgs sea_control sea_sim",
                "python3 -m venv --system-site-packages", "-m colcon build",
                "source ros2_ws/install/setup.bash",
                "ros2 run sea_control controller --ros-args -p mode:=mpc_dob"):
        assert cmd in text, cmd
