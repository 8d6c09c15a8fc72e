"""How long a run-time change holds up the controller's executor thread.

    python -m sea_sim.bench.parameter_stall        # -> results/parameter_stall.json

A controller node (mode ``--mode``, default mpc_dob) spins on an EventsExecutor in
this process, with a 1 kHz timer on its executor standing in for the loop's
callbacks. A client node on another thread sends ``--changes`` SetParameters
requests of ``mpc.output_weight`` (each a new value, so the stability gate
judges every MPC loop afresh: its costliest change), one every 0.1 s, through
the parameter services, as ``ros2 param set`` does. The same run is made twice,
in turns: once with the node's services as shipped (``off_loop``:
``nodes/parameter_service.py``, the gate judged on the services' thread) and once
with rclpy's own ``ParameterService`` on the node (``on_executor``: the gate
inside the service callback, on the executor thread).

``--rt PRIORITY``: once the node exists, every thread of the process runs
SCHED_FIFO at PRIORITY and the middleware's one above, as a node process under
``bringup --rt`` runs (``processes.set_realtime``, ``middleware_above_executor``);
the client's thread, which stands for another process, runs as a normal thread.

Per arm: ``timer_gap_ms`` {``max``, ``p999``} (the longest gap between two timer
callbacks, and the 99.9th percentile), ``gaps_over_3ms`` (gaps of more than
3 ms during the changes), ``quiet_gaps_over_3ms`` (the same over as long a time
with no change: what the host alone gives), ``answer_ms`` (median and max time
from request to answer, at the client) and ``applied`` (every change taken).
Measured here, never asserted in tests; compare the two arms of one run.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

ARMS = ("off_loop", "on_executor")
GAP_MS = 3.0
PERIOD_S = 0.001
BETWEEN_S = 0.1


def _ms(values) -> dict:
    v = 1e3 * np.asarray(values, dtype=float)
    return {"median": round(float(np.median(v)), 3), "max": round(float(np.max(v)), 3)}


def _arm(arm: str, mode: str, changes: int, domain: int, rt: int | None = None) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from rclpy.parameter_service import ParameterService

    from sea_control.analysis import stability
    from sea_control.nodes import parameter_service
    from sea_control.nodes.controller_node import ControllerNode
    from sea_control.nodes.timers import steady_timer
    from sea_control.processes import middleware_above_executor, set_realtime

    stability.clear_cache()
    serve = parameter_service.ParametersOffLoop.serve_parameters
    if arm == "on_executor":
        parameter_service.ParametersOffLoop.serve_parameters = \
            lambda self, prepare=None: ParameterService(self)
    rclpy.init(args=["--ros-args"], domain_id=domain)
    try:
        node = ControllerNode(parameter_overrides=[Parameter("mode", value=mode)])
    finally:
        parameter_service.ParametersOffLoop.serve_parameters = serve
    ticks: list[float] = []
    steady_timer(node, PERIOD_S, lambda: ticks.append(time.perf_counter()))
    ex = EventsExecutor()
    ex.add_node(node)
    io = rclpy.create_node("parameter_stall_client")
    cli = AsyncParameterClient(io, node.get_name())
    cex = SingleThreadedExecutor()
    cex.add_node(io)
    base = node.params.config.mpc.output_weight
    answers, applied, window = [], [], {}
    if rt is not None:
        set_realtime(0, rt)
        middleware_above_executor()

    def client() -> None:
        if rt is not None:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        cli.wait_for_services(10.0)
        time.sleep(0.5)
        window["quiet"] = (time.perf_counter(), None)
        time.sleep(changes * BETWEEN_S)
        window["quiet"] = (window["quiet"][0], time.perf_counter())
        window["changes"] = (time.perf_counter(), None)
        for i in range(changes):
            value = base * (1.0 + 0.01 * (i + 1))
            t0 = time.perf_counter()
            future = cli.set_parameters([Parameter("mpc.output_weight", value=value)])
            cex.spin_until_future_complete(future, timeout_sec=30.0)
            answers.append(time.perf_counter() - t0)
            applied.append(future.done() and future.result().results[0].successful
                           and node.loop.controller.cfg.mpc.output_weight == value)
            time.sleep(BETWEEN_S)
        window["changes"] = (window["changes"][0], time.perf_counter())

    worker = threading.Thread(target=client)
    worker.start()
    while worker.is_alive():
        ex.spin_once(timeout_sec=0.01)
    worker.join()
    t = np.asarray(ticks)
    out = {}
    for name, (a, b) in window.items():
        inside = t[(t >= a) & (t <= b)]
        gaps = np.diff(inside) * 1e3
        out[name] = gaps
    gaps = out["changes"]
    result = {"timer_gap_ms": {"max": round(float(gaps.max()), 3),
                               "p999": round(float(np.percentile(gaps, 99.9)), 3)},
              "gaps_over_3ms": int((gaps > GAP_MS).sum()),
              "quiet_gaps_over_3ms": int((out["quiet"] > GAP_MS).sum()),
              "answer_ms": _ms(answers), "applied": bool(all(applied))}
    io.destroy_node()
    node.destroy_node()
    rclpy.try_shutdown()
    if rt is not None:   # the next arm starts as this one did
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", default="mpc_dob")
    ap.add_argument("--changes", type=int, default=10, help="changes per arm (>= 1)")
    ap.add_argument("--rounds", type=int, default=2, help="runs of each arm, in turns (>= 1)")
    ap.add_argument("--domain", type=int, default=91, help="ROS domain id of the runs")
    ap.add_argument("--rt", type=int, metavar="PRIORITY",
                    help="SCHED_FIFO priority of the node's threads (1..98)")
    ap.add_argument("--out", default="results")
    args = ap.parse_args(argv)
    from sea_control.force_controller import MODES
    if args.rt is not None and not 1 <= args.rt <= 98:
        print("error: --rt: a SCHED_FIFO priority from 1 to 98", file=sys.stderr)
        return 2
    if args.mode not in MODES or args.changes < 1 or args.rounds < 1:
        print("error: " + (f"--mode: unknown {args.mode!r} ({', '.join(MODES)})"
                           if args.mode not in MODES else "--changes and --rounds must be >= 1"),
              file=sys.stderr)
        return 2
    load0 = os.getloadavg()[0]
    runs = {arm: [] for arm in ARMS}
    for r in range(args.rounds):
        for arm in (ARMS if r % 2 == 0 else ARMS[::-1]):
            try:
                runs[arm].append(_arm(arm, args.mode, args.changes, args.domain, args.rt))
            except PermissionError as err:
                print(f"error: --rt {args.rt}: not permitted ({err.strerror})", file=sys.stderr)
                return 2
    doc = {"mode": args.mode, "changes": args.changes, "rounds": args.rounds, "rt": args.rt,
           "arms": runs, "cpu_count": os.cpu_count(),
           "load_average_1min": [round(load0, 2), round(os.getloadavg()[0], 2)]}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "parameter_stall.json").write_text(json.dumps(doc, indent=2))
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
