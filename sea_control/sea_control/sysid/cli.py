"""``sysid RECORDING``: identify J_m, B_m, K, J_l, B_l from an excitation recording.

    sysid results/sysid/identification.mcap --out results/sysid
    sysid run.mcap --params-file config/sea.yaml --outputs deflection --band 0.1 200

Writes, in ``--out`` (default: beside the recording):

- ``identified.yaml``: the five parameters as a ROS 2 parameter file to layer on
  the base file (``--params-file config/sea.yaml --params-file identified.yaml``),
  each with its 95 % confidence interval in a comment; checked by the schema
  (layered on the base) before it is written;
- ``bode.png``: the measured frequency response against the identified model,
  the first guess and the base file's model (not with ``--no-plot``);
- ``sysid.json`` (or ``--json FILE``): parameters, intervals, fit %.

The base (N, the sample time and everything not identified) is the parameter
file stored in the recording, or ``--params-file`` (files layered in order).

Exit status: 0 identified; 1 identified, but the fit failed to converge or a
parameter's 95 % interval is wider than +-``--max-ci`` (default 10 %); 2 bad
arguments, an unreadable recording or a result the schema refuses (one line on
stderr naming the file, key or argument).
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from sea_control.params import ConfigError, StackConfig, load_layered
from sea_control.recording.reader import RecordingError
from sea_control.recording.run_info import config_from_metadata
from sea_control.sysid.data import load_record
from sea_control.sysid.fit import Identification, discrete_response, identify
from sea_control.sysid.model import FREE, OUTPUTS, SYMBOLS

__all__ = ["main", "parameter_yaml", "write_bode", "summary"]

_UNITS = {"motor_inertia": "kg m^2", "motor_damping": "N m s/rad",
          "spring_stiffness": "N m/rad", "link_inertia": "kg m^2",
          "link_damping": "N m s/rad"}


def parameter_yaml(result: Identification, recording: str) -> str:
    """The identified plant as a ROS 2 parameter file layer (the five FREE keys)."""
    when = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    lines = [f"# Identified by `sysid {recording}` ({when}); deflection fit "
             f"{result.fit_percent:.2f} %.",
             "# Layer it on the base file: --params-file config/sea.yaml --params-file "
             "<this file>.",
             "# 95 % confidence intervals from the output-error fit's Jacobian (white "
             "noise assumed).",
             "/**:", "  ros__parameters:", "    plant:"]
    for name in FREE:
        value = getattr(result.params, name)
        lines.append(f"      {name}: {value:.6e}  # {SYMBOLS[name]} [{_UNITS[name]}], 95 % CI "
                     f"[{result.ci95_low[name]:.4e}, {result.ci95_high[name]:.4e}]")
    return "\n".join(lines) + "\n"


def summary(result: Identification, base: StackConfig) -> dict:
    """JSON-ready: each parameter (base, first guess, identified, 95 % CI), fit %."""
    return {
        "parameters": {n: {"base": getattr(base.plant, n),
                           "first_guess": getattr(result.initial, n),
                           "identified": getattr(result.params, n),
                           "ci95": [result.ci95_low[n], result.ci95_high[n]],
                           "rel_std": result.rel_std[n]} for n in FREE},
        "fit_percent": result.fit_percent,
        "first_guess_fit_percent": result.initial_fit_percent,
        "output_fit_percent": result.output_fit_percent,
        "noise_std": result.noise_std,
        "deflection_offset_rad": result.offset_rad,
        "samples": result.samples,
        "sample_time_s": base.sample_time_s,
        "model_evaluations": result.evaluations,
        "notes": result.messages,
    }


def write_bode(result: Identification, base: StackConfig, path: Path) -> Path:
    """Measured FRF (dots) against the identified, first-guess and base models."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dt = base.sample_time_s
    frf = result.frf
    f = np.geomspace(frf.f_hz.min(), frf.f_hz.max(), 600)
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    fig.subplots_adjust(left=0.14, right=0.97, top=0.94, bottom=0.09, hspace=0.08)
    ax_m.loglog(frf.f_hz, np.abs(frf.response), ".", color="k", label="measured (H1)")
    ax_p.semilogx(frf.f_hz, np.degrees(np.unwrap(np.angle(frf.response))), ".", color="k")
    for plant, style, label in ((result.params, "-", "identified"),
                                (result.initial, "--", "first guess (frequency domain)"),
                                (base.plant, ":", "base parameter file")):
        h = discrete_response(plant, f, dt)
        ax_m.loglog(f, np.abs(h), style, label=label)
        ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(h))), style)
    ax_m.set_ylabel("|theta_d / tau_m| [rad/(N m)]")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    ax_m.set_title(f"P_n: deflection fit {result.fit_percent:.1f} %")
    ax_m.legend(fontsize=8)
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _refuse(msg: str) -> int:
    print(f"sysid: {msg}", file=sys.stderr)
    return 2


def _base_config(record, recording: str, params_files) -> tuple[StackConfig, list[Path]]:
    """The base StackConfig and the file(s) it came from (a temporary copy of the
    recording's parameters when none is given)."""
    if params_files:
        return load_layered(params_files), list(params_files)
    try:
        cfg = config_from_metadata(record.metadata, recording)
    except ConfigError as err:
        raise ConfigError(str(err).replace("pass --config", "pass --params-file")) from None
    tmp = Path(tempfile.mkdtemp(prefix="sysid-")) / "recorded.yaml"
    tmp.write_text(record.metadata["parameters"])
    return cfg, [tmp]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="sysid", description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path, help="MCAP file of an excitation run")
    ap.add_argument("--params-file", type=Path, action="append", default=None,
                    help="base parameter file(s), layered in order (default: the one stored "
                         "in the recording)")
    ap.add_argument("--out", type=Path, default=None,
                    help="folder for identified.yaml, bode.png, sysid.json (default: the "
                         "recording's)")
    ap.add_argument("--json", type=Path, default=None, help="the summary here instead")
    ap.add_argument("--topic", default=None, help="the ActuatorState topic, if several")
    ap.add_argument("--outputs", nargs="+", default=list(OUTPUTS), choices=OUTPUTS,
                    help="measured outputs to fit (deflection is needed)")
    ap.add_argument("--band", nargs=2, type=float, default=None, metavar=("LOW", "HIGH"),
                    help="band of the frequency-domain first guess [Hz] (default: 1 / "
                         "segment to 0.4 / sample time)")
    ap.add_argument("--segment-s", type=float, default=10.0,
                    help="Welch segment of the frequency response [s]")
    ap.add_argument("--no-plot", action="store_true", help="skip bode.png")
    ap.add_argument("--max-ci", type=float, default=0.10,
                    help="exit 1 when a 95 %% interval is wider than +- this share")
    args = ap.parse_args(argv)
    if "deflection" not in args.outputs:
        return _refuse("--outputs: deflection is needed (the first guess is its frequency "
                       "response)")
    if not (math.isfinite(args.segment_s) and args.segment_s > 0):
        return _refuse(f"--segment-s: {args.segment_s} must be a positive number of seconds")
    try:
        record = load_record(args.recording, args.topic)
        base, base_files = _base_config(record, str(args.recording), args.params_file)
    except (RecordingError, ConfigError) as err:
        return _refuse(str(err))
    if record.skipped:
        last = record.first_seq + len(record.torque_nm)
        print(f"note: {args.recording}: fitting states {record.first_seq}..{last}, the "
              f"longest run of consecutive valid ones; {record.skipped} of {record.states} "
              f"left out (invalid, or apart by a gap). The model starts from rest at state "
              f"{record.first_seq}: if the actuator was moving there, the fit is worse",
              file=sys.stderr)
    dt = base.sample_time_s
    band = tuple(args.band) if args.band else (1.0 / args.segment_s, 0.4 / dt)
    if not (0 < band[0] < band[1] < 0.5 / dt):
        return _refuse(f"--band: {band[0]} .. {band[1]} Hz must be increasing, positive and "
                       f"below Nyquist ({0.5 / dt:g} Hz)")
    try:
        result = identify(record.torque_nm, {n: record.outputs[n] for n in args.outputs}, dt,
                          base.plant, band, segment_s=args.segment_s)
    except ValueError as err:
        return _refuse(f"{args.recording}: {err}")
    except ArithmeticError as err:   # a fit that ran out of range on this record
        print(f"sysid: {args.recording}: the fit failed ({type(err).__name__}: {err}); "
              "check the record's excitation and sample time", file=sys.stderr)
        return 1
    out = args.out or args.recording.parent
    out.mkdir(parents=True, exist_ok=True)
    yaml_path = out / "identified.yaml"
    text = parameter_yaml(result, str(args.recording))
    with tempfile.TemporaryDirectory() as tmp:
        candidate = Path(tmp) / "identified.yaml"
        candidate.write_text(text)
        try:
            load_layered([*base_files, candidate])
        except ConfigError as err:
            return _refuse(f"the identified parameters do not pass the schema: "
                           f"{str(err).split(': ', 1)[-1]}")
    yaml_path.write_text(text)
    report = summary(result, base) | {"recording": str(args.recording),
                                      "parameter_file": str(yaml_path),
                                      "states": record.states, "skipped_states": record.skipped,
                                      "first_fitted_state": record.first_seq}
    report["bode_png"] = None if args.no_plot else str(write_bode(result, base,
                                                                  out / "bode.png"))
    json_path = args.json or out / "sysid.json"
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(report, indent=2) + "\n")
    print(f"{'':18s} {'base':>11s} {'identified':>11s}   95 % CI")
    for n in FREE:
        p = report["parameters"][n]
        print(f"{SYMBOLS[n] + ' ' + n:18.18s} {p['base']:11.4e} {p['identified']:11.4e}   "
              f"[{p['ci95'][0]:.4e}, {p['ci95'][1]:.4e}]")
    wrote = ", ".join(str(p) for p in (yaml_path, report["bode_png"], json_path) if p)
    print(f"deflection fit {result.fit_percent:.2f} % (first guess "
          f"{result.initial_fit_percent:.2f} %); wrote {wrote}")
    wide = [n for n in FREE if not result.rel_std[n] * 1.96 <= args.max_ci]
    for note in result.messages:
        print(f"note: {note}", file=sys.stderr)
    if wide:
        print(f"sysid: 95 % interval wider than +-{args.max_ci:.0%} for "
              f"{', '.join(wide)}: excite more, longer or lower", file=sys.stderr)
    return 1 if (wide or not result.converged) else 0


if __name__ == "__main__":
    raise SystemExit(main())
