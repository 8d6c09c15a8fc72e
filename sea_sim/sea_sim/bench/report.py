"""The results pages: one Markdown page per ``results/*.json`` under ``docs/results/``.

    python -m sea_sim.bench.report                              # results/ -> docs/results/
    python -m sea_sim.bench.report --results DIR --out DIR      # another run's folder
    make report

Each page names the JSON it was read from, the command that writes that JSON, the
run's date (the JSON's own time stamp where it has one, else the file's modification
time, UTC) and the host facts: those the JSON records (cores, load average, ...) and
those of the host at the time of the report (cores, CPU model, Python, load average),
then the figures as tables. The reference pages (docs/*.md) quote no measured figure
by hand: they name the command and the JSON key, and these pages hold the values.

A JSON this module knows (``PAGES``) and that is absent is skipped with one line (an
earlier page of it is kept, and the index says so); any other ``results/*.json`` gets
a generic page of its scalar keys. A file that is not JSON, or lacks a key its page
needs, is one line on stderr and exit 2, and nothing is written.
``docs/results/README.md`` indexes the pages; ``docs/results/history.md`` (the
project's hand-kept measurement log) is never written here.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import sys
from pathlib import Path
from typing import Callable

from sea_sim.paper.readings import DOB_HELPS_MPC, WITHIN   # how `make readings` scores Table III

INDEX = "README.md"
HISTORY = "history.md"


class Malformed(ValueError):
    """A results file this module cannot read as its page needs."""


# -- formatting ----------------------------------------------------------------------
def num(value, fmt: str = "{:.4g}") -> str:
    """A number for a table cell; '-' for None, 'n/a' for a non-number."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            return str(value)
        return fmt.format(value)
    return str(value)


def spread(entry) -> str:
    """``{min, median, max}`` as 'min / median / max'; a plain number as itself."""
    if isinstance(entry, dict) and {"min", "median", "max"} <= entry.keys():
        return " / ".join(num(entry[k]) for k in ("min", "median", "max"))
    return num(entry)


def table(header: list[str], rows: list[list]) -> list[str]:
    cell = lambda c: str(c).replace("|", "\\|")  # noqa: E731
    return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(cell(c) for c in r) + " |" for r in rows])


def need(doc: dict, *keys: str) -> None:
    missing = [k for k in keys if k not in doc]
    if missing:
        raise Malformed(f"no key {', '.join(repr(k) for k in missing)}")


def as_dict(value, what: str) -> dict:
    if not isinstance(value, dict):
        raise Malformed(f"{what} is not an object")
    return value


# -- one renderer per known JSON -------------------------------------------------------
def render_table3(doc: dict) -> list[str]:
    need(doc, "rows", "paper")
    rows, paper = as_dict(doc["rows"], "'rows'"), as_dict(doc["paper"], "'paper'")
    first = ["mpc", "mpc_dob", "ff_pid_dob"]  # the paper's modes, in its order
    modes = sorted({m for r in rows.values() for m in as_dict(r, "a row")},
                   key=lambda m: (first.index(m) if m in first else len(first), m))
    out, cells, matched = [], 0, 0
    body = []
    for name, row in rows.items():
        line = [name]
        for m in modes:
            ours, ref = row.get(m), paper.get(name, {}).get(m)
            if ours is None:
                line.append("-")
            elif ref:
                cells += 1
                matched += abs(ours / ref - 1.0) <= WITHIN
                line.append(f"{ours:.4f} ({ref:.4f}, x{ours / ref:.2f})")
            else:
                line.append(f"{ours:.4f}")
        body.append(line)
    paper_rows = [n for n in rows if {"mpc", "mpc_dob", "ff_pid_dob"} <= rows[n].keys()]
    beats = sum(rows[n]["mpc_dob"] < rows[n]["ff_pid_dob"] for n in paper_rows)
    helps = [n for n in paper_rows if n in DOB_HELPS_MPC]
    improves = sum(rows[n]["mpc_dob"] < rows[n]["mpc"] for n in helps)
    out += ["## Summary", "",
            f"- cells within ±{WITHIN:.0%} of the paper's (the score of `make readings`): "
            f"**{matched} of {cells}**",
            f"- rows where MPC+DOB beats FF+PID+DOB: **{beats} of {len(paper_rows)}**",
            f"- rows where the DOB improves MPC (the paper: every row but 5.3): "
            f"**{improves} of {len(helps)}**",
            f"- whole table: {num(doc.get('wall_s'))} s"
            + (f" ({doc['engine']} engine, {num(doc.get('cpu_s_per_run'))} s CPU per run)"
               if doc.get("engine") else "")
            + f"; MPC QP fallbacks: {num(doc.get('mpc_fallbacks'))}", ""]
    cfg = doc.get("config", {})
    if isinstance(cfg, dict) and isinstance(cfg.get("mpc"), dict):
        out += [f"Configuration: `sample_time_s` {num(cfg.get('sample_time_s'))} s, "
                f"`mpc.sample_time_s` {num(cfg['mpc'].get('sample_time_s'))} s, "
                f"`dob.form` {num(cfg.get('dob', {}).get('form'))}, overrides "
                f"{cfg.get('overrides') or doc.get('overrides') or 'none'}.", ""]
    out += ["## RMS force-tracking error [N m] (`rows`; the paper's, `paper`)", "",
            "Cells: ours (the paper's, ratio ours / paper).", ""]
    return out + table(["row", *modes], body)


def render_bench(doc: dict) -> list[str]:
    need(doc, "step_us", "qp_solve_us")
    steps = as_dict(doc["step_us"], "'step_us'")
    out = ["## Controller step, DOB + law (`step_us`) [µs]", "",
           f"Scenario {num(doc.get('scenario'))}.", ""]
    out += table(["mode", "median", "p99"],
                 [[m, num(v.get("median")), num(v.get("p99"))] for m, v in steps.items()])
    qp = as_dict(doc["qp_solve_us"], "'qp_solve_us'")
    out += ["", f"QP solve (`qp_solve_us`): median {num(qp.get('median'))} µs, p99 "
            f"{num(qp.get('p99'))} µs"
            + (" (a median of 0: most steps solve no QP, the MPC running at its own "
               "`mpc.sample_time_s`, and the steps without one count as 0)."
               if qp.get("median") == 0 else "."),
            f"Whole in-process Table III (`table3_wall_s`): "
            f"{num(doc.get('table3_wall_s'))} s"
            + (f" ({doc['table3_engine']} engine)." if doc.get("table3_engine") else "."),
            "", "Targets (sea_sim/sea_sim/bench/speed.py): MPC+DOB step p99 ≤ 200 µs, the "
            "table ≤ 60 s: " + ("met" if steps.get("mpc_dob", {}).get("p99", math.inf) <= 200
                                and doc.get("table3_wall_s", math.inf) <= 60 else "not met")
            + "."]
    return out


def _unsafe(run: dict, limit: float, zero: dict) -> bool:
    return (run["max_abs_spring_torque_nm"] > limit
            or run["rms_error_nm"] >= zero[run["scenario"]])


def render_starvation(doc: dict) -> list[str]:
    need(doc, "runs", "safety", "zero_torque_rms_error_nm")
    limit = doc["safety"]["spring_torque_limit_nm"]
    zero = doc["zero_torque_rms_error_nm"]
    runs = doc["runs"]
    if not isinstance(runs, list):
        raise Malformed("'runs' is not a list")
    body = []
    try:
        for mode in sorted({r["mode"] for r in runs}):
            sel = [r for r in runs if r["mode"] == mode]
            rms = sorted(r["rms_error_nm"] for r in sel)
            median = (rms[len(rms) // 2] if len(rms) % 2
                      else (rms[len(rms) // 2 - 1] + rms[len(rms) // 2]) / 2)
            body.append([mode, len(sel), sum(_unsafe(r, limit, zero) for r in sel),
                         sum(r["max_abs_spring_torque_nm"] > limit for r in sel),
                         sum(r["stop_fault_s"] is not None for r in sel),
                         f"{max(r['max_abs_spring_torque_nm'] for r in sel):.1f}",
                         f"{median:.2f} / {rms[-1]:.2f}"])
    except (KeyError, TypeError) as e:
        raise Malformed(f"a run without {e}") from None
    safety = doc["safety"]
    out = ["## Per mode (`runs`)", "",
           "Unsafe: the spring past `safety.spring_torque_limit_nm`, or an RMS error at "
           "least zero torque's (`zero_torque_rms_error_nm`: "
           + ", ".join(f"scenario {s} {num(v)} N m" for s, v in zero.items()) + ").", ""]
    out += table(["mode", "runs", "unsafe", "past the envelope", "stopped (latched)",
                  "max \\|spring torque\\| [N m]", "RMS error median / max [N m]"], body)
    keys = ("late_command", "timing_fallback_mode", "min_fresh_share", "timing_window_s",
            "timing_recover_s", "stop_watchdog_trips", "stop_window_s", "dob_ramp_in_s")
    out += ["", "Safety values of the run (`safety`): "
            + ", ".join(f"`{k}` {num(safety.get(k))}" for k in keys if k in safety)
            + f"; overrides {doc.get('overrides') or 'none'}; "
            f"{num(doc.get('duration_s'))} s per scenario; {num(doc.get('wall_s'))} s in all."]
    return out


def render_chaos(doc: dict) -> list[str]:
    need(doc, "faults")
    faults = as_dict(doc["faults"], "'faults'")
    body = []
    for key, e in faults.items():
        fault, _, mode = key.rpartition("/")   # "<fault>/<mode>", "can/<fault>/<mode>"
        e = as_dict(e, f"fault {key!r}")
        body.append([fault, mode, "PASS" if e.get("passed") else "FAIL",
                     num(e.get("max_force_error_nm"), "{:.2f}"),
                     num(e.get("baseline_max_force_error_nm"), "{:.2f}"),
                     num(e.get("zero_torque_ms"), "{:.1f}"), num(e.get("recovered_s"), "{:.3f}"),
                     num(e.get("orphans")), str(e.get("detail", ""))[:160]])
    passed = sum(bool(e.get("passed")) for e in faults.values())
    out = ["## Summary", "",
           f"- passed: **{passed} of {len(faults)}** (`faults.*.passed`)",
           f"- a bare 1 kHz loop on time (`machine_on_time_ratio`): "
           f"{num(doc.get('machine_on_time_ratio'), '{:.4f}')}",
           f"- scheduling (`rt`): {_chaos_rt(doc.get('rt'))}",
           f"- the plant path's processes (`plant_layout`): "
           f"{doc.get('plant_layout') or 'separate (not recorded: a file from before the key)'}",
           f"- the CAN path's processes (`can_layout`): "
           f"{doc.get('can_layout') or 'separate (not recorded: a file from before the key)'}",
           "", "## Per fault (`faults`)", ""]
    return out + table(["fault", "mode", "result", "max err N m", "baseline N m", "zero ms",
                        "recovered s", "orphans", "detail"], body)


def _chaos_rt(rt) -> str:
    """chaos.json's ``rt``: false (or absent), or the --rt run's problems."""
    if not rt:
        return "normal priority (without `--rt`)"
    problems = rt.get("problems") if isinstance(rt, dict) else None
    return "`--rt`" + (f", not permitted: {'; '.join(problems)}" if problems else "")


def render_stress(doc: dict) -> list[str]:
    need(doc, "plants", "modes", "scenarios")
    modes, body = doc["modes"], []
    try:
        for name, entry in as_dict(doc["plants"], "'plants'").items():
            for s in doc["scenarios"]:
                cells = []
                for m in modes:
                    r = entry["modes"][m][s]
                    cell = num(r.get("rms_nm"))
                    if "worst_window_ratio" in r:
                        cell += (f" (x{num(r['worst_window_ratio'])}, "
                                 f"{'met' if r.get('met') else 'MISS'})")
                    cells.append(cell)
                body.append([name, s, *cells])
    except (KeyError, TypeError, AttributeError) as e:
        raise Malformed(f"a plant entry without {e}") from None
    out = ["## RMS [N m] per plant and scenario (`plants.<plant>.modes.<mode>.<row>`)", "",
           f"In brackets: the worst {num(doc.get('window_s'))} s window against the nominal "
           "plant's same window, and whether the plant's tolerance is met.", ""]
    return out + table(["plant", "row", *modes], body)


def render_sweep(doc: dict) -> list[str]:
    need(doc, "modes")
    cols = ("runs", "unstable_share", "linear_unstable_share", "median_rms_nm", "p95_rms_nm",
            "worst_rms_nm", "nominal_rms_nm")
    body = [[m, *(num(as_dict(v, f"mode {m!r}").get(c)) for c in cols)]
            for m, v in as_dict(doc["modes"], "'modes'").items()]
    out = ["## Per mode (`modes`)", "",
           f"Scenario {num(doc.get('scenario'))}, {num(doc.get('samples'))} samples "
           f"({num(doc.get('method'))}, seed {num(doc.get('seed'))}), "
           f"{num(doc.get('wall_s'))} s.", ""]
    return out + table(["mode", *cols], body)


def render_bench_ros(doc: dict) -> list[str]:
    out: list[str] = []
    if "realtime" not in doc and "lockstep" not in doc:
        raise Malformed("neither 'realtime' nor 'lockstep'")
    cols = ("cpu_us_per_period", "fresh_ratio", "rms_nm", "rms_ratio",
            "max_abs_force_error_nm", "latency_us_median", "bare_loop_on_time_ratio")

    def rt_rows(block: dict, prefix: str = "") -> list[list]:
        rows = []
        for wiring, e in as_dict(block, "a real-time block").items():
            if wiring == "actuators":
                continue
            e = as_dict(e, f"wiring {wiring!r}")
            t = e.get("targets", {})
            met = [k.removesuffix("_met") for k in ("fresh_met", "rms_met", "max_error_met")
                   if t.get(k)]
            rows.append([prefix + wiring, num(e.get("mode")), num(e.get("repeats")),
                         *(spread(e.get(c)) for c in cols), num(e.get("inprocess_rms_nm")),
                         ", ".join(met) or "none"])
        return rows
    header = ["wiring", "mode", "runs", "CPU [µs/period]", "fresh", "RMS [N m]",
              "RMS / in-process",
              "max \\|force error\\| [N m]", "latency median [µs]", "bare loop on time",
              "in-process RMS [N m]", "targets met"]
    if "realtime" in doc:
        out += ["## Real time (`realtime`; min / median / max over the repetitions)", ""]
        out += table(header, rt_rows(doc["realtime"])) + [""]
        scaling = as_dict(doc["realtime"].get("actuators", {}), "'realtime.actuators'")
        if scaling:
            body = [[n, num(e.get("cpu_us_per_period")), num(e.get("fresh_ratio")),
                     num(e.get("rms_ratio")), num(e.get("bare_loop_on_time_ratio")),
                     num(e.get("faults")), num(e.get("error", ""))]
                    for n, e in ((n, as_dict(e, f"actuators {n!r}")) for n, e in scaling.items())]
            out += ["## Several actuators in one process (`realtime.actuators.<n>`)", ""]
            out += table(["N", "CPU [µs/period]", "fresh (each)", "RMS / in-process (each)",
                          "bare loop on time", "faults", "error"], body) + [""]
    for cut, block in as_dict(doc.get("cuts", {}), "'cuts'").items():
        out += [f"### Cut `{cut}` (`cuts.{cut}`)", ""] + table(header, rt_rows(block)) + [""]
    if "lockstep" in doc:
        body = []
        for wiring, modes in as_dict(doc["lockstep"], "'lockstep'").items():
            for mode, e in as_dict(modes, f"lockstep {wiring!r}").items():
                body.append([wiring, mode, num(e.get("samples_per_s"), "{:.0f}"),
                             num(e.get("arming_s")), num(e.get("rms_nm"), "{:.4f}"),
                             num(e.get("inprocess_rms_nm"), "{:.4f}")])
        out += ["## Lockstep (`lockstep`)", ""]
        out += table(["wiring", "mode", "samples/s", "arming s", "RMS [N m]",
                      "in-process RMS [N m]"], body) + [""]
    if "machine_on_time_ratio" in doc:
        out.append(f"A bare 1 kHz loop on time (`machine_on_time_ratio`): "
                   f"{num(doc['machine_on_time_ratio'], '{:.4f}')}.")
    return out


def flatten(value, prefix: str = "", depth: int = 0):
    """(dotted key, scalar) of a JSON document; long lists and deep levels summarised."""
    if isinstance(value, dict) and depth < 4:
        for k, v in value.items():
            yield from flatten(v, f"{prefix}.{k}" if prefix else str(k), depth + 1)
    elif isinstance(value, list) and (len(value) > 8 or depth >= 4
                                      or any(isinstance(v, (dict, list)) for v in value)):
        yield prefix, f"(a list of {len(value)})"
    elif isinstance(value, dict):
        yield prefix, f"(an object of {len(value)} keys)"
    elif isinstance(value, list):
        yield prefix, ", ".join(num(v) for v in value)
    else:
        yield prefix, num(value)


GENERIC_ROWS = 120


def render_interaction(doc: dict) -> list[str]:
    need(doc, "setpoint_tracking", "impedance", "transparency")
    try:
        track = [[rate, m, num(e.get("between")), num(e.get("scenario_rms_nm")),
                  num(e.get("rms_nm")), num(e.get("ratio")), num(e.get("linear_ratio"))]
                 for rate, modes in as_dict(doc["setpoint_tracking"], "setpoint_tracking").items()
                 for m, e in as_dict(modes, f"rate {rate}").items()]
        imp = [[k, m, num(e.get("apparent_nm_per_rad")), num(e.get("relative_error"))]
               for k, modes in as_dict(doc["impedance"], "impedance").items()
               for m, e in as_dict(modes, f"K {k}").items()]
        tr = [[m, f, num(e.get("rms_interaction_nm")), num(e.get("rms_person_torque_nm"))]
              for m, fs in as_dict(doc["transparency"], "transparency").items()
              for f, e in as_dict(fs, f"mode {m}").items()]
    except AttributeError as e:
        raise Malformed(f"an entry that is not an object ({e})") from None
    return (["## Setpoints against the same signal as a scenario "
             "(`setpoint_tracking.<rate_hz>.<mode>`)", ""]
            + table(["rate [Hz]", "mode", "between", "scenario RMS [N m]", "RMS [N m]",
                     "ratio", "linear ratio"], track)
            + ["", "## Impedance: apparent stiffness (`impedance.<K>.<mode>`)", ""]
            + table(["K [N m/rad]", "mode", "apparent [N m/rad]", "relative error"], imp)
            + ["", "## Transparency under a person (`transparency.<mode>.<f_hz>`)", ""]
            + table(["mode", "f [Hz]", "spring torque RMS [N m]", "person's torque RMS [N m]"],
                    tr)
            + _impedance_limits(doc))


def _impedance_limits(doc: dict) -> list[str]:
    """The impedance loop's limits and the port's energy, where the JSON has them
    (``impedance_limits``, ``shipped_limits``, ``passivity``)."""
    out = []
    try:
        if "impedance_limits" in doc:
            rows = []
            for m, plants in as_dict(doc["impedance_limits"], "impedance_limits").items():
                for plant, e in as_dict(plants, f"mode {m}").items():
                    at_zero = as_dict(e.get("damping", {}), "damping").get("0", {})
                    damping = as_dict(e.get("stable_max_damping_nm_s_per_rad", {}),
                                      "stable_max_damping_nm_s_per_rad")
                    rows.append([m, plant, num(at_zero.get("stable_max_nm_per_rad")),
                                 num(at_zero.get("passive_max_nm_per_rad")),
                                 num(damping.get("0"))])
            out += ["", "## Impedance limits of the linear loop (`impedance_limits.<mode>`)", "",
                    "The largest stable (and passive) virtual stiffness at zero virtual "
                    "damping, and the largest stable damping at zero stiffness; `sweep`: "
                    "the least over the sweep's plants.", ""]
            out += table(["mode", "plant", "stable K_v max [N m/rad]",
                          "passive K_v max [N m/rad]", "stable D_v max [N m s/rad]"], rows)
        if "shipped_limits" in doc:
            rows = [[m, plant, num(e.get("inside")), num(e.get("why"))]
                    for m, plants in as_dict(doc["shipped_limits"], "shipped_limits").items()
                    for plant, e in as_dict(plants, f"mode {m}").items()]
            out += ["", "## The shipped limits against them (`shipped_limits.<mode>`)", ""]
            out += table(["mode", "plant", "inside", "why not"], rows)
        if "passivity" in doc:
            rows = [[m, num(e.get("max_energy_out_j")), num(e.get("runs"))]
                    for m, e in as_dict(doc["passivity"], "passivity").items()]
            out += ["", "## Energy the port gives out (`passivity.<mode>.max_energy_out_j`)", ""]
            out += table(["mode", "max energy out [J]", "runs"], rows)
    except AttributeError as e:
        raise Malformed(f"an entry that is not an object ({e})") from None
    return out


def render_generic(doc) -> list[str]:
    if not isinstance(doc, (dict, list)):
        raise Malformed("not a JSON object or list")
    items = list(flatten(doc if isinstance(doc, dict) else {"[list]": doc}))
    out = ["## Keys", "", "Every scalar key (nested keys dotted); no page of its own is "
           "written for this JSON (sea_sim/sea_sim/bench/report.py, `PAGES`).", ""]
    out += table(["key", "value"], [[f"`{k}`", v] for k, v in items[:GENERIC_ROWS]])
    if len(items) > GENERIC_ROWS:
        out += ["", f"... and {len(items) - GENERIC_ROWS} more keys."]
    return out


# name -> (the command that writes results/<name>.json, title, renderer, described in)
PAGES: dict[str, tuple[str, str, Callable[[dict], list[str]], str]] = {
    "table3": ("make table3", "Table III in-process", render_table3, "reproduction.md"),
    "bench": ("make bench", "In-process speed", render_bench, "benchmarks.md"),
    "starvation": ("make starvation", "The starvation replay", render_starvation,
                   "safety.md"),
    "chaos": ("make chaos", "The fault-injection bench", render_chaos, "safety.md"),
    "stress": ("make stress", "Table III on the stress plants", render_stress,
               "reproduction.md"),
    "sweep": ("make sweep", "The robustness sweep", render_sweep, "analysis.md"),
    "bench_ros": ("make bench-ros", "The node graph, lockstep and real time",
                  render_bench_ros, "real-time.md"),
    "interaction": ("make interaction", "Setpoints, impedance and transparency, in-process",
                    render_interaction, "ros-host.md"),
    "bench_can": ("make bench-can", "The CAN driver's bench", render_generic, "can.md"),
    "bench_recording": ("make bench-recording", "The recorder's bench", render_generic,
                        "recording.md"),
    "discovery": ("make bench-discovery", "How soon a node joining the graph is matched",
                  render_generic, "real-time.md"),
    "frequency": ("make frequency", "The frequency analysis", render_generic, "analysis.md"),
    "dob_forms": ("make dob-forms", "The DOB's discretisations", render_generic,
                  "robust-loops.md"),
    "dob_transients": ("scripts/run.sh python -m sea_sim.bench.dob_transients",
                       "The DOB taken back and lost", render_generic, "safety.md"),
    "sysid": ("make sysid", "Identification on the simulator", render_generic,
              "identification.md"),
    "readings_summary": ("make readings", "The search over the readings", render_generic,
                         "reproduction.md"),
    "choices": ("scripts/run.sh python -m sea_sim.paper.choices", "The paper's open choices",
                render_generic, "reproduction.md"),
}


# -- dates and hosts -------------------------------------------------------------------
def run_date(doc, path: Path) -> tuple[str, str]:
    """(UTC date and time of the run, where it comes from)."""
    stamp = doc.get("generated_unix_s") if isinstance(doc, dict) else None
    if isinstance(stamp, (int, float)):
        source = "`generated_unix_s`"
    else:
        stamp, source = path.stat().st_mtime, "the file's modification time"
    when = dt.datetime.fromtimestamp(stamp, dt.timezone.utc)
    return when.strftime("%Y-%m-%d %H:%M UTC"), source


def recorded_host(doc) -> list[str]:
    """The host facts the JSON itself records."""
    if not isinstance(doc, dict):
        return []
    facts = []
    for key in ("cpu_count", "host_cpus", "load_average_1min", "host",
                "machine_on_time_ratio"):
        if key in doc:
            value = doc[key]
            text = (", ".join(f"{k} {num(v) if not isinstance(v, list) else num(v)}"
                              for k, v in value.items()) if isinstance(value, dict)
                    else ", ".join(num(v) for v in value) if isinstance(value, list)
                    else num(value))
            facts.append(f"`{key}`: {text}")
    return facts


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def report_host() -> str:
    try:
        load = " / ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        load = "unknown"
    return (f"{os.cpu_count()} cores, {cpu_model()}, Python {platform.python_version()}, "
            f"load average (1 / 5 / 15 min) {load}")


def page(name: str, doc, path: Path, host: str) -> str:
    command, title, render, described = PAGES.get(
        name, (None, name, render_generic, None))
    date, source = run_date(doc, path)
    body = render(doc)
    lines = [f"# {title}: `results/{name}.json`", "",
             "Generated by `make report` (`python -m sea_sim.bench.report`); do not edit by hand.",
             "",
             f"- run: {date} ({source})",
             f"- written by: `{command}`" if command else
             "- written by: (a command this report does not know)"]
    if described:
        lines.append(f"- described in: [docs/{described}](../{described})")
    recorded = recorded_host(doc)
    lines.append(f"- host, as the JSON records it: {'; '.join(recorded) if recorded else 'nothing'}")
    lines += [f"- host at the time of the report: {host}", ""]
    return "\n".join(lines + body) + "\n"


def load(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise Malformed(f"cannot read: {e}") from None
    except json.JSONDecodeError as e:
        raise Malformed(f"not JSON: {e.msg} at line {e.lineno} column {e.colno}") from None


def build(results: Path, out: Path) -> tuple[dict[str, str], list[str], list[str]]:
    """(page file name -> text, notes for the index, errors). Nothing is written."""
    pages, notes, errors = {}, [], []
    host = report_host()
    names = list(PAGES) + sorted(p.stem for p in results.glob("*.json") if p.stem not in PAGES)
    for name in names:
        path = results / f"{name}.json"
        if not path.is_file():
            if (out / f"{name}.md").is_file():
                notes.append(f"- [{name}.md]({name}.md): no `results/{name}.json` in this "
                             "run; the page is from an earlier report")
            else:
                notes.append(f"- `{name}`: no `results/{name}.json` (`{PAGES[name][0]}` "
                             "writes it): skipped")
            continue
        try:
            doc = load(path)
            if name in PAGES and PAGES[name][2] is not render_generic \
                    and not isinstance(doc, dict):
                raise Malformed("not a JSON object")
            text = page(name, doc, path, host)
        except Malformed as e:
            errors.append(f"{path}: {e}")
            continue
        except (KeyError, TypeError, AttributeError, ValueError) as e:
            errors.append(f"{path}: unexpected layout ({type(e).__name__}: {e})")
            continue
        pages[f"{name}.md"] = text
        date = run_date(doc, path)[0]
        title = PAGES[name][1] if name in PAGES else name
        notes.append(f"- [{name}.md]({name}.md): {title}, run {date}")
    return pages, notes, errors


def index(notes: list[str], results: Path) -> str:
    return "\n".join([
        "# Results: the figures of a run", "",
        "Generated by `make report` (`python -m sea_sim.bench.report`) from the `results/*.json` "
        f"of a run (here `{results}`); do not edit by hand. Each page names its JSON, the "
        "command that writes it, the run's date and the host. The reference pages "
        "(`docs/*.md`) name the command and the JSON key of a figure and point here.", "",
        *notes, "",
        f"The project's hand-kept measurement log (dated runs, before/after comparisons, "
        f"the incidents behind the safety rules): [{HISTORY}]({HISTORY}).", ""])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sea_sim.bench.report",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--results", default="results", help="folder of the run's JSON files")
    ap.add_argument("--out", default="docs/results", help="folder of the pages")
    args = ap.parse_args(argv)
    results, out = Path(args.results), Path(args.out)
    if not results.is_dir():
        print(f"report: error: {results}: no such folder (run a benchmark first, e.g. "
              "`make table3`)", file=sys.stderr)
        return 2
    pages, notes, errors = build(results, out)
    if errors:
        for line in errors:
            print(f"report: error: {line}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    for name, text in pages.items():
        (out / name).write_text(text)
    (out / INDEX).write_text(index(notes, results))
    for note in notes:
        print(note.removeprefix("- "))
    print(f"wrote {len(pages)} page(s) and {out / INDEX}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
