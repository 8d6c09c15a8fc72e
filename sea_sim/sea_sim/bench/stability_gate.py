"""What the stability gate costs a run-time parameter change (in-process).

    python -m sea_sim.bench.stability_gate            # -> results/stability_gate.json
    python -m sea_sim.bench.stability_gate --baseline REV   # and the gate of git REV

For each requested mode, ``--changes`` run-time changes of ``ff_pid.kp`` (each a
new value, so the gate's cache never answers for the changed law) go through
``ControlLoop.reconfigure``, the call the controller node's parameter callback
makes. Per mode, in ms (median and max over the changes):

- ``stability_gate_ms``: ``stability.check`` alone on the would-be parameters,
  given the controller reconfigure builds anyway (every mode it may run, both
  delays), wall time; ``stability_gate_cpu_ms`` the same in CPU time of this
  process (``time.process_time``: it counts the BLAS library's threads too);
- ``stability_gate_by_key``: {``wall``, ``cpu``, ``thread_cpu`` (this thread's
  CPU time alone, ``time.thread_time``)} for changes of ``ff_pid.kp`` and of
  ``mpc.output_weight`` (an MPC mode's own law; its loops are the costly ones);
- ``rebuild_ms``: building that ForceController (what a change cost before the gate);
- ``reconfigure_ms``: the whole ``reconfigure`` (rebuild, gate, take-over);
- ``cached_gate_ms``: the gate on parameters it has judged before (a mode
  switched back, a change repeated).

``--baseline REV``: the gate of git revision REV (its
``sea_control/sea_control/analysis/{lti,linearize,margins,stability}.py``, loaded
beside the current one) judges the same changes in the same run, interleaved
change by change; ``baseline`` holds its ``stability_gate_by_key`` per mode.

The nodes judge a change on their parameter services' thread, off the loop's
(``python -m sea_sim.bench.parameter_stall`` measures what a change still holds
up the executor). Measured here, never asserted in tests.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

from sea_control.analysis import stability
from sea_control.control_loop import ControlLoop
from sea_control.force_controller import MODES, ForceController
from sea_control.params import load_stack_config

# the run-time changes judged: (section, key), each a sequence of new values
CHANGED_KEYS = (("ff_pid", "kp"), ("mpc", "output_weight"))
_BASELINE_MODULES = ("lti", "linearize", "margins", "stability")


def _ms(values) -> dict:
    v = 1e3 * np.asarray(values, dtype=float)
    return {"median": round(float(np.median(v)), 3), "max": round(float(np.max(v)), 3)}


def load_baseline(rev: str):
    """The ``stability`` module of git revision ``rev``, with the analysis modules it
    imports from that revision too (as package ``_gate_baseline``); the rest of
    sea_control is the current one. Raises ValueError if git cannot show them."""
    top = Path(__file__).resolve().parents[3]
    pkg = types.ModuleType("_gate_baseline")
    pkg.__path__ = []
    sys.modules["_gate_baseline"] = pkg
    for name in _BASELINE_MODULES:
        path = f"sea_control/sea_control/analysis/{name}.py"
        try:
            res = subprocess.run(["git", "-C", str(top), "show", f"{rev}:{path}"],
                                 capture_output=True, text=True)
        except OSError as err:   # no git on this machine
            raise ValueError(f"--baseline {rev}: cannot run git: {err}") from None
        if res.returncode != 0:
            raise ValueError(f"--baseline {rev}: git cannot show {path}: "
                             f"{res.stderr.strip().splitlines()[-1] if res.stderr else ''}")
        src = res.stdout
        for other in _BASELINE_MODULES:
            src = src.replace(f"sea_control.analysis.{other}", f"_gate_baseline.{other}")
        mod = types.ModuleType(f"_gate_baseline.{name}")
        mod.__file__ = f"{rev}:{path}"
        sys.modules[mod.__name__] = mod
        exec(compile(src, mod.__file__, "exec"), mod.__dict__)
        setattr(pkg, name, mod)
    return pkg.stability


def _changed(cfg, section: str, key: str, i: int, sign: float = 1.0):
    value = getattr(getattr(cfg, section), key)
    return cfg.with_section(section, **{key: value * (1.0 + sign * 0.01 * (i + 1))})


def _gate_times(gates, cfg, mode: str, changes: int) -> list[dict]:
    """Per gate of ``gates``: {key: (wall, cpu) lists} over ``changes`` changes of each
    of CHANGED_KEYS; the gates take turns, first one then the other."""
    out = [{f"{s}.{k}": ([], [], []) for s, k in CHANGED_KEYS} for _ in gates]
    for section, key in CHANGED_KEYS:
        for i in range(changes):
            new = _changed(cfg, section, key, i)
            modes = stability.modes_to_check(new, mode)
            ctl = ForceController(new, mode)
            order = range(len(gates)) if i % 2 == 0 else reversed(range(len(gates)))
            for g in order:
                w0, c0, t0 = time.perf_counter(), time.process_time(), time.thread_time()
                gates[g].check(new, modes, ctl)
                wall, cpu, thread = out[g][f"{section}.{key}"]
                wall.append(time.perf_counter() - w0)
                cpu.append(time.process_time() - c0)
                thread.append(time.thread_time() - t0)
    return [{k: {"wall": _ms(w), "cpu": _ms(c), "thread_cpu": _ms(t)} for k, (w, c, t) in d.items()}
            for d in out]


def measure(mode: str, changes: int, baseline=None) -> dict:
    cfg = load_stack_config()
    gates = [stability] + ([baseline] if baseline is not None else [])
    for g in gates:
        g.clear_cache()   # the modes before this one judged the same values
    loop = ControlLoop(cfg, mode)
    clock = time.perf_counter
    gate, gate_cpu, rebuild, whole, cached = [], [], [], [], []
    for i in range(changes):
        new = _changed(cfg, "ff_pid", "kp", changes + i)   # values _gate_times does not judge
        modes = stability.modes_to_check(new, mode)
        t0 = clock()
        ctl = ForceController(new, mode)
        t1, c1 = clock(), time.process_time()
        stability.check(new, modes, ctl)
        t2, c2 = clock(), time.process_time()
        stability.check(new, modes, ctl)
        t3 = clock()
        rebuild.append(t1 - t0)
        gate.append(t2 - t1)
        gate_cpu.append(c2 - c1)
        cached.append(t3 - t2)
        other = _changed(cfg, "ff_pid", "kp", changes + i, sign=-1.0)
        t0 = clock()
        loop.reconfigure(other)
        whole.append(clock() - t0)
    by_key = _gate_times(gates, cfg, mode, changes)
    out = {"modes_checked": list(stability.modes_to_check(cfg, mode)),
           "stability_gate_ms": _ms(gate), "stability_gate_cpu_ms": _ms(gate_cpu),
           "stability_gate_by_key": by_key[0], "rebuild_ms": _ms(rebuild),
           "reconfigure_ms": _ms(whole), "cached_gate_ms": _ms(cached)}
    if baseline is not None:
        out["baseline"] = {"stability_gate_by_key": by_key[1]}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", nargs="*", default=list(MODES))
    ap.add_argument("--changes", type=int, default=10, help="changes per mode (>= 1)")
    ap.add_argument("--baseline", metavar="REV",
                    help="also time the gate of this git revision, in the same run")
    ap.add_argument("--out", default="results")
    args = ap.parse_args(argv)
    bad = [m for m in args.modes if m not in MODES]
    if bad or args.changes < 1:
        print(f"error: {'--modes: unknown ' + ', '.join(bad) if bad else '--changes must be >= 1'}",
              file=sys.stderr)
        return 2
    try:
        baseline = load_baseline(args.baseline) if args.baseline else None
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    load0 = os.getloadavg()[0]
    doc = {"modes": {m: measure(m, args.changes, baseline) for m in args.modes},
           "changes_per_mode": args.changes, "grid_points": stability.GRID_POINTS + 1,
           "delays": list(stability.GATE_DELAYS), "cpu_count": os.cpu_count(),
           "load_average_1min": [round(load0, 2), round(os.getloadavg()[0], 2)]}
    if args.baseline:
        doc["baseline_rev"] = args.baseline
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "stability_gate.json").write_text(json.dumps(doc, indent=2))
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
