"""Install from the manifests alone: a fresh venv that holds only what the
package.xml files declare (mapped through rosdep/sea.yaml and the ROS wheels) runs
the robot and the simulator. It fails when a manifest misses a dependency.

The fresh venv is built without a download: each declared distribution, and the
distributions it requires (its metadata's Requires-Dist, markers evaluated), is
linked file by file (its RECORD) from the set-up `.venv` into the new one. That is
exactly the set pip would install for those requirements, from the same wheels.
Two views, as two kinds of host install them:
- the robot: sea_msgs + sea_control (no sea_sim on the path): the controller node
  starts with the shipped parameters, and a recording is scored;
- the simulator: + sea_sim: a short lockstep run of the node graph, recorded.
On a ROS 2 host the same manifests go through rosdep and pip
(scripts/install_ros_host.sh); that path is untried here (no apt ROS, no rosdep).
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import venv
import xml.etree.ElementTree as ET
from functools import lru_cache
from importlib import metadata
from pathlib import Path

import pytest
import yaml
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
INSTALL = ROOT / "ros2_ws" / "install"
RUN_TAGS = ("depend", "exec_depend")
# The python3-* rosdep keys the manifests use -> the pip distribution rosdep's apt
# package stands for (the ROS wheels' numpy is the set-up venv's).
PYTHON_KEYS = {"python3-numpy": "numpy", "python3-yaml": "PyYAML",
               "python3-matplotlib": "matplotlib", "python3-tqdm": "tqdm"}
# What a ROS host has without any package asking for it: the middleware of ros-base.
HOST_BASE = ("ros-rmw-fastrtps-cpp",)
# Declared, but no wheel of them exists (see /work/shared/notes): only the launch files
# import them, and those are not run here.
NO_WHEEL = {"launch", "launch_ros"}

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)


def run_keys(pkg: str) -> list[str]:
    tree = ET.parse(ROOT / pkg / "package.xml")
    return [(el.text or "").strip() for tag in RUN_TAGS for el in tree.getroot().iter(tag)]


@lru_cache(maxsize=None)
def ros_package_providers() -> dict[str, str]:
    """ROS package name -> the ros-* distribution whose files register it in the ament index."""
    out = {}
    for dist in metadata.distributions():
        name = dist.metadata["Name"] or ""
        if not name.startswith("ros-"):
            continue
        for f in dist.files or ():
            parts = Path(str(f)).parts
            if "resource_index" in parts and len(parts) >= 2 and parts[-2] == "packages":
                out.setdefault(parts[-1], name)
    return out


def distributions_for(key: str) -> list[str]:
    """The pip distributions a rosdep key resolves to (none for a workspace package)."""
    if key in ("sea_msgs", "sea_control", "sea_sim"):
        return []
    if key in PYTHON_KEYS:
        return [PYTHON_KEYS[key]]
    rules = yaml.safe_load((ROOT / "rosdep" / "sea.yaml").read_text())
    if key in rules:
        return [Requirement(req).name for req in rules[key]["debian"]["pip"]["packages"]]
    provider = ros_package_providers().get(key)
    if provider is None and key in NO_WHEEL:
        return []
    assert provider, f"rosdep key {key!r}: no ROS wheel registers that package"
    return [provider]


def closure(names: list[str]) -> set[str]:
    """The distributions pip would install for these requirements (no extras)."""
    seen: set[str] = set()
    todo = list(names)
    while todo:
        name = todo.pop()
        key = re.sub(r"[-_.]+", "-", name).lower()
        if key in seen:
            continue
        seen.add(key)
        for req in metadata.distribution(name).requires or ():
            r = Requirement(req)
            if r.marker is None or r.marker.evaluate({"extra": ""}):
                todo.append(r.name)
    return seen


def make_view(where: Path, dists: set[str]) -> Path:
    """A venv with exactly `dists` installed (their files linked); returns its python.

    Each module's byte code is linked beside it (pip compiles what it installs; some
    RECORDs list their __pycache__, the ROS wheels' do not): without it every process
    in the view compiles numpy, scipy, rclpy... from source, and, under
    PYTHONDONTWRITEBYTECODE, again in each process. A .pyc in __pycache__ is only
    ever loaded for its own .py, so this makes nothing importable that was not."""
    venv.create(where, with_pip=False, symlinks=True)
    site = next((where / "lib").glob("python3.*")) / "site-packages"
    for name in sorted(dists):
        dist = metadata.distribution(name)
        for f in dist.files or ():
            src = Path(dist.locate_file(f)).resolve()
            dst = Path(os.path.normpath(site / f))
            if "__pycache__" in dst.parts or not src.is_file() or dst.exists():
                continue
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.symlink(src, dst)
            if dst.suffix == ".py":  # where pip puts it, whatever sys.pycache_prefix says
                pyc = f"{src.stem}.{sys.implementation.cache_tag}.pyc"
                cached = src.parent / "__pycache__" / pyc
                target = dst.parent / "__pycache__" / pyc
                if cached.is_file() and not target.exists():
                    target.parent.mkdir(exist_ok=True)
                    os.symlink(cached, target)
    return where / "bin" / "python"


def view_env(view: Path, packages: tuple[str, ...], domain: int) -> dict:
    """The environment `source install/<pkg>/share/<pkg>/local_setup.bash` of only
    these workspace packages gives (colcon's symlink install: build/<pkg> holds the
    metadata and the link to the sources), on the view as the ROS prefix."""
    prefixes = [INSTALL / p for p in packages]
    pyver = f"python{sys.version_info[0]}.{sys.version_info[1]}"
    pythonpath = [str(d) for p in packages
                  for d in (INSTALL.parent / "build" / p, INSTALL / p / "lib" / pyver / "site-packages")
                  if p != "sea_msgs" or "install" in d.parts]
    return {
        "PATH": f"{view / 'bin'}:/usr/bin:/bin", "HOME": os.environ.get("HOME", "/root"),
        "AMENT_PREFIX_PATH": ":".join(map(str, [*prefixes, view])),
        "LD_LIBRARY_PATH": ":".join(map(str, [INSTALL / "sea_msgs" / "lib", view / "lib"])),
        "PYTHONPATH": ":".join(pythonpath), "PYTHONNOUSERSITE": "1",
        "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp", "ROS_DOMAIN_ID": str(domain),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "SEA_CONFIG_DIR": str(ROOT / "config"),
    }


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    robot_keys = run_keys("sea_msgs") + run_keys("sea_control")
    robot = {d for k in robot_keys for d in distributions_for(k)} | set(HOST_BASE)
    sim = robot | {d for k in run_keys("sea_sim") for d in distributions_for(k)}
    base = tmp_path_factory.mktemp("fresh")
    return {"robot": make_view(base / "robot", closure(sorted(robot))),
            "sim": make_view(base / "sim", closure(sorted(sim)))}


def test_the_views_hold_only_what_was_declared(views):
    """The check has teeth: a package nobody declares is absent from the fresh venvs."""
    for name, python in views.items():
        probe = subprocess.run([str(python), "-c", "import importlib.util as u; print("
                                "[m for m in ('pytest', 'hypothesis', 'importlinter') "
                                "if u.find_spec(m)])"], capture_output=True, text=True,
                               env={"PATH": "/usr/bin:/bin", "PYTHONNOUSERSITE": "1"})
        assert probe.returncode == 0, probe.stderr
        assert probe.stdout.strip() == "[]", f"{name}: test tools leaked in: {probe.stdout}"


def test_the_robot_install_runs_the_controller_and_scores_a_run(views, recording, new_domain_id,
                                                                tmp_path):
    env = view_env(views["robot"].parent.parent, ("sea_msgs", "sea_control"), new_domain_id())
    python = str(views["robot"])
    no_sim = subprocess.run([python, "-c", "import sea_sim"], capture_output=True, text=True,
                            env=env, cwd=tmp_path)  # not the repository: its sea_sim/ folder
    assert no_sim.returncode != 0, "the robot view must not see the simulator"
    node = subprocess.Popen(
        [python, "-c", "import sys; from sea_control.nodes.controller_node import main; "
         "sys.exit(main())", "--ros-args", "--params-file", str(ROOT / "config" / "sea.yaml"),
         "-p", "mode:=mpc_dob"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True, cwd=tmp_path)
    try:
        first = node.stdout.readline()  # its start-up INFO line, or the error that ends it
        time.sleep(1.0)
        alive = node.poll() is None
    finally:
        os.killpg(node.pid, signal.SIGINT)
        rest = node.communicate(timeout=30)[0]
    assert alive and "[INFO]" in first, first + rest
    assert "Traceback" not in rest, rest
    # score a recording made by the simulator's install (the robot has no plant)
    score = subprocess.run([python, "-m", "sea_control.recording.score", str(recording)],
                           env=env, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert score.returncode == 0, score.stderr[-2000:]
    assert "rms" in score.stdout.lower(), score.stdout


@pytest.fixture(scope="module")
def recording(views, tmp_path_factory, new_domain_id) -> Path:
    """A short lockstep run of the node graph from the simulator's install, recorded."""
    python, domain = str(views["sim"]), new_domain_id()
    env = view_env(views["sim"].parent.parent, ("sea_msgs", "sea_control", "sea_sim"), domain)
    out = tmp_path_factory.mktemp("recorded") / "run.mcap"
    # 0.3 s (300 periods): what is checked is that the view's graph starts, runs in
    # lockstep to its end and writes a recording the robot's view can score; none of
    # that depends on how long the run is (each further second is ~3 s of wall time)
    run = subprocess.run([python, "-m", "sea_sim.sim.bringup", "--scenario", "1", "--mode", "mpc_dob",
                          "--clock", "lockstep", "--duration", "0.3", "--record", str(out),
                          "--domain-id", str(domain)],
                         env=env, capture_output=True, text=True, timeout=240, cwd=out.parent)
    assert run.returncode == 0, (run.stdout[-1500:], run.stderr[-3000:])
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    assert summary["ok"], summary
    return out


def test_the_simulator_install_runs_the_graph_in_lockstep(recording):
    assert recording.exists()
