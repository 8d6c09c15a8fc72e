"""Every command the README and docs/ show works as pasted (with the documented
`scripts/run.sh` prefix, from the repository root).

What "works" means per kind, so the whole check stays a few tens of seconds:
- `make TARGET`: the Makefile has the target (`make -n`, nothing is run);
- `scripts/run.sh python -m MODULE ARGS`: the module exists and is a command line
  that knows every option the docs give it (`ARGS --help` exits 0 and the help
  names each `--option`); a choice the docs pass (`--clock realtime`) is checked
  by argparse itself before `--help` is reached;
- `scripts/run.sh ros2 run PKG TOOL ARGS` of a command-line tool (sysid...): as a
  module, through `--help`;
- `scripts/run.sh python examples/X.py ARGS`: the file exists and
  tests/test_examples.py runs it;
- `scripts/run.sh ros2 run PKG NODE --ros-args ...`: the installed executable starts
  with those parameters, says so (an INFO line) and is still running two seconds
  later (a refused parameter exits 2 at once), then stops cleanly on SIGINT.
Placeholders the docs use (`DIR`, `<mode>`, `{a,b}`, a user's `mine.yaml`) are
filled in below; each one must still occur in the docs.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# The executables that are long-running processes (nodes, the simulated CAN module);
# every other `ros2 run` target is a command-line tool.
RUNNING_EXECUTABLES = {"controller", "dob", "can_driver", "reference", "recorder", "plant",
                       "can_module"}
NODE_START_LIMIT_S = 60.0  # generous: a loaded 2-core host takes ~10 s to import rclpy + numpy
NODE_ALIVE_S = 2.0

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)


def documented_commands() -> list[tuple[str, str]]:
    """(page, command) for each command line in a fenced block or an inline span."""
    found = []
    for page in PAGES:
        text = page.read_text()
        for block in re.findall(r"```[a-z]*\n(.*?)```", text, re.S):
            for line in block.replace("\\\n", " ").splitlines():
                line = line.split(" #")[0].strip()
                if line.startswith(("scripts/run.sh ", "make ")):
                    found.append((page.name, " ".join(line.split())))
        prose = re.sub(r"```.*?```", "", text, flags=re.S)
        for span in re.findall(r"`([^`]+)`", prose):
            span = " ".join(span.split())
            if span.startswith(("scripts/run.sh ", "make ")) and "CMD" not in span \
                    and "..." not in span:
                found.append((page.name, span))
    return found


def fill_placeholders(command: str, tmp: Path) -> list[str]:
    """The concrete commands a documented one stands for."""
    mine = tmp / "mine.yaml"
    mine.write_text("/**:\n  ros__parameters:\n    ff_pid:\n      kp: 3.0\n")
    command = (command.replace("DIR/", f"{tmp}/").replace(" DIR", f" {tmp}")
               .replace("<mode>", "mpc_dob").replace("mine.yaml", str(mine))
               .replace("results/", f"{tmp}/results/"))
    braces = re.search(r"\{([^}]+)\}", command)
    if braces:
        return [command[:braces.start()] + alt + command[braces.end():]
                for alt in braces.group(1).split(",")]
    return [command]


PLACEHOLDERS = ("DIR", "<mode>", "{sweep,frequency,tuning}", "mine.yaml")


def test_the_placeholders_filled_in_are_still_used():
    text = "\n".join(c for _page, c in documented_commands())
    for placeholder in PLACEHOLDERS:
        assert placeholder in text, f"{placeholder!r} is no longer in the docs: drop it here"


def check_make(command: list[str]) -> str | None:
    run = subprocess.run(["make", "-n", *command[1:]], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    return None if run.returncode == 0 else f"make -n: {run.stderr.strip()[-300:]}"


# One interpreter runs every `python -m MODULE ARGS --help` (the imports are shared,
# so the check costs seconds, not a start-up per command).
HELP_RUNNER = """
import contextlib, io, json, runpy, sys
out = []
for argv in json.loads(sys.argv[1]):
    sys.argv = [argv[0], *argv[1:], "--help"]
    text, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(text), contextlib.redirect_stderr(err):
        try:
            runpy.run_module(argv[0], run_name="__main__", alter_sys=True)
        except SystemExit as stop:
            code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
        except BaseException as exc:
            code, err = -1, io.StringIO(f"{type(exc).__name__}: {exc}")
    out.append([code, text.getvalue(), err.getvalue()])
print(json.dumps(out))
"""


def check_python_modules(commands: list[list[str]], env: dict) -> list[str | None]:
    module_argv = [c[c.index("-m") + 1:] for c in commands]
    run = subprocess.run([*commands[0][:2], "-c", HELP_RUNNER, json.dumps(module_argv)],
                         cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr[-2000:]
    verdicts = []
    for argv, (code, text, err) in zip(module_argv, json.loads(run.stdout.splitlines()[-1])):
        if code != 0:
            verdicts.append(f"--help exited {code}: {(err or text).strip()[-300:]}")
            continue
        unknown = sorted({a.split("=")[0] for a in argv if a.startswith("--")} - set(
            re.findall(r"--[a-z][a-z0-9-]*", text)))
        verdicts.append(f"options not in its --help: {unknown}" if unknown else None)
    return verdicts


def check_tool(command: list[str], env: dict) -> str | None:
    run = subprocess.run([*command, "--help"], cwd=ROOT, capture_output=True, text=True,
                         timeout=120, env=env)
    if run.returncode != 0:
        return f"--help exited {run.returncode}: {(run.stderr or run.stdout).strip()[-300:]}"
    unknown = sorted({a.split("=")[0] for a in command if a.startswith("--")} - set(
        re.findall(r"--[a-z][a-z0-9-]*", run.stdout)))
    return f"options not in its --help: {unknown}" if unknown else None


def check_node(command: list[str], env: dict) -> str | None:
    """Started, still running once it has said what it does (its first line: a
    node's INFO line, can_module's banner), then stopped by SIGINT without a traceback."""
    proc = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=env, start_new_session=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    deadline = time.monotonic() + NODE_START_LIMIT_S
    while time.monotonic() < deadline and proc.poll() is None \
            and not lines:
        time.sleep(0.1)
    if proc.poll() is not None:
        reader.join(5)
        proc.stdout.close()
        return f"exited {proc.returncode}: {''.join(lines).strip()[-300:]}"
    started = bool(lines)
    time.sleep(NODE_ALIVE_S)
    if proc.poll() is not None:
        reader.join(5)
        proc.stdout.close()
        return f"exited {proc.returncode} after starting: {''.join(lines).strip()[-300:]}"
    os.killpg(proc.pid, signal.SIGINT)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        return "did not stop within 30 s of SIGINT"
    reader.join(5)
    proc.stdout.close()
    text = "".join(lines)
    if not started:
        return f"no output within {NODE_START_LIMIT_S} s: {text.strip()[-300:]}"
    if "Traceback" in text:
        return f"traceback on SIGINT: {text.strip()[-300:]}"
    return None if proc.returncode in (0, 130, -signal.SIGINT) else \
        f"exit {proc.returncode} on SIGINT: {text.strip()[-300:]}"


def check_example(argv) -> str | None:
    """`scripts/run.sh python examples/X.py ARGS`: the file exists and
    tests/test_examples.py runs it (a whole run there, not a --help here)."""
    path = ROOT / argv[2]
    if not path.is_file():
        return f"no such file {argv[2]}"
    if path.name not in (ROOT / "tests" / "test_examples.py").read_text():
        return f"{argv[2]} is not run by tests/test_examples.py"
    return None


def test_every_documented_command_works_as_pasted(tmp_path, new_domain_id):
    commands = sorted({(page, concrete) for page, doc_cmd in documented_commands()
                       for concrete in fill_placeholders(doc_cmd, tmp_path)})
    assert len(commands) >= 20, commands  # the extraction still finds the docs' commands
    env = dict(os.environ)
    verdicts: dict[tuple[str, str], str | None] = {}
    modules = [c for c in commands if c[1].split()[1:3] == ["python", "-m"]]
    ros2_run = [c for c in commands if c[1].split()[1:3] == ["ros2", "run"]]
    nodes = [c for c in ros2_run if c[1].split()[4] in RUNNING_EXECUTABLES]
    tools = [c for c in ros2_run if c not in nodes]
    for c in commands:
        if c[1].startswith("make "):
            verdicts[c] = check_make(c[1].split())
        elif c in tools:
            pass  # in the pool below, beside the nodes (each is a process start-up)
        elif c[1].split()[1:3] == ["python", c[1].split()[2]] and \
                c[1].split()[2].startswith("examples/"):
            verdicts[c] = check_example(c[1].split())
        elif c not in modules and c not in nodes:
            verdicts[c] = "not a kind of command this test knows: add it here"
    with ThreadPoolExecutor(max_workers=len(nodes) + len(tools) + 1) as pool:
        node_runs = {c: pool.submit(check_node, c[1].split(),
                                    dict(env, ROS_DOMAIN_ID=str(new_domain_id())))
                     for c in nodes}
        tool_runs = {c: pool.submit(check_tool, c[1].split(), env) for c in tools}
        verdicts.update(zip(modules, check_python_modules([c[1].split() for c in modules], env)))
        verdicts.update({c: run.result() for c, run in {**node_runs, **tool_runs}.items()})
    failures = [f"{page}: `{cmd}`: {why}" for (page, cmd), why in sorted(verdicts.items()) if why]
    assert not failures, "\n".join(failures)
