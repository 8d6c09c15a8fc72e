"""Ctrl-C in a node's first seconds (its imports: rclpy, numpy, scipy, osqp) ends it
quietly with exit status 0, as it does at any later moment: no KeyboardInterrupt
traceback (sea_control.nodes.entry, the console scripts' entry points). A node
module that takes its time to import stands in for the real ones, so the signal
lands inside the import every time."""
import os
import signal
import subprocess
import sys
import time

import pytest

SLOW_NODE = "import time\nREADY.touch()\ntime.sleep(60)\ndef main():\n    return 5\n"


def _as_a_shell_starts_it() -> None:
    """SIGINT at its default and not held in the child, whatever the state of the
    test worker that forks it: once in a full suite the child slept through the
    SIGINT and returned main()'s 5; the cause was not found, and this takes the
    worker's signal state (a held or ignored SIGINT is inherited) out of it."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("interrupt", [True, False])
def test_ctrl_c_during_a_node_import_is_not_a_traceback(tmp_path, interrupt):
    ready = tmp_path / "importing"
    (tmp_path / "slow_node.py").write_text(
        f"import pathlib\nREADY = pathlib.Path({str(ready)!r})\n"
        + (SLOW_NODE if interrupt else SLOW_NODE.replace("time.sleep(60)", "pass")))
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from sea_control.nodes.entry import run_main; "
         "sys.exit(run_main('slow_node'))"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), *sys.path])),
        preexec_fn=_as_a_shell_starts_it)
    deadline = time.monotonic() + 60
    while not ready.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert ready.exists(), proc.communicate(timeout=10)[0]
    if interrupt:
        proc.send_signal(signal.SIGINT)
    out = proc.communicate(timeout=60)[0]
    assert "Traceback" not in out, out
    if interrupt:
        assert proc.returncode == 0 and "stopped (SIGINT) while starting" in out, out
    else:
        assert proc.returncode == 5, out   # main()'s status, when nothing interrupts


def test_the_console_scripts_enter_through_the_quiet_entry_points():
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    for pkg, entry, nodes in (
            ("sea_control", "sea_control.nodes.entry",
             ("controller", "dob", "can_driver", "reference", "recorder")),
            ("sea_sim", "sea_sim.sim.nodes.entry", ("plant",))):
        text = (root / pkg / "setup.py").read_text()
        for node in nodes:
            assert f"'{node} = {entry}:{node}'" in text, f"{pkg}: {node}"
