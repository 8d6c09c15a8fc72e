"""The bench's context (``ChaosRun``: the options and what every run shares) and one
run's raw measurements (``Measurements``), as plain dataclasses: no ROS here."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

__all__ = ["LAYOUTS", "ChaosRun", "Measurements"]

# a path's layouts (--plant-layout, --can-layout; graph.node_processes): the robot
# layout's one process, or one per node
LAYOUTS = ("robot", "separate")


@dataclass
class ChaosRun:
    """One invocation of the bench: the CLI's options, the stack's configuration,
    the allocators that keep runs apart, and what the runs before measured.

    ``cfg``: sea_control.params.StackConfig; ``scenario``: the loaded Scenario
    (``scenario_name`` is what the nodes get as their parameter); ``domains``: a
    callable giving a fresh ROS_DOMAIN_ID per run; ``channels``: a callable giving
    a fresh (udp_multicast group, port) per CAN-path run.
    """
    cfg: Any
    scenario: Any
    params_file: Path
    logs: Path
    domains: Callable[[], int]
    channels: Callable[[], tuple[str, int]] | None = None
    can_params_file: Path | None = None
    can_layout: str = "robot"      # one of LAYOUTS (graph.node_processes)
    plant_layout: str = "robot"    # one of LAYOUTS, the plant path's
    scenario_name: str = "3"
    duration: float = 5.0          # run length [s]
    fault_at: float = 2.0          # injection, from the arming [s]
    arm_timeout: float = 30.0
    end_grace: float = 10.0
    machine_p99_s: float = 0.0     # the bare loop's p99 lateness (allowance without publish times)
    baseline_note: str = ""        # the current mode's baseline, for the details
    baseline_worst_share: float | None = None   # its lowest 1 s on-time share (None: unknown)

    @property
    def dt(self) -> float:
        return self.cfg.sample_time_s

    def layout(self, path: str) -> str:
        """The layout of ``path``'s node processes ("plant" or "can")."""
        return self.can_layout if path == "can" else self.plant_layout


@dataclass
class Measurements:
    """What one run (a fault, or the baseline: ``name`` 'baseline') measured.

    Times are monotonic [s]: ``t_arm`` the arming, ``t_fault`` the injection,
    ``t_resume`` the end of a stall (the accepted reset of a latched fault, the new
    controller's first command), ``t_clear`` the moment a fault's cause had gone (the
    bus back), ``t_ref`` the time zero torque is measured from
    (reference_kill), ``tap_shift_s`` how much later than planned the CAN path's
    injection and end came, for the bench's tap to see the run first (``graph.tap_shift``).
    ``traj`` the trajectory (None: none), ``traj_source`` where it
    came from when not the plant's own .npz; ``summary`` the plant's summary (or
    its stand-in on the CAN path); ``notes`` reasons to fail, ``info`` context.
    """
    name: str
    mode: str
    path: str = "plant"
    domain: int = 0
    traj: dict | None = None
    traj_source: str = ""
    summary: dict = field(default_factory=dict)
    t_arm: float | None = None
    t_fault: float | None = None
    t_resume: float | None = None
    t_clear: float | None = None
    t_ref: float | None = None
    tap_shift_s: float = 0.0
    recovered_s: float | None = None
    # a restart's killed process held other nodes of the stack (Fault.whole_process)
    followers_lost: bool = False
    alive: bool = True
    orphans: int = 0
    rejected: int = 0
    diags: list = field(default_factory=list)
    diag_values: dict = field(default_factory=dict)   # node -> its last status' values
    notes: list = field(default_factory=list)
    info: list = field(default_factory=list)
    param_note: str = ""
    cpu_cores: dict = field(default_factory=dict)   # baseline: {process: cores} from its arming
    monitor_states: list = field(default_factory=list)
    monitor_commands: list = field(default_factory=list)
    monitor_estimates: list = field(default_factory=list)
    monitor_own_states: set = field(default_factory=set)   # (run_id, seq) it injected
    intruder: dict | None = None   # second_plant: runner.second_plant_seen
