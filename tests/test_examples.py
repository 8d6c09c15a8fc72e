"""examples/: the application runs against the simulator with its documented command
and does what it says (the setpoint interface, end to end through the nodes)."""
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "wall_and_sine.py"


def test_the_wall_and_sine_example_tracks_the_sine_and_renders_the_wall(domain):
    amplitude_nm, stiffness, wall_rad = 2.0, 200.0, 0.08
    cmd = [sys.executable, str(EXAMPLE), "--simulate", "--ros-args",
           "-p", "phase_s:=2.0", "-p", "frequency_hz:=0.5", "-p", f"wall_rad:={wall_rad}",
           "-p", f"amplitude_nm:={amplitude_nm}", "-p", f"wall_stiffness:={stiffness}"]
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=90)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)   # the example and the bring-up it started
        out, err = proc.communicate(timeout=30)
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert lines, err[-2000:]
    report = json.loads(lines[-1])
    assert proc.returncode == 0 and report["completed"], (report, err[-2000:])
    assert report["simulator"]["ok"] and report["simulator"]["reference_source"] == "setpoint"
    peak = report["max_link_angle_rad"]
    # the free sine takes the link past the wall; against it the link stops within
    # the static penetration of the whole push, amplitude / stiffness, twice over
    assert peak["sine"] > wall_rad + 2 * amplitude_nm / stiffness, report
    assert peak["wall"] < wall_rad + 2 * amplitude_nm / stiffness, report
    # the force loop tracks the setpoint stream: far inside the signal's size
    assert report["sine_rms_force_error_nm"] < 0.1 * amplitude_nm, report
