"""The fault list, as data: what each fault does to the graph (``action`` on
``target``), how its run is scored (``kind``), which diagnostics levels are right,
and on which graph it runs (``paths``: the simulated plant node, the CAN driver
with the simulated module). docs/safety.md has the same table in prose.
"""
from __future__ import annotations

from dataclasses import dataclass

from sea_control.safety import Level
from sea_control.topics import STATE

__all__ = ["Fault", "FAULTS", "MODES", "PATHS", "KINDS", "ACTIONS", "STALL_S", "INJECT_RATE_HZ",
           "INJECT_S", "DISK_ROOM_BYTES", "RESET_AFTER_S", "CLOCK_STEP_S",
           "DEFLECTION_OFFSET_NM", "SIGNALLED", "signalled_nodes", "faults_on", "default_faults"]

MODES = ("mpc_dob", "ff_pid_dob")
PATHS = ("plant", "can")   # the plant node; the CAN driver node + the simulated module
KINDS = ("track", "zero", "stall", "restart", "bringup", "bounded", "zero_then_track",
         "latched")
ACTIONS = ("kill", "stall", "restart", "second_controller", "second_plant", "nan",
           "set_params", "contention", "signal", "disk_full", "bus_off", "adapter_loss",
           "stall_during_restart", "clock_jump", "sensor_fault")
STALL_S = 1.0              # a stall lasts this long
INJECT_RATE_HZ = 50.0      # NaN injections per second, for INJECT_S
INJECT_S = 1.0
# disk_full: the room left on the recorder's "disk" past its file's size at the
# injection [bytes]: one block, what a full file system often still has in the
# file's last one. The next chunk does not fit; the file's ending may.
DISK_ROOM_BYTES = 4096
# can_bus_off, can_adapter_loss: the bench resets the driver's latched fault this long
# after the bus is back (the latch must hold the torque at zero meanwhile) [s]
RESET_AFTER_S = 1.0
CLOCK_STEP_S = 10.0        # clock_jump: CLOCK_REALTIME forward by this, back by it STALL_S later
# sensor_fault (deflection_offset): the plant's deflection sensor reads this much spring
# torque [N m] too much from the injection on; above both of the deflection check's
# tolerances (safety.deflection_*_tolerance_nm), inside the envelope
DEFLECTION_OFFSET_NM = 5.0

WARN, ERROR = Level.WARN, Level.ERROR
PLANT, BOTH, CAN = frozenset({"plant"}), frozenset(PATHS), frozenset({"can"})


@dataclass(frozen=True)
class Fault:
    """One fault.

    kind: track (tracking must hold), zero (torque must go to zero and stay),
    stall (zero while stalled, tracking again after), restart (the new run must
    track; followers within scoring.RECOVERY_BOUND_S), bringup (bring-up stops
    cleanly), bounded (force within the envelope), zero_then_track (zero torque from
    the injection, held up to the resume, the bench's reset of a latched fault or a
    new controller's first command; tracking from the resume + scoring.SETTLE_S),
    latched (zero torque latched within scoring's bound of the first wrong state, to
    the end, the true spring inside the envelope). ``levels``: accepted levels of
    a status within scoring.DIAG_WINDOW_S; empty: no level required, but no ERROR
    allowed unless ``error_ok``; None: the level the run's timing deserves.
    ``level_from``: the node whose status must show the level (empty: any stack node);
    ``level_says``: words one of which its message must hold (empty: any message), so
    that a level the run had for another cause (timing lost) does not stand for it.
    ``timing_held``: from the injection on, the run's timing must not deserve ERROR
    (scoring.worst_on_time_share: no 1 s window of the plant's on-time commands below
    ``safety.min_fresh_share``, cpu_contention's rule for ERROR).
    ``whole_process``: the target is signalled in the process the layout runs it in
    (the robot layout: its group, all of it), not split out of it; where that process
    holds other nodes of the stack, ``levels`` is not required (nothing lives on to
    report) and no ERROR may follow.
    ``parts``: a fault made of others at once; each part's level rule (``levels``,
    ``level_from``, ``level_says``) must hold as well. ``opt_in``: not in the default
    fault list, run only when named (it acts on the host beyond the run's processes).

    action on target: kill / stall / restart a node (``target``: its name);
    second_controller (a second controller node appears); second_plant (a second
    plant node appears, with its own run id, on ``state``); nan (NaN messages on
    ``target``: reference or state); set_params (extreme parameters on the
    controller); contention (busy processes for the whole run); signal (``target``:
    SIGINT or SIGTERM to bringup); disk_full (``target``'s files may grow no more
    than DISK_ROOM_BYTES past the recording's size: RLIMIT_FSIZE set on its process,
    the kernel then refuses the write, EFBIG, as a full disk does with ENOSPC);
    bus_off (SIGUSR1 to the simulated module: its bus-off, an error frame, silence,
    "restarted"); adapter_loss (an unreachable route for the run's own udp_multicast
    group for STALL_S: every send of the driver raises, as an unplugged adapter's);
    stall_during_restart (SIGKILL the controller, a new one starts, prewarmed, and
    ``target`` is stopped for STALL_S meanwhile); clock_jump (CLOCK_REALTIME stepped
    forward by CLOCK_STEP_S, back STALL_S later: chaos.clock_step);
    sensor_fault (the plant node's sensor-fault parameter ``target`` set at run time:
    its deflection sensor wrong, its encoders true).
    """
    name: str
    kind: str
    levels: frozenset | None
    why: str
    action: str
    target: str = ""
    error_ok: bool = False
    recorder: bool = False  # the graph has a recorder node
    extra_s: float = 0.0    # the run is this much longer (the fault needs time to start)
    level_from: str = ""
    level_says: tuple = ()
    timing_held: bool = False
    paths: frozenset = PLANT
    whole_process: bool = False
    parts: tuple = ()
    opt_in: bool = False

    def __post_init__(self):
        if self.kind not in KINDS or self.action not in ACTIONS or not self.paths <= set(PATHS) \
                or not set(self.parts) <= set(_PART_NAMES):
            raise ValueError(f"fault {self.name}: kind {self.kind!r}, action {self.action!r}, "
                             f"paths {sorted(self.paths)}")


# the faults a combined one may name as its parts
_PART_NAMES = ("controller_kill", "dob_stall_1s")

FAULTS = {f.name: f for f in [
    Fault("controller_kill", "zero", frozenset({ERROR}),
          "SIGKILL the controller: the plant's (driver's) watchdog applies zero torque (ERROR)",
          "kill", "controller", paths=BOTH),
    Fault("controller_stall_1s", "stall", frozenset({ERROR}),
          "SIGSTOP the controller for 1 s: zero torque while stalled (ERROR), tracking after",
          "stall", "controller", paths=BOTH),
    Fault("dob_kill", "track", frozenset({WARN}),
          "SIGKILL the DOB: the controller's standby observer stands in (WARN)",
          "kill", "dob", paths=BOTH),
    Fault("dob_stall_1s", "track", frozenset({WARN}),
          "SIGSTOP the DOB for 1 s: the standby observer while stale (WARN), DOB restarts after",
          "stall", "dob", paths=BOTH),
    Fault("reference_kill", "zero", frozenset({WARN, ERROR}),
          "SIGKILL the reference: no goal, the controller commands zero torque; WARN "
          "(the controller handles it) or ERROR (the actuator cannot do its task)",
          "kill", "reference"),
    Fault("plant_restart", "restart", frozenset({WARN, ERROR}),
          "SIGKILL the plant, start a new one (new run_id): controller and DOB follow it "
          "once they have discovered it (within 1 s); the lost state is reported (WARN or ERROR)",
          "restart", "plant"),
    Fault("driver_restart", "restart", frozenset({WARN, ERROR}),
          "SIGKILL the process that runs the CAN driver and start it again (new run_id; the "
          "module keeps its state): in the robot layout that process is the group, driver, "
          "reference, DOB and controller, as a robot's crash takes them all; its new run "
          "arms and tracks, and no ERROR after (nothing of the stack lives on to report the "
          "loss). In separate processes the driver alone: controller and DOB follow it "
          "once they have discovered it (within 1 s), the lost state reported (WARN or "
          "ERROR)", "restart", "can_driver", paths=CAN, whole_process=True),
    Fault("duplicate_controller", "track", frozenset({ERROR}),
          "a second controller (-r __node:=controller2): the plant keeps following the "
          "one it armed with, whose states name it, and the second stands by (no law "
          "run, no command); a second controller is an intrusion on who drives the "
          "motor (ERROR)", "second_controller", extra_s=3.0, paths=BOTH),
    Fault("second_plant", "track", frozenset({ERROR}),
          "a second plant process (-r __node:=second_plant, its own run id) on state: "
          "controller, DOB and reference keep following the plant they follow (timing "
          "and force as the baseline's), no command answers the second plant's states, "
          "and the controller reports it (ERROR)", "second_plant", extra_s=3.0,
          level_from="/controller", timing_held=True,
          # sole_publisher's and RunEpoch.refused's messages
          level_says=(f"publishers on {STATE}", "states of another run")),
    Fault("nan_reference", "track", frozenset({WARN, ERROR}),
          "NaN references (50 Hz for 1 s, run_id copied): rejected, counted (WARN); the "
          "bench sends them as a second writer of the reference, which the controller "
          "reports as such (ERROR, sole_publisher)", "nan", "reference", paths=BOTH),
    Fault("nan_state", "track", frozenset({WARN, ERROR}),
          "NaN states (50 Hz for 1 s, next seq, run_id copied): rejected, counted (WARN); "
          "the bench sends them as a second writer of state, which the followers report "
          "as such (ERROR, sole_publisher)", "nan", "state", paths=BOTH),
    Fault("bringup_sigint", "bringup", frozenset(),
          "SIGINT to bringup: every node stops, none left", "signal", "SIGINT"),
    Fault("bringup_sigterm", "bringup", frozenset(),
          "SIGTERM to bringup: every node stops, none left", "signal", "SIGTERM"),
    Fault("recorder_kill", "track", frozenset(),
          "SIGKILL the recorder: control unaffected (no level required, no ERROR)",
          "kill", "recorder", recorder=True),
    Fault("recorder_disk_full", "track", frozenset(),
          "the recorder's disk full (RLIMIT_FSIZE on its process, 4 kB of room left): "
          "control unaffected (no level required, no ERROR); the recorder logs the write "
          "error, finishes its file and exits 3, the file readable",
          "disk_full", "recorder", recorder=True),
    Fault("param_extremes", "bounded", frozenset(),
          "in-range extreme gains/weights via SetParameters on /controller: the controller "
          "survives, |spring torque| within the envelope (any level)", "set_params",
          "controller", error_ok=True),
    Fault("deflection_offset", "latched", frozenset({ERROR}),
          "the plant's deflection sensor reads 5 N m of spring torque too much (a "
          "plausible but wrong state; deflection_fault_offset_rad set at run time): the "
          "guard finds it against the motor and link encoders and latches zero torque "
          "within its window (ERROR from the plant naming it); every state recorded",
          "sensor_fault", "deflection_fault_offset_rad", recorder=True, level_from="/plant",
          level_says=("deflection sensor inconsistent",)),
    Fault("cpu_contention", "track", None,
          "two busy processes for the whole run: tracking holds; the level the timing "
          "deserves (ERROR below min_fresh_share, WARN above degraded_late_share)",
          "contention"),
    # -- the CAN bus lost, two faults at once, the system clock stepped ---------------
    Fault("can_bus_off", "zero_then_track", frozenset({ERROR}),
          "the bus goes bus-off (the simulated module's: an error frame, 0.1 s of silence, "
          "restarted): the driver latches zero torque (ERROR, 'bus-off') and holds it once "
          "the bus is back, until the bench's ~/reset_fault 1 s later; tracking after",
          "bus_off", "can_module", extra_s=2.0, level_from="/can_driver",
          level_says=("bus-off",), paths=CAN),
    Fault("can_adapter_loss", "zero_then_track", frozenset({ERROR}),
          "the driver's adapter lost for 1 s (the run's udp_multicast group unreachable: "
          "every send raises CanOperationError): no crash, no traceback; zero torque "
          "latched (ERROR, 'bus down') and held once the adapter is back, until the "
          "bench's ~/reset_fault 1 s later; tracking after", "adapter_loss", "can_driver",
          extra_s=2.5, level_from="/can_driver", level_says=("bus down",), paths=CAN),
    Fault("dob_stall_during_controller_restart", "zero", frozenset(),
          "SIGKILL the controller and start a new one (prewarmed) while the DOB is stopped "
          "for 1 s: the watchdog's zero torque, held to the end: the new controller does "
          "not take over the dead one's run (its states name the armed controller: it "
          "stands by, ERROR, until a new run is armed), no command of it reaches the "
          "plant; each part's level (ERROR: controller_kill, WARN: dob_stall_1s)",
          "stall_during_restart", "dob", error_ok=True, extra_s=3.0,
          parts=("controller_kill", "dob_stall_1s")),
    Fault("clock_jump", "track", frozenset(),
          "the system clock (CLOCK_REALTIME) stepped +10 s, back 1 s later: tracking as "
          "the baseline, no ERROR (nothing decides on the system time); opt-in: it moves "
          "the host's clock under every process on it, not only the run's",
          "clock_jump", paths=BOTH, opt_in=True),
]}


def default_faults() -> list[str]:
    """The faults a bench run without ``--faults`` runs: all but the opt-in ones."""
    return [n for n, f in FAULTS.items() if not f.opt_in]


def faults_on(path: str, names=None) -> list[Fault]:
    """The faults of ``names`` (default: all, in FAULTS' order) that run on ``path``."""
    chosen = FAULTS if names is None else {n: FAULTS[n] for n in names}
    return [f for f in chosen.values() if path in f.paths]


# the fault actions that signal their target's process: a grouped target is split out
SIGNALLED = ("kill", "stall", "restart")


def signalled_nodes(fault) -> frozenset:
    """The nodes whose processes ``fault`` signals (kills, stops, restarts): its
    target for a SIGNALLED action, and each part's for a fault made of others
    (``dob_stall_during_controller_restart``: the DOB and the controller); none for
    a ``whole_process`` fault, which signals its target where it runs."""
    if fault is None or fault.whole_process:
        return frozenset()
    own = {fault.target} if fault.action in SIGNALLED or fault.parts else set()
    for part in fault.parts:
        own |= signalled_nodes(FAULTS[part])
    return frozenset(own)

