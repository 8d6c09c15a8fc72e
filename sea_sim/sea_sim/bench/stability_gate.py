"""What the stability gate costs a run-time parameter change (in-process).

    python -m sea_sim.bench.stability_gate            # -> results/stability_gate.json

For each requested mode, ``--changes`` run-time changes of ``ff_pid.kp`` (each a
new value, so the gate's cache never answers) go through
``ControlLoop.reconfigure``, the call the controller node's parameter callback
makes. Per mode, in ms (median and max over the changes):

- ``stability_gate_ms``: ``stability.check`` alone on the would-be parameters,
  given the controller reconfigure builds anyway (every mode it may run, both
  delays);
- ``rebuild_ms``: building that ForceController (what a change cost before the gate);
- ``reconfigure_ms``: the whole ``reconfigure`` (rebuild, gate, take-over);
- ``cached_gate_ms``: the gate on parameters it has judged before (a mode
  switched back, a change repeated).

The parameter callback runs on the node's executor thread, so the loop waits
this long for its next state. Measured here, never asserted in tests.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from sea_control.analysis import stability
from sea_control.control_loop import ControlLoop
from sea_control.force_controller import MODES, ForceController
from sea_control.params import load_stack_config


def _ms(values) -> dict:
    v = 1e3 * np.asarray(values, dtype=float)
    return {"median": round(float(np.median(v)), 3), "max": round(float(np.max(v)), 3)}


def measure(mode: str, changes: int) -> dict:
    cfg = load_stack_config()
    stability.clear_cache()   # the modes before this one judged the same values
    loop = ControlLoop(cfg, mode)
    clock = time.perf_counter
    gate, rebuild, whole, cached = [], [], [], []
    kp = cfg.ff_pid.kp
    for i in range(changes):
        new = cfg.with_section("ff_pid", kp=kp * (1.0 + 0.01 * (i + 1)))
        modes = stability.modes_to_check(new, mode)
        t0 = clock()
        ctl = ForceController(new, mode)
        t1 = clock()
        stability.check(new, modes, ctl)
        t2 = clock()
        stability.check(new, modes, ctl)
        t3 = clock()
        rebuild.append(t1 - t0)
        gate.append(t2 - t1)
        cached.append(t3 - t2)
        other = cfg.with_section("ff_pid", kp=kp * (1.0 - 0.01 * (i + 1)))
        t0 = clock()
        loop.reconfigure(other)
        whole.append(clock() - t0)
    return {"modes_checked": list(stability.modes_to_check(cfg, mode)),
            "stability_gate_ms": _ms(gate), "rebuild_ms": _ms(rebuild),
            "reconfigure_ms": _ms(whole), "cached_gate_ms": _ms(cached)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", nargs="*", default=list(MODES))
    ap.add_argument("--changes", type=int, default=10, help="changes per mode (>= 1)")
    ap.add_argument("--out", default="results")
    args = ap.parse_args(argv)
    bad = [m for m in args.modes if m not in MODES]
    if bad or args.changes < 1:
        print(f"error: {'--modes: unknown ' + ', '.join(bad) if bad else '--changes must be >= 1'}",
              file=sys.stderr)
        return 2
    load0 = os.getloadavg()[0]
    doc = {"modes": {m: measure(m, args.changes) for m in args.modes},
           "changes_per_mode": args.changes, "grid_points": stability.GRID_POINTS + 1,
           "delays": list(stability.GATE_DELAYS), "cpu_count": os.cpu_count(),
           "load_average_1min": [round(load0, 2), round(os.getloadavg()[0], 2)]}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "stability_gate.json").write_text(json.dumps(doc, indent=2))
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
