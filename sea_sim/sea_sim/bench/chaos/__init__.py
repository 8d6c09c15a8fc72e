"""Fault-injection bench: the node graph in real time, separate processes, with one
fault injected per run, scored against a no-fault baseline of the same bench run.

    make chaos                                                     # every fault but the opt-in ones x both modes
    python -m sea_sim.bench.chaos --faults dob_kill --modes mpc_dob --duration 5
    python -m sea_sim.bench.chaos --markdown                       # table of results/chaos.json

Writes ``results/chaos.json`` (``--out``; its keys: ``report``). docs/safety.md has
the fault table (what each fault is, what it must cause, which level it deserves)
and the numbers of the last full run.

Modules, one job each: ``faults`` (the fault list, as data), ``scoring`` (the pass
rules, pure), ``report`` (tables, Markdown, JSON), ``context`` (the bench's context
object and one run's measurements), ``processes`` (start, stop, orphans, domains),
``graph`` (the processes of a run on each path), ``runner`` (one run, the faults'
actions), ``recording_check`` (recorder_disk_full's rules on the recorder's exit, log
and file), ``monitor`` (the bench's own ROS node), ``prewarmed`` (the second node of
an intrusion fault: a controller, a plant), ``can_faults`` (bus-off and adapter
loss on the CAN path, and the reset after them), ``combined`` (two faults at once:
a DOB stall during a controller restart), ``clock_step`` (clock_jump's step of the
system clock, put back in any case), ``isolated`` (each case in a process of its
own, killed past its limit), ``__main__`` (the command line).

This package imports without ROS: rclpy only where a run starts.
"""
from sea_sim.bench.chaos.context import ChaosRun, Measurements
from sea_sim.bench.chaos.faults import FAULTS, MODES, PATHS, Fault, faults_on
from sea_sim.bench.chaos.report import markdown_table, result_key, split_key, text_table
from sea_sim.bench.chaos.scoring import (Observed, deserved_level, envelope_held,
                                         expected_timing_level, first_level, force_error,
                                         level_before, level_changes, max_abs_error, new_level,
                                         score_case, score_fault, zero_torque_event,
                                         zero_torque_ms)

__all__ = ["ChaosRun", "Measurements", "FAULTS", "MODES", "PATHS", "Fault", "faults_on",
           "markdown_table", "result_key", "split_key", "text_table", "Observed",
           "deserved_level", "envelope_held", "expected_timing_level", "first_level",
           "force_error", "level_before", "level_changes", "max_abs_error", "new_level",
           "score_case", "score_fault", "zero_torque_event", "zero_torque_ms"]
