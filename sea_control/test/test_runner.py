"""The node runner's teardown watchdog: a hang inside C code that holds the GIL
(what rclpy's teardown was seen to do) still ends the process."""
import os
import subprocess
import sys
import time

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

from sea_control.processes import TEARDOWN_HUNG_RETURNCODE  # noqa: E402

HANGING_TEARDOWN = """
import ctypes
from sea_control.nodes import runner

class Node:
    def close(self):
        # libc sleep through PyDLL keeps the GIL, as the hung rclpy calls did
        ctypes.PyDLL(None).sleep(60)

class Executor:
    def shutdown(self):
        pass

runner.TEARDOWN_LIMIT_S = 1
runner._teardown([Node()], Executor())
"""


def test_a_teardown_hung_with_the_gil_held_is_ended_with_its_stacks():
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", HANGING_TEARDOWN], capture_output=True,
                          text=True, timeout=60)
    took = time.monotonic() - t0
    assert proc.returncode == TEARDOWN_HUNG_RETURNCODE, proc.stderr
    assert took < 20  # not the 60 s of the hang
    assert "Timeout" in proc.stderr and "in close" in proc.stderr, proc.stderr


def test_a_clean_teardown_leaves_no_alarm_behind():
    code = """
import time
from sea_control.nodes import runner
import rclpy
rclpy.init()
class Executor:
    def shutdown(self):
        pass
runner.TEARDOWN_LIMIT_S = 1
runner._teardown([], Executor())
time.sleep(3)  # past the limit and the alarm
print("still here")
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "still here" in proc.stdout and "Timeout" not in proc.stderr
