"""Frequency analysis of each mode's linear loop: bandwidth, |S|, margins, delay.

    python -m sea_sim.analysis.frequency                    # paper modes, results/
    python -m sea_sim.analysis.frequency --modes mpc_dob --set dob.q1_cutoff_hz=80

For each mode the loop of ``linearize.build_loop`` (the core's own filters, PID
gains, and the MPC's unconstrained law with its Kalman filter, around the
nominal plant, gravity off) is evaluated with and without one extra sample of
command delay. Writes ``<out>/frequency.json`` and the Bode plots
``<out>/frequency_bode.png`` (tracking, sensitivity, disturbance) and
``<out>/frequency_loop.png`` (loop gain).

Definitions (frequencies in Hz, z = exp(j 2 pi f T_s)):

- tracking bandwidth: lowest f where |T| = |force / force_ref| falls 3 dB below
  its low-frequency value;
- sensitivity S = 1 / (1 + L), L the loop gain at the plant input (see
  ``linearize``); its peak is the inverse of the distance of L to -1;
- gain, gain-reduction, phase and delay margins: ``sea_control.analysis.margins``
  (its docstring defines them; a periodic loop's too);
- disturbance-to-force: spring torque per N m of link (D_l) or spring (D_s)
  disturbance.

An MPC that solves every n > 1 control periods (``mpc.sample_time_s``) makes
the loop periodic, not time-invariant (``linearize.ClosedLoop.periods``). Its
responses are then the 0th harmonic (a sine in, the same frequency out) and |S|
is the lifted loop's largest singular value.

The loops (``sea_control.analysis.linearize``) and the margins live in the
controller's package: its stability gate refuses run-time changes with them.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from sea_control.analysis.linearize import ClosedLoop, build_loop, law_blocks
from sea_control.analysis.margins import db as _db
from sea_control.analysis.margins import frequency_grid, margins, periodic_margins
from sea_control.force_controller import PAPER_MODES, check_mode
from sea_control.params import StackConfig, load_stack_config
from sea_control.scenario import Scenario, Signal
from sea_sim.analysis.perturbed import Chirp, run
from sea_sim.paper.table3 import apply_overrides

__all__ = ["frequency_grid", "tracking_bandwidth_hz", "margins", "periodic_margins",
           "robustness_metrics",
           "loop_metrics", "analyse",
           "chirp_estimate", "main"]

DISTURBANCE_PROBE_HZ = 1.0  # the scenarios' sine disturbance frequency


def tracking_bandwidth_hz(loop: ClosedLoop, grid: np.ndarray) -> float | None:
    """Lowest frequency where |T| drops 3 dB below |T| at DC (None: not up to Nyquist).

    A loop whose only integral action is very slow (PID alone, ki = 0.1) falls
    below the level under the grid's first point: searched from 0 then."""
    level = abs(loop.tracking([0.0])[0]) / math.sqrt(2.0)
    fun = lambda f: abs(loop.tracking([f])[0]) - level  # noqa: E731
    values = np.abs(loop.tracking(grid)) - level
    below = np.nonzero(values < 0)[0]
    if below.size == 0:
        return None
    i = below[0]
    lo = grid[i - 1] if i > 0 else 0.0
    return float(brentq(fun, lo, grid[i], xtol=1e-12, rtol=1e-10))


def _rounded(d: dict) -> dict:
    return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in d.items()}


def robustness_metrics(loop: ClosedLoop, grid: np.ndarray) -> dict:
    """Closed-loop stability, |S| peak and the margins (what the tuner constrains)."""
    s = _db(loop.sensitivity_gain(grid))
    i_s = int(np.argmax(s))
    out = {"stable": loop.is_stable(), "spectral_radius": loop.closed.spectral_radius(),
           "sensitivity_peak_db": float(s[i_s]), "sensitivity_peak_hz": float(grid[i_s])}
    out.update(margins(loop, grid))
    return _rounded(out)


def loop_metrics(loop: ClosedLoop, grid: np.ndarray) -> dict:
    """Every number of the analysis for one loop (JSON-ready floats, None, bools)."""
    t = _db(loop.tracking(grid))
    dl, ds = (np.abs(loop.disturbance_to_force(grid, w)) for w in ("d_l", "d_s"))
    probe = np.array([DISTURBANCE_PROBE_HZ])
    i_dl = int(np.argmax(dl))
    out = {"tracking_bandwidth_hz": tracking_bandwidth_hz(loop, grid),
           "tracking_peak_db": float(t.max()),
           "link_disturbance_to_force_at_1hz": float(abs(loop.disturbance_to_force(probe)[0])),
           "link_disturbance_to_force_peak": float(dl[i_dl]),
           "link_disturbance_to_force_peak_hz": float(grid[i_dl]),
           "spring_disturbance_to_force_at_1hz":
               float(abs(loop.disturbance_to_force(probe, "d_s")[0])),
           "spring_disturbance_to_force_peak": float(ds.max())}
    return robustness_metrics(loop, grid) | _rounded(out)


def analyse(cfg: StackConfig, modes, grid: np.ndarray | None = None) -> dict:
    """{mode: {"no_extra_delay": metrics, "one_sample_delay": metrics, "delay_effect"}}."""
    grid = frequency_grid(cfg.sample_time_s) if grid is None else grid
    out = {}
    for mode in modes:
        law = law_blocks(cfg, mode)
        m0 = loop_metrics(build_loop(cfg, mode, law=law), grid)
        m1 = loop_metrics(build_loop(cfg, mode, extra_delay=1, law=law), grid)

        def change(key):
            a, b = m0[key], m1[key]
            return None if a is None or b is None else round(b - a, 6)
        out[mode] = {"no_extra_delay": m0, "one_sample_delay": m1,
                     "delay_effect": {k: change(k) for k in (
                         "tracking_bandwidth_hz", "sensitivity_peak_db", "phase_margin_deg",
                         "gain_margin_db")}}
    return out


def chirp_estimate(cfg: StackConfig, mode: str, amplitude_nm: float = 1.0, f0_hz: float = 0.5,
                   f1_hz: float = 100.0, sweep_s: float = 2.0, tail_s: float = 2.0):
    """The tracking response measured with a chirp through the core.

    The chirp drives SeaPlant + ForceController + DisturbanceObserver (gravity
    off, no disturbance, ``perturbed.run``); from rest and with a tail long
    enough for the response to die out, the DFT ratio Y/R of the whole record is
    the system's response at each bin (circular = linear convolution), without
    any windowing assumption.

    A lead-in of zeros longer than the MPC horizon keeps the reference preview
    (if on) inside the record.

    Returns (f_hz, T_measured, T_predicted) over the bins inside [f0, f1].
    """
    none = Signal("none")
    lead_s = 2 * cfg.mpc.prediction_horizon * cfg.sample_time_s
    scenario = Scenario(name="chirp", description="chirp", duration_s=lead_s + sweep_s + tail_s,
                        reference=Chirp(amplitude_nm, f0_hz, f1_hz, sweep_s, lead_s),
                        link_disturbance=none, spring_disturbance=none, gravity=False,
                        link_inertia_scale=1.0, link_damping_scale=1.0)
    res = run(cfg, scenario, mode, record=True)
    dt = cfg.sample_time_s
    f = np.fft.rfftfreq(len(res.reference_torque), dt)
    ratio = np.fft.rfft(res.spring_torque) / np.fft.rfft(res.reference_torque)
    keep = (f >= f0_hz) & (f <= f1_hz)
    return f[keep], ratio[keep], build_loop(cfg, mode).tracking(f[keep])


def plot(cfg: StackConfig, modes, out: Path, grid: np.ndarray) -> list[Path]:
    """Bode plots: tracking (magnitude, phase), |S|, |D_l -> force|; and the loop gain."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    laws = {m: law_blocks(cfg, m) for m in modes}
    loops = {m: (build_loop(cfg, m, law=law), build_loop(cfg, m, extra_delay=1, law=law))
             for m, law in laws.items()}
    colors = dict(zip(modes, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    fig, axes = plt.subplots(4, 1, figsize=(9, 11), sharex=True)
    for m, pair in loops.items():
        for loop, style, tag in zip(pair, ("-", "--"), ("", " +1 sample")):
            kw = dict(color=colors[m], ls=style, lw=1.1, label=f"{m}{tag}")
            tr = loop.tracking(grid)
            axes[0].semilogx(grid, _db(tr), **kw)
            # the exact Nyquist point is real: its phase is 0 or 180, not continuous
            axes[1].semilogx(grid[:-1], np.degrees(np.unwrap(np.angle(tr[:-1]))), **kw)
            axes[2].semilogx(grid, _db(loop.sensitivity_gain(grid)), **kw)
            axes[3].semilogx(grid, _db(loop.disturbance_to_force(grid)), **kw)
    labels = ["|T| force/force_ref [dB]", "phase T [deg]", "|S| [dB]", "|D_l -> force| [dB]"]
    for ax, label in zip(axes, labels):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
        ax.axvline(65.6, color="grey", lw=0.8, ls=":")
    axes[0].set_ylim(-40, 10)
    axes[0].legend(fontsize=7, ncol=2)
    axes[0].set_title("Closed loop, nominal plant (dotted: 65.6 Hz resonance)")
    axes[-1].set_xlabel("frequency [Hz]")
    fig.tight_layout()
    paths = [out / "frequency_bode.png"]
    fig.savefig(paths[0], dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for m, pair in loops.items():
        for loop, style, tag in zip(pair, ("-", "--"), ("", " +1 sample")):
            lg = loop.loop_gain(grid)
            kw = dict(color=colors[m], ls=style, lw=1.1, label=f"{m}{tag}")
            axes[0].semilogx(grid, _db(lg), **kw)
            axes[1].semilogx(grid, np.degrees(np.angle(lg)), **kw)
    axes[0].axhline(0, color="k", lw=0.8)
    axes[1].axhline(-180, color="k", lw=0.8)
    axes[1].axhline(180, color="k", lw=0.8)
    axes[0].set_ylabel("|L| [dB]")
    axes[1].set_ylabel("phase L [deg]")
    axes[0].set_title("Loop gain at the plant input")
    axes[0].legend(fontsize=7, ncol=2)
    axes[-1].set_xlabel("frequency [Hz]")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    paths.append(out / "frequency_loop.png")
    fig.savefig(paths[1], dpi=110)
    plt.close(fig)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", nargs="*", default=list(PAPER_MODES))
    ap.add_argument("--config", default=None, help="stack parameter file (default config/sea.yaml)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a parameter (repeatable)")
    ap.add_argument("--out", default="results")
    ap.add_argument("--no-plots", action="store_true")
    args = ap.parse_args(argv)
    try:
        cfg = apply_overrides(load_stack_config(args.config), args.set)
        for m in args.modes:
            check_mode(m)
    except ValueError as err:  # ConfigError too
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    grid = frequency_grid(cfg.sample_time_s)
    result = analyse(cfg, args.modes, grid)
    doc = {"modes": result,
           "grid": {"f_min_hz": float(grid[0]), "f_max_hz": float(grid[-1]),
                    "points": int(grid.size)},
           "config": {"sample_time_s": cfg.sample_time_s, "source": cfg.source,
                      "overrides": args.set, "dob": dataclasses.asdict(cfg.dob),
                      "ff_pid": dataclasses.asdict(cfg.ff_pid),
                      "mpc": dataclasses.asdict(cfg.mpc)}}
    (out / "frequency.json").write_text(json.dumps(doc, indent=2))
    head = (f"{'mode':>11} {'delay':>5} {'stable':>6} {'BW Hz':>7} {'|S|pk dB':>8} "
            f"{'GM dB':>7} {'PM deg':>7} {'fc Hz':>7} {'DM smp':>7} {'Dl@1Hz':>8}")
    print(head)

    def fmt(v, w, p):
        return f"{v:{w}.{p}f}" if isinstance(v, (int, float)) else f"{'-':>{w}}"
    for mode, r in result.items():
        for tag, key in (("0", "no_extra_delay"), ("+1", "one_sample_delay")):
            m = r[key]
            print(f"{mode:>11} {tag:>5} {str(m['stable']):>6} "
                  f"{fmt(m['tracking_bandwidth_hz'], 7, 1)} {fmt(m['sensitivity_peak_db'], 8, 2)} "
                  f"{fmt(m['gain_margin_db'], 7, 2)} {fmt(m['phase_margin_deg'], 7, 1)} "
                  f"{fmt(m['gain_crossover_hz'], 7, 1)} {fmt(m['delay_margin_samples'], 7, 2)} "
                  f"{fmt(m['link_disturbance_to_force_at_1hz'], 8, 4)}")
    print(f"wrote {out / 'frequency.json'}")
    if not args.no_plots:
        print("plots: " + ", ".join(str(p) for p in plot(cfg, args.modes, out, grid)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
