"""The packages' dependencies point one way: sea_msgs <- sea_control <- sea_sim.

A robot installs sea_msgs and sea_control only: nothing in sea_control may import
sea_sim. The contract is the repository's .importlinter, checked with
import-linter (every import counts, function-local ones too), and, for what a
static check cannot see (importlib, ``python -m``), by importing every
sea_control module with sea_sim made unimportable.
"""
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / ".importlinter"


def lint(root: Path) -> subprocess.CompletedProcess:
    """import-linter on the packages under ``root`` (root/sea_control/sea_control, ...)
    with the repository's contracts."""
    pytest.importorskip("importlinter")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(root / "sea_control"), str(root / "sea_sim"), env.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, "-c", "from importlinter.cli import lint_imports_command as c; c()",
         "--no-cache", "--no-logo", str(CONFIG)],
        cwd=root, env=env, capture_output=True, text=True, timeout=120)


def test_sea_control_does_not_import_sea_sim():
    proc = lint(ROOT)
    report = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"import contract broken:\n{report}"
    assert "0 broken" in report, report


def test_the_contract_catches_a_function_local_import(tmp_path):
    """The check can fail: a copy of the packages with one hidden edge breaks it."""
    for pkg in ("sea_control", "sea_sim"):
        shutil.copytree(ROOT / pkg / pkg, tmp_path / pkg / pkg,
                        ignore=shutil.ignore_patterns("__pycache__"))
    planted = tmp_path / "sea_control" / "sea_control" / "scoring.py"
    planted.write_text(planted.read_text() + textwrap.dedent("""

        def _planted():
            from sea_sim.sim.plant import SeaPlant  # the edge the contract forbids
            return SeaPlant
        """))
    proc = lint(tmp_path)
    report = proc.stdout + proc.stderr
    assert proc.returncode == 1, report
    assert "sea_control.scoring -> sea_sim.sim.plant" in report, report
    assert "BROKEN" in report, report


_IMPORT_ALL = textwrap.dedent("""
    import importlib, importlib.abc, pkgutil, sys

    class NoSim(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "sea_sim" or name.startswith("sea_sim."):
                raise ModuleNotFoundError(f"robot install: no {name}", name=name)
            return None

    sys.meta_path.insert(0, NoSim())
    import sea_control
    failed = []
    for info in pkgutil.walk_packages(sea_control.__path__, "sea_control."):
        try:
            importlib.import_module(info.name)
        except Exception as err:
            failed.append(f"{info.name}: {err!r}")
    print("\\n".join(failed))
    sys.exit(1 if failed else 0)
""")


def test_every_sea_control_module_imports_without_sea_sim():
    if not os.environ.get("SEA_ENV"):
        pytest.skip("ROS env not sourced (use scripts/run.sh or make test)")
    proc = subprocess.run([sys.executable, "-c", _IMPORT_ALL], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, f"needs sea_sim:\n{proc.stdout}{proc.stderr[-3000:]}"


def test_test_modules_have_unique_names_across_the_test_folders():
    """`make test` collects the packages' test/ and tests/ in one pytest run
    (rootdir-relative imports, no __init__.py): two test files with one name clash
    ("import file mismatch"). colcon test, one package at a time, would not show it."""
    seen: dict[str, str] = {}
    clashes = []
    for folder in ("sea_control/test", "sea_sim/test", "tests"):
        for path in sorted((ROOT / folder).glob("*.py")):
            if path.name == "conftest.py":
                continue
            if path.stem in seen:
                clashes.append(f"{folder}/{path.name} and {seen[path.stem]}")
            seen[path.stem] = f"{folder}/{path.name}"
    assert not clashes, "rename one of each: " + "; ".join(clashes)
