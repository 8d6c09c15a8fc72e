"""Two faults at once, ``dob_stall_during_controller_restart``: the controller killed
and a new one started while the DOB is stopped for STALL_S.

The new controller is the ``controller`` node again (a restart, not a second
controller: same node name, its own ``controller_id``), started with the graph and
prewarmed (``prewarmed``: its imports take seconds on a loaded machine) so that it
comes up inside the DOB's stall; it creates its node when the bench creates its go
file. The plant follows the controller that armed the run for the whole run, so the
new one must stand by (docs/safety.md, "Who may drive the motor"): a command of its
on the bench's command tap within WATCH_S of the stall's end is a reason to fail
(``res.notes``).
"""
from __future__ import annotations

import signal
import sys
import time

from sea_sim.bench.chaos import processes
from sea_sim.bench.chaos.faults import STALL_S

__all__ = ["start_standby", "inject", "followed", "WATCH_S", "STANDBY"]

STANDBY = "controller2"          # case.procs' key of the new controller
WATCH_S = 2.0   # after the stall, how long no command of the new controller may come


def start_standby(case) -> None:
    """The new controller's process, waiting for its go file (with the graph's start)."""
    from sea_sim.bench.chaos.graph import node_parameters_of
    from sea_sim.sim.bringup import NODES, ros_args
    case.args.go_file = case.tmp / "go_controller"
    cmd = [sys.executable, "-m",
           "sea_sim.bench.chaos.prewarmed", str(case.args.go_file), NODES["controller"][2]] \
        + ros_args(node_parameters_of("controller", case.args), case.args.params_file)
    case.procs[STANDBY] = processes.popen(cmd, case.env, case.logs / f"{STANDBY}.log",
                                           role="controller")


def inject(case, end_wait: float) -> float:
    res, monitor = case.res, case.monitor
    old = {c[3] for c in monitor.commands}
    case.signal("controller", signal.SIGKILL)
    case.signal(case.fault.target, signal.SIGSTOP)
    try:
        case.args.go_file.touch()
        time.sleep(STALL_S)
    finally:
        case.signal(case.fault.target, signal.SIGCONT)
    time.sleep(WATCH_S)
    new = [c[0] for c in monitor.commands if c[0] > res.t_fault and c[3] not in old]
    if new:
        res.notes.append(f"the restarted controller drove the dead one's run: its first "
                         f"command {new[0] - res.t_fault:.2f} s after the kill")
    else:
        res.info.append(f"the restarted controller sent no command for {STALL_S + WATCH_S:g} s "
                        "after the kill (it stands by)")
    return end_wait


def followed(diag_values: dict) -> str:
    """Whom the plant followed at the end and whom it ignored (its last status'
    values), for the run's detail: a new controller's commands refused as another
    writer's show here."""
    values = diag_values.get("/plant") or {}
    out = f"plant following {values.get('following') or values.get('owner') or '?'}"
    if values.get("other_writers"):
        out += f", ignoring {values['other_writers']}"
    return out
