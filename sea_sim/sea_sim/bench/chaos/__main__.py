"""The fault bench's command line: ``python -m sea_sim.bench.chaos`` (``make chaos``).

For each mode and path (``--path``: plant, can, both): a baseline run, then each
fault's run that applies to the path, scored against it; the results to ``--out``
after every case (an interrupted bench keeps what it had).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

from sea_control.params import config_dir, load_stack_config
from sea_control.scenario import load_scenario_param
from sea_sim.bench.chaos import isolated, processes
from sea_sim.bench.chaos.context import LAYOUTS, ChaosRun
from sea_sim.bench.chaos.faults import (FAULTS, MODES, PATHS, default_faults,
                                        faults_on)
from sea_sim.bench.chaos.report import (bench_error_entry, markdown_table, result_key,
                                        text_table, write_json)
from sea_sim.bench.host import HostSpeed

__all__ = ["main", "parser"]


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m sea_sim.bench.chaos",
        description="Fault-injection bench: the node graph in real time, one fault per run, "
                    "scored against a no-fault baseline.")
    ap.add_argument("--faults", default=",".join(default_faults()),
                    help="comma-separated fault names (default: all but the opt-in ones: "
                         + ", ".join(n for n in FAULTS if n not in default_faults()) + ")")
    ap.add_argument("--modes", default=",".join(MODES), help="comma-separated modes")
    ap.add_argument("--path", choices=("plant", "can", "both"), default="both",
                    help="the graph: the simulated plant node, the CAN driver node with the "
                         "simulated SEA module over udp_multicast, or both (keys "
                         "'<fault>/<mode>' and 'can/<fault>/<mode>')")
    ap.add_argument("--plant-layout", choices=LAYOUTS, default="robot",
                    help="the plant path's processes: robot (plant, reference, DOB and "
                         "controller in one process, as a robot runs its nodes with the "
                         "plant in the driver's place; a node a fault kills, stops or "
                         "restarts in one of its own) or separate (a process per node)")
    ap.add_argument("--can-layout", choices=LAYOUTS, default="robot",
                    help="the CAN path's processes: robot (driver, reference, DOB and "
                         "controller in one process, as a robot runs them; a node a "
                         "fault kills, stops or restarts in one of its own) or separate "
                         "(a process per node)")
    ap.add_argument("--scenario", default="3")
    ap.add_argument("--duration", type=float, default=5.0, help="run length [s]")
    ap.add_argument("--fault-at", type=float, default=2.0, help="injection time [s]")
    ap.add_argument("--arm-timeout", type=float, default=30.0)
    ap.add_argument("--end-grace", type=float, default=10.0)
    ap.add_argument("--machine-s", type=float, default=2.0,
                    help="bare-loop measurement before the faults [s]")
    ap.add_argument("--rt", action="store_true",
                    help="run the graph's processes as bringup --rt does (SCHED_FIFO, the "
                         "critical path on a core of its own; docs/real-time.md), the way a "
                         "real-time host runs them; where not permitted, one warning line")
    ap.add_argument("--out", type=Path, default=Path("results/chaos.json"))
    ap.add_argument("--logs", type=Path, default=None, help="node logs (default: beside --out)")
    ap.add_argument("--markdown", action="store_true",
                    help="print the table of --out as Markdown and exit")
    return ap


def _rt_summary():
    """``rt`` of chaos.json: false, or what the --rt run could not plan or set for the
    bench itself (empty: nothing; a node process not permitted its scheduling says so
    in its own log)."""
    rt = processes.RT
    if rt["on"] and rt["problems"] and not rt.get("warned"):
        rt["warned"] = True
        print(f"warning: --rt: {'; '.join(rt['problems'])}; running anyway", file=sys.stderr)
    return {"problems": list(rt["problems"])} if rt["on"] else False


def _on_signal(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def _names(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    if args.markdown:
        print(markdown_table(json.loads(args.out.read_text())))
        return 0
    faults, modes = _names(args.faults), _names(args.modes)
    unknown = [f for f in faults if f not in FAULTS] + [m for m in modes if m not in MODES]
    if unknown:
        print(f"error: unknown {', '.join(unknown)}; faults: {', '.join(FAULTS)}; "
              f"modes: {', '.join(MODES)}", file=sys.stderr)
        return 2
    stepped = [f for f in faults if FAULTS[f].action == "clock_jump"]
    if stepped and os.geteuid() != 0:
        print(f"error: --faults {stepped[0]} steps the system clock: run as root "
              "(CAP_SYS_TIME)", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    paths = PATHS if args.path == "both" else (args.path,)
    cases = [(path, FAULTS[name]) for path in paths for name in faults
             if path in FAULTS[name].paths]
    if not cases:
        print(f"error: none of {', '.join(faults)} runs on {' or '.join(paths)} (CAN path: "
              f"{', '.join(f.name for f in faults_on('can'))})", file=sys.stderr)
        return 2
    skipped = [f"{p}/{n}" for p in paths for n in faults if p not in FAULTS[n].paths]
    if skipped and args.faults != parser().get_default("faults"):
        print(f"not on that path: {', '.join(skipped)}", file=sys.stderr)
    run = ChaosRun(cfg=load_stack_config(), scenario=load_scenario_param(args.scenario),
                   params_file=config_dir() / "sea.yaml",
                   can_params_file=config_dir() / "can.yaml", can_layout=args.can_layout,
                   plant_layout=args.plant_layout,
                   logs=args.logs or args.out.parent / "chaos_logs",
                   domains=processes.DomainAllocator(), channels=processes.ChannelAllocator(),
                   scenario_name=args.scenario, duration=args.duration,
                   fault_at=args.fault_at, arm_timeout=args.arm_timeout,
                   end_grace=args.end_grace)
    return _bench(run, modes, cases, args)


def _for_process(run: ChaosRun, path: str) -> ChaosRun:
    """``run`` for one run in a process of its own (``isolated``): its domain (and on
    the CAN path its bus) allocated here, so that every run of the bench stays apart."""
    return dataclasses.replace(run, domains=processes.Given([run.domains()]),
                               channels=processes.Given([run.channels()] if path == "can"
                                                        else []))


def _bench(run: ChaosRun, modes, cases, args) -> int:
    from sea_sim.bench.chaos.runner import (baseline_run, machine_on_time, run_baseline,
                                            scored_case)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    signal.signal(signal.SIGTERM, _on_signal)
    speed = HostSpeed()
    doc = {"faults": {}, "machine_on_time_ratio": None, "rt": False, "host": speed.sample(),
           "can_layout": run.can_layout, "plant_layout": run.plant_layout}

    def baseline_in_own_process(mode_, run_, path_, recorded):
        return isolated.call(baseline_run, mode_, _for_process(run_, path_), path_, recorded,
                             rt=args.rt)

    if args.rt:
        # the bench (its tap, its /diagnostics, its injections) stays at normal priority
        # on every core, and so do the processes it starts without a role: they would
        # inherit a FIFO priority of its own (cpu_contention's busy loops among them)
        processes.use_rt()
    try:
        ratio, run.machine_p99_s = machine_on_time(args.machine_s)
        doc["machine_on_time_ratio"] = round(ratio, 4)
        print(f"machine on-time ratio {ratio:.4f} (p99 lateness {run.machine_p99_s * 1e3:.2f} "
              "ms)", file=sys.stderr)
        for mode in modes:
            baselines = {}
            for path, fault in cases:
                # the yardstick is the case's graph without the fault: with a recorder
                # for the faults whose graph has one, in the path's layout (a copy of
                # the run: the baseline's figures go on it for this case)
                case_run = dataclasses.replace(run)
                graph_key = (path, fault.recorder, case_run.layout(path))
                if graph_key not in baselines:
                    try:
                        baselines[graph_key] = run_baseline(mode, case_run, path,
                                                            one_run=baseline_in_own_process,
                                                            recorded=fault.recorder)
                    except Exception as err:  # noqa: BLE001 - fails that graph's cases only
                        baselines[graph_key] = (math.nan, None, f"baseline bench error: "
                                                                f"{type(err).__name__}: {err}")
                    label = f"{path}/{mode}" + (" with a recorder" if fault.recorder else "") \
                        + f", {case_run.layout(path)} layout"
                    print(f"baseline {label}: max |error| {baselines[graph_key][0]:.3f} N m; "
                          f"{baselines[graph_key][2]}", file=sys.stderr)
                baseline, case_run.baseline_worst_share, case_run.baseline_note = \
                    baselines[graph_key]
                key = result_key(path, fault.name, mode)
                t = time.monotonic()
                try:
                    entry = isolated.call(scored_case, fault.name, mode,
                                          _for_process(case_run, path), path, baseline,
                                          rt=args.rt)
                except Exception as err:  # noqa: BLE001 - a bench bug fails one case only
                    entry = bench_error_entry(err, baseline, case_run.baseline_worst_share)
                doc["faults"][key] = entry
                doc["rt"] = _rt_summary()
                print(f"{key}: {'PASS' if entry['passed'] else 'FAIL'} "
                      f"({time.monotonic() - t:.0f} s) {entry['detail']}", file=sys.stderr)
                write_json(doc, args.out)
    except KeyboardInterrupt:
        print("interrupted: every run's process stopped", file=sys.stderr)
        write_json(doc, args.out)
        return 130
    doc["host"] = speed.sample()
    doc = write_json(doc, args.out)
    print(text_table(doc))
    passed = sum(e["passed"] for e in doc["faults"].values())
    print(f"{passed} of {len(doc['faults'])} passed; machine on-time ratio "
          f"{doc['machine_on_time_ratio']}; host add loop {doc['host']['add_loop_s']} s "
          f"(before, after); written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
