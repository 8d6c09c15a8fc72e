"""The paper benchmark in-process: every scenario x mode, our Table III beside the paper's.

    python -m sea_sim.paper.table3                      # all rows, all modes, plots
    python -m sea_sim.paper.table3 --set mpc.output_unit=nm --out results/nm
    python -m sea_sim.paper.table3 --stress             # the stress plants instead (sea_sim.paper.stress)
    python -m sea_sim.paper.table3 --engine loop        # one scalar loop per run (the reference)

``--engine batch`` (the default) runs every scenario x mode together in numpy
(``sea_sim.batch``, equal to the scalar loop run by run: sea_sim/test/test_batch.py),
in this process; ``loop`` runs ``simulate`` once per run in ``--jobs`` processes.

Writes ``<out>/table3.json`` ({"rows", "paper", "config", "engine", "wall_s", "cpu_s",
"cpu_s_per_run", "mpc_fallbacks"}) and Fig. 5/6-style
plots ``<out>/fig_scenario_<name>.png``; with ``--stress``, ``<out>/stress.json``
(the plants of config/stress_plants.yaml beside the nominal one, the RMS of each
window: see ``sea_sim.paper.stress``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import yaml

from sea_control.force_controller import MODES, PAPER_MODES, check_mode
from sea_control.params import (ConfigError, StackConfig, config_dir, load_stack_config,
                                parse_yaml)
from sea_control.scenario import list_scenarios, load_scenario, scenario_path
from sea_sim.analysis.parallel import cpu_seconds
from sea_sim.batch.lanes import Lane
from sea_sim.batch.runs import simulate_lanes
from sea_sim.sim.inprocess import RunResult, simulate
from sea_sim.paper.stress import format_stress, load_stress_config, run_stress

__all__ = ["run_table", "paper_table", "apply_overrides", "main", "ENGINES"]

ENGINES = ("batch", "loop")


def paper_table() -> dict:
    return yaml.safe_load((config_dir() / "paper_table3.yaml").read_text())["paper_table3"]


def apply_overrides(cfg: StackConfig, settings: list[str]) -> StackConfig:
    """``section.key=value`` strings (value parsed as YAML) applied and re-validated."""
    for item in settings:
        key, sep, raw = item.partition("=")
        section, dot, name = key.partition(".")
        if not sep or not dot:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        if not hasattr(cfg, section) or not dataclasses.is_dataclass(getattr(cfg, section)):
            raise ConfigError(f"--set {item!r}: no section {section!r}")
        cfg = cfg.with_section(section, **{name: parse_yaml(raw, f"--set {item!r}")})
    return cfg


def _job(args):
    cfg, scenario_name, mode = args
    return simulate(cfg, load_scenario(scenario_path(scenario_name)), mode)


def run_table(cfg: StackConfig, scenarios: list[str], modes: list[str], jobs: int,
              progress: bool = True, engine: str = "loop") -> list[RunResult]:
    """All scenario x mode runs in a stable order: ``engine`` "loop", ``simulate`` in
    ``jobs`` processes; "batch", all together in this process (``sea_sim.batch``)."""
    if engine == "batch":
        return simulate_lanes([Lane(cfg, load_scenario(scenario_path(s)), m)
                               for s in scenarios for m in modes])
    if engine != "loop":
        raise ValueError(f"unknown engine {engine!r}; one of {', '.join(ENGINES)}")
    work = [(cfg, s, m) for s in scenarios for m in modes]
    if jobs <= 1:
        iterator = map(_job, work)
        return list(_progress(iterator, len(work), progress))
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(_progress(pool.map(_job, work), len(work), progress))


def _progress(iterator, total, enabled):
    if not enabled:
        return iterator
    from tqdm import tqdm
    return tqdm(iterator, total=total, desc="table3", unit="run", file=sys.stderr)


def format_table(rows: dict, paper: dict, modes: list[str]) -> str:
    head = f"{'scenario':>8} | " + " | ".join(f"{m:>22}" for m in modes)
    lines = [head, "-" * len(head)]
    for name, row in rows.items():
        cells = []
        for m in modes:
            ours, ref = row.get(m), paper.get(name, {}).get(m)
            if ours is None:
                cells.append("-")
            elif ref:
                cells.append(f"{ours:7.4f} ({ref:6.4f} x{ours / ref:4.2f})")
            else:
                cells.append(f"{ours:7.4f}{'':15}")
        lines.append(f"{name:>8} | " + " | ".join(f"{c:>22}" for c in cells))
    lines.append("cells: ours [N m] (paper, ratio ours/paper); '-': not run")
    return "\n".join(lines)


def plot_runs(results: list[RunResult], out: Path) -> list[Path]:
    """One PNG per scenario: reference and measured force of the paper's modes, and
    the tracking error (the layout of the paper's Fig. 5/6)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    by_scenario: dict[str, list[RunResult]] = {}
    for r in results:
        if r.mode in PAPER_MODES:
            by_scenario.setdefault(r.scenario, []).append(r)
    paths = []
    for name, runs in by_scenario.items():
        fig, (ax_f, ax_e) = plt.subplots(2, 1, figsize=(9, 6), sharex=True,
                                         gridspec_kw={"height_ratios": [2, 1]})
        ax_f.plot(runs[0].time_s, runs[0].reference_torque, "k--", lw=1.2, label="reference")
        for r in runs:
            ax_f.plot(r.time_s, r.spring_torque, lw=0.9, label=f"{r.mode} (RMS {r.rms_error:.3f})")
            ax_e.plot(r.time_s, r.reference_torque - r.spring_torque, lw=0.8, label=r.mode)
        ax_f.set_ylabel("spring torque [N m]")
        ax_f.set_title(f"Scenario {name}")
        ax_f.legend(loc="upper right", fontsize=8)
        ax_e.set_ylabel("error [N m]")
        ax_e.set_xlabel("time [s]")
        ax_e.grid(alpha=0.3)
        ax_f.grid(alpha=0.3)
        fig.tight_layout()
        path = out / f"fig_scenario_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="*", default=None, help="Table III rows (default: all)")
    ap.add_argument("--modes", nargs="*", default=None,
                    help="controller modes (default: all; --stress: the stress file's)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a parameter of config/sea.yaml (repeatable)")
    ap.add_argument("--config", default=None, help="stack parameter file (default config/sea.yaml)")
    ap.add_argument("--out", default="results", help="output folder")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="processes of the loop engine (the batch engine runs in one)")
    ap.add_argument("--engine", choices=ENGINES, default="batch",
                    help="batch: every run together in numpy (default); loop: one "
                         "scalar loop per run")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--stress", action="store_true",
                    help="run the stress plants (and the nominal one) instead of Table III")
    ap.add_argument("--stress-plants", default=None, metavar="FILE",
                    help="stress plants file (default config/stress_plants.yaml)")
    args = ap.parse_args(argv)
    try:
        cfg = apply_overrides(load_stack_config(args.config), args.set)
        stress = load_stress_config(args.stress_plants) if args.stress else None
        scenarios = args.scenarios or (list(stress.scenarios) if stress else list_scenarios())
        modes = args.modes or (list(stress.modes) if stress else list(MODES))
        for s in scenarios:
            scenario_path(s)
        for m in modes:
            check_mode(m)
    except ValueError as err:  # ConfigError too
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if stress is not None:
        stress = dataclasses.replace(stress, scenarios=tuple(scenarios), modes=tuple(modes))
        doc = run_stress(cfg, stress, args.jobs, engine=args.engine) | {"overrides": args.set}
        (out / "stress.json").write_text(json.dumps(doc, indent=1))
        print(format_stress(doc))
        print(f"\n{len(stress.scenarios) * len(stress.modes) * (len(stress.plants) + 1)} runs "
              f"({args.engine} engine) in {doc['wall_s']:.1f} s, {doc['cpu_s']:.1f} s CPU; "
              f"wrote {out / 'stress.json'}")
        return 0
    t0, c0 = time.perf_counter(), cpu_seconds()
    results = run_table(cfg, scenarios, modes, args.jobs, engine=args.engine)
    wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    rows: dict[str, dict] = {}
    fallbacks = 0
    for r in results:
        rows.setdefault(r.scenario, {})[r.mode] = round(r.rms_error, 6)
        fallbacks += r.fallbacks
    paper = paper_table()
    doc = {"rows": rows, "paper": paper,
           "config": {"mpc": dataclasses.asdict(cfg.mpc), "dob": dataclasses.asdict(cfg.dob),
                      "ff_pid": dataclasses.asdict(cfg.ff_pid),
                      "plant": dataclasses.asdict(cfg.plant),
                      "sample_time_s": cfg.sample_time_s, "overrides": args.set},
           "engine": args.engine, "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
           "cpu_s_per_run": round(cpu / len(results), 4), "mpc_fallbacks": fallbacks}
    (out / "table3.json").write_text(json.dumps(doc, indent=2))
    print(format_table(rows, paper, modes))
    print(f"\n{len(results)} runs ({args.engine} engine) in {wall:.1f} s, {cpu:.1f} s CPU; "
          f"MPC QP fallbacks: {fallbacks}; wrote {out / 'table3.json'}")
    if not args.no_plots:
        paths = plot_runs(results, out)
        print(f"plots: {', '.join(str(p) for p in paths)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
