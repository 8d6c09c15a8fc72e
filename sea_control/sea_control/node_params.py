"""Node-local parameters of every node of the stack, in the schema of sea_control.params.

What a node takes beyond ``config/sea.yaml`` (its clock, its scenario, where it
writes) is a field of one frozen dataclass per node, with unit, description,
finite bounds, choices and its default, so the nodes declare them from here
(``sea_control.nodes.ros_params.declare_params``), the start-up check knows every
name a shared params file may carry (``NODE_LOCAL_NAMES``), and the package
READMEs list them (``sea_control.docs``). The simulator's plant node is described
here too: a robot's nodes must accept a shared file that configures it.

No rclpy here, nor anything heavy: every node imports this (through
ros_params), the recorder and the reference node too.
"""
from __future__ import annotations

from dataclasses import dataclass

from sea_control.params import JOINT_STATE_RATE_SPEC, field_specs, spec
from sea_control.processes import MAX_DURATION_S

__all__ = ["CLOCK_MODES", "REFERENCE_SOURCES", "LifecycleParams", "StackFilesParams",
           "ControllerNodeParams", "DobNodeParams",
           "ReferenceNodeParams", "PlantNodeParams", "RecorderNodeParams",
           "CanDriverNodeParams", "JointStateParams", "NODES", "NODE_LOCAL_NAMES"]

# lockstep: each sample waits for its inputs (deterministic, as fast as the host);
# realtime: the newest input is used every period
CLOCK_MODES = ("lockstep", "realtime")
REFERENCE_SOURCES = ("scenario", "setpoint")

_CLOCK_DESCRIPTION = ("lockstep: wait for the inputs of each sample; realtime: use the "
                      "newest")


@dataclass(frozen=True)
class LifecycleParams:
    """Every managed (lifecycle) node: controller, plant, CAN driver."""
    autostart: bool = spec("", "configure and activate on start (false: wait for a "
                               "lifecycle manager, e.g. bringup, to call ~/change_state)",
                           read_only=True, default=True)


@dataclass(frozen=True)
class StackFilesParams:
    """Every node that reads the stack's parameters, and the recorder (which stores
    them): the stack files it starts from."""
    params_files: str = spec(
        "", "stack parameter files layered in order by the stack's loader "
            "(sea_control.params.load_layered: later keys override, every key known, "
            "together complete; an error names the file): a list ([sea.yaml, model.yaml, "
            "site.yaml]) or paths separated by commas; '' = config/sea.yaml. "
            "--params-file and -p override single keys on top", read_only=True, default="")


@dataclass(frozen=True)
class JointStateParams:
    """The sensor_msgs/JointState output of the plant and the CAN driver."""
    joint_state_rate_hz: float = spec(
        JOINT_STATE_RATE_SPEC["unit"], JOINT_STATE_RATE_SPEC["description"],
        ge=JOINT_STATE_RATE_SPEC["ge"], le=JOINT_STATE_RATE_SPEC["le"],
        read_only=JOINT_STATE_RATE_SPEC["read_only"], default=JOINT_STATE_RATE_SPEC["default"])


@dataclass(frozen=True)
class ControllerNodeParams:
    """``controller``: the force control law."""
    # no ``choices``: the node checks it against sea_control.force_controller.MODES (a
    # test keeps this text current), which this light module does not import
    mode: str = spec("", "control law: mpc, mpc_dob, ff_pid_dob, pid, ff_pid, pid_dob "
                         "(changes at run time, bumplessly)", default="mpc_dob")
    clock_mode: str = spec("", "lockstep: wait for reference and estimate of each sample; "
                               "realtime: use the newest", choices=CLOCK_MODES,
                           read_only=True, default="realtime")
    reference_source: str = spec(
        "", "scenario: the reference node's ForceReference on 'reference' (the paper's "
            "scenarios, lockstep); setpoint: an application's setpoints on '~/setpoint' "
            "(sea_msgs/ActuatorSetpoint) or '~/setpoint_torque' (std_msgs/Float64, N m), "
            "real time only (safety.setpoint_*)",
        choices=REFERENCE_SOURCES, read_only=True, default="scenario")


@dataclass(frozen=True)
class DobNodeParams:
    """``dob``: the disturbance observer."""
    clock_mode: str = spec("", _CLOCK_DESCRIPTION, choices=CLOCK_MODES, read_only=True,
                           default="realtime")


@dataclass(frozen=True)
class ReferenceNodeParams:
    """``reference``: the scenario's force reference."""
    scenario: str = spec("", "Table III row or scenario YAML path", read_only=True,
                         default="1")


@dataclass(frozen=True)
class PlantNodeParams:
    """``plant`` (sea_sim): the simulated SEA behind the actuator topics."""
    scenario: str = spec("", "Table III row or scenario YAML path", read_only=True,
                         default="1")
    clock_mode: str = spec("", "lockstep: the next sample after every command; realtime: "
                               "a timer", choices=CLOCK_MODES, read_only=True,
                           default="realtime")
    expected_subscribers: int = spec("", "start once this many nodes subscribe to state",
                                     ge=0, le=100, read_only=True, default=3)
    lockstep_resend_s: float = spec("s", "lockstep: resend a sample not answered within this",
                                    gt=0.0, le=60.0, read_only=True, default=0.5)
    arming_resend_s: float = spec("s", "before the run starts: resend state 0 this often "
                                       "until a valid command answers it", gt=0.0, le=10.0,
                                  read_only=True, default=0.02)
    result_path: str = spec("", "write the trajectory here (.npz) when done; empty: none",
                            default="")
    frame_id: str = spec("", "frame_id of the state header", default="sea")
    publish_reference: bool = spec("", "also publish the scenario's force reference, one "
                                       "sample ahead (no reference node needed)",
                                   read_only=True, default=False)
    duration_s: float = spec("s", "run length; 0: the scenario's duration", ge=0.0,
                             le=MAX_DURATION_S, default=0.0)
    # a plausible but wrong deflection, injected (the chaos bench's deflection faults);
    # changeable at run time: applied from the next period on
    deflection_fault_offset_rad: float = spec(
        "rad", "fault injection: the simulated deflection sensor reads "
        "deflection_fault_scale theta_d + this (its spring torque K times that); the "
        "motor and link encoders stay true; 0 with scale 1: none", ge=-0.05, le=0.05,
        default=0.0)
    deflection_fault_scale: float = spec(
        "", "fault injection: the deflection sensor's scale (see "
        "deflection_fault_offset_rad); 1: none", ge=0.1, le=10.0, default=1.0)


@dataclass(frozen=True)
class RecorderNodeParams:
    """``recorder``: every topic of a run into one bag folder (MCAP)."""
    output: str = spec("", "bag folder to write (new); a folder ending in / gets one with "
                           "an automatic name; a name ending in .mcap: one MCAP file",
                       read_only=True, default="recordings/")
    scenario: str = spec("", "scenario of the run (metadata)", read_only=True, default="")
    mode: str = spec("", "controller mode of the run (metadata)", read_only=True, default="")
    params_file: str = spec("", "parameter file whose text is stored; default: the "
                                "params_files' merged text, else the --params-file given, "
                                "else config/sea.yaml", read_only=True, default="")
    queue_depth: int = spec("", "reader history per control topic", ge=1, le=1_000_000,
                            read_only=True, default=1000)
    chunk_period_s: float = spec("s", "close a chunk at least this often (bounds a kill's "
                                      "loss)", gt=0.0, le=60.0, read_only=True, default=0.25)
    compression: str = spec("", "chunk compression", choices=("zstd", "lz4", "none"),
                            read_only=True, default="zstd")
    executor: str = spec("", "events (faster) or single (also records publish times)",
                         choices=("events", "single"), read_only=True, default="events")
    wait_for: str = spec("", "control topics (comma-separated: reference, command, "
                             "disturbance_estimate) whose readers must each match a "
                             "publisher before the recorder takes states: a run starts once "
                             "its state readers are there, so their first messages are "
                             "recorded; empty: take states at once", read_only=True,
                         default="")
    wait_for_timeout_s: float = spec("s", "after this long, take states anyway (a WARN "
                                          "names the topics not matched)", gt=0.0,
                                     le=600.0, read_only=True, default=10.0)


@dataclass(frozen=True)
class CanDriverNodeParams:
    """``can_driver``: one SEA module on a CAN bus (its ``can.*`` keys: CanParams)."""
    frame_id: str = spec("", "frame_id of the state header", read_only=True, default="sea")
    expected_subscribers: int = spec(
        "", "arm only once this many nodes subscribe to state (a recorder or a bench tap "
        "that must see the run from its first sample); 0: as soon as a controller answers",
        ge=0, le=100, read_only=True, default=0)


# node -> the dataclasses of its node-local parameters (docs and the start-up check)
NODES = {
    "controller": (ControllerNodeParams, LifecycleParams, StackFilesParams),
    "dob": (DobNodeParams, StackFilesParams),
    "reference": (ReferenceNodeParams, StackFilesParams),
    "can_driver": (CanDriverNodeParams, JointStateParams, LifecycleParams, StackFilesParams),
    "recorder": (RecorderNodeParams, StackFilesParams),
    "plant": (PlantNodeParams, JointStateParams, LifecycleParams, StackFilesParams),
}

# every node-local name: a shared params file (``/**``) may carry any of them
NODE_LOCAL_NAMES = frozenset(name for classes in NODES.values() for cls in classes
                             for name in field_specs(cls))
