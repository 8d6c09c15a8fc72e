"""Figures like the paper's Fig. 5 and 6: per scenario the whole run of the three
controllers, and zoomed panels on a square-wave edge and on a disturbance step.

    python -m sea_sim.paper.readings_figures              # (make figures) -> results/fig5_6/
    python -m sea_sim.paper.readings_figures --config config/variants/mpc_at_control_period.yaml

Each PNG, ``<out>/scenario_<row>.png``: the spring torque of MPC, MPC+DOB and
FF+PID+DOB against the reference over the whole run (top), then the first
reference edge after 0.5 s (a sine reference: its first peak) and the first
disturbance step (sine disturbances: one period of them) zoomed, force above and
tracking error below. ``<out>/rms.json``: the runs' RMS, row -> mode [N m]
(``rows``), ``config``, ``overrides``, and how they were run: ``engine`` (``batch``,
the default: every run together, ``sea_sim.batch``; ``loop``: a scalar loop per run
in ``--jobs`` processes), ``wall_s``, ``cpu_s`` (this process and its workers),
``cpu_s_per_run``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from sea_control.force_controller import PAPER_MODES
from sea_control.params import config_dir, load_layered, load_stack_config
from sea_control.scenario import Scenario, list_scenarios, load_scenario, scenario_path
from sea_sim.analysis.parallel import cpu_seconds
from sea_sim.paper.table3 import ENGINES, apply_overrides, run_table

__all__ = ["zoom_windows", "plot_scenario", "main"]

_COLOURS = {"mpc": "tab:blue", "mpc_dob": "tab:red", "ff_pid_dob": "tab:green"}
_LABELS = {"mpc": "MPC", "mpc_dob": "MPC+DOB", "ff_pid_dob": "FF+PID+DOB"}


def zoom_windows(scenario: Scenario) -> list[tuple[str, float, float]]:
    """(title, start [s], end [s]) of the two zoomed panels."""
    ref = scenario.reference
    if ref.shape == "square":
        edge = ref.period_s / 2.0 * max(1, round(0.5 / (ref.period_s / 2.0)))
        first = ("reference edge", edge - 0.01, edge + 0.06)
    elif ref.shape == "sine":
        peak = 0.25 / ref.frequency_hz
        first = ("reference peak", peak - 0.05, peak + 0.05)
    else:
        first = ("start", 0.0, 0.07)
    steps = [s.start_s for s in (scenario.link_disturbance, scenario.spring_disturbance)
             if s.shape == "step"]
    sines = [s.frequency_hz for s in (scenario.link_disturbance, scenario.spring_disturbance)
             if s.shape == "sine"]
    if steps:
        second = ("disturbance step", min(steps) - 0.02, min(steps) + 0.1)
    elif sines:
        second = ("sine disturbances, one period", 4.0, 4.0 + 1.0 / min(sines))
    else:
        half = ref.period_s / 2.0 if ref.shape == "square" else 1.0
        second = ("settled level", 3 * half - 0.2, 3 * half - 0.02)
    return [first, second]


def plot_scenario(runs, scenario: Scenario, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig = plt.figure(figsize=(11, 7.5))
    grid = fig.add_gridspec(3, 2, height_ratios=[1.4, 1.0, 0.7])
    whole = fig.add_subplot(grid[0, :])
    t = runs[0].time_s
    whole.plot(t, runs[0].reference_torque, "k--", lw=1.0, label="reference")
    for r in runs:
        whole.plot(t, r.spring_torque, lw=0.8, color=_COLOURS.get(r.mode),
                   label=f"{_LABELS.get(r.mode, r.mode)} (RMS {r.rms_error:.3f} N m)")
    whole.set_title(f"Table III row {scenario.name}: {scenario.description}")
    whole.set_ylabel("spring torque [N m]")
    whole.set_xlabel("time [s]")
    whole.legend(loc="upper right", fontsize=8, ncol=2)
    whole.grid(alpha=0.3)
    for col, (title, lo, hi) in enumerate(zoom_windows(scenario)):
        keep = (t >= lo) & (t <= hi)
        force = fig.add_subplot(grid[1, col])
        error = fig.add_subplot(grid[2, col], sharex=force)
        force.plot(t[keep], runs[0].reference_torque[keep], "k--", lw=1.0)
        for r in runs:
            force.plot(t[keep], r.spring_torque[keep], lw=1.0, color=_COLOURS.get(r.mode))
            error.plot(t[keep], (r.reference_torque - r.spring_torque)[keep], lw=1.0,
                       color=_COLOURS.get(r.mode))
        whole.axvspan(lo, hi, color="0.85", zorder=0)
        force.set_title(f"zoom: {title}", fontsize=9)
        force.set_ylabel("torque [N m]")
        error.set_ylabel("error [N m]")
        error.set_xlabel("time [s]")
        for ax in (force, error):
            ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None,
                    help="a stack file, layered on config/sea.yaml (default: sea.yaml alone)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    ap.add_argument("--scenarios", nargs="*", default=None)
    ap.add_argument("--out", default="results/fig5_6")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="processes of the loop engine (the batch engine runs in one)")
    ap.add_argument("--engine", choices=ENGINES, default="batch",
                    help="batch: every run together in numpy (default); loop: one "
                         "scalar loop per run")
    args = ap.parse_args(argv)
    try:
        cfg = load_layered([config_dir() / "sea.yaml", args.config]) if args.config \
            else load_stack_config()
        cfg = apply_overrides(cfg, args.set)
        names = args.scenarios or list_scenarios()
        scenarios = [load_scenario(scenario_path(n)) for n in names]
    except ValueError as err:  # ConfigError too
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0, c0 = time.perf_counter(), cpu_seconds()
    results = run_table(cfg, names, list(PAPER_MODES), args.jobs, engine=args.engine)
    wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    rows: dict = {}
    for r in results:
        rows.setdefault(r.scenario, {})[r.mode] = round(r.rms_error, 6)
    (out / "rms.json").write_text(json.dumps(
        {"rows": rows, "config": cfg.source, "overrides": args.set, "engine": args.engine,
         "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
         "cpu_s_per_run": round(cpu / len(results), 4)}, indent=1))
    for sc in scenarios:
        runs = [r for r in results if r.scenario == sc.name]
        path = plot_scenario(runs, sc, out / f"scenario_{sc.name}.png")
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
