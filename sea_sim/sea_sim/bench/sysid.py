"""``make sysid``: identification end to end on the simulator, with a perturbed plant.

1. The simulated module's plant differs from config/sea.yaml (the "data sheet"):
   J_l x 1.3, B_l x 0.7, K x 0.9, J_m x 1.1, white noise on the deflection its
   encoder reports, no gravity load on the link (the identification is run with
   the link unloaded; the linear model has no gravity).
2. The excitation (config/scenarios/excitation_multisine.yaml, open loop on the
   motor torque) goes through the robot's CAN driver core (its command watchdog,
   arming and spring-torque envelope: sea_control.safety), the DBC codec (its
   quantisation) and the python-can virtual bus to the simulated module, in
   lockstep: the robot's excitation loop (sea_control.sysid.excite) with the
   module answering every command. The states are recorded as MCAP.
3. ``sysid`` (sea_control.sysid.cli) identifies the recording and writes the
   parameter file.
4. MPC+DOB runs a Table III scenario on the perturbed plant (same deflection
   noise) with the identified model and with the true model as nominal plant.

    python -m sea_sim.bench.sysid [--excitation multisine] [--scenario 1] [--noise 2e-5]
    python -m sea_sim.bench.sysid --inprocess --velocity-noise 0.43 0.014 --out results/x

Writes results/sysid.json (keys: docs/identification.md) and results/sysid/
(identification.mcap, identified.yaml, bode.png, report.json).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from sea_control.params import ConfigError, StackConfig, config_dir, load_layered, \
    load_stack_config
from sea_control.scenario import load_scenario_param
from sea_control.scoring import rms_tracking_error
from sea_control.sysid import cli
from sea_control.sysid.excitation import Excitation, excitation_path, load_excitation
from sea_control.sysid.excite import excitation_metadata, excite, write_recording
from sea_control.sysid.model import FREE
from sea_sim.analysis.perturbed import Perturbation, run
from sea_sim.sim.can_lockstep import virtual_pair
from sea_sim.sim.plant import PlantState, SeaPlant

__all__ = ["TRUE_SCALES", "NoisyEncoderPlant", "true_plant", "record_excitation", "main"]

# the perturbed plant of the experiment: true value / config/sea.yaml value
TRUE_SCALES = {"link_inertia": 1.3, "link_damping": 0.7, "spring_stiffness": 0.9,
               "motor_inertia": 1.1, "motor_damping": 1.0}


class NoisyEncoderPlant(SeaPlant):
    """A SeaPlant whose reported deflection carries white noise (std ``noise_std_rad``),
    and its velocities ``velocity_noise_std`` (motor, link) [rad/s]: what the
    module's encoders send. The dynamics see the true values."""

    def __init__(self, *args, noise_std_rad: float = 0.0,
                 velocity_noise_std: tuple[float, float] = (0.0, 0.0), seed: int = 0,
                 **kwargs):
        super().__init__(*args, **kwargs)
        self.noise_std_rad = noise_std_rad
        self.velocity_noise_std = velocity_noise_std
        self._rng = np.random.default_rng(seed)

    def state(self) -> PlantState:
        s = super().state()
        if self.noise_std_rad > 0.0:
            d = s.deflection + float(self._rng.normal(0.0, self.noise_std_rad))
            s = dataclasses.replace(s, deflection=d, spring_torque=self.params.spring_stiffness * d)
        wm, wl = self.velocity_noise_std
        if wm > 0.0 or wl > 0.0:
            s = dataclasses.replace(
                s, motor_velocity=s.motor_velocity + float(self._rng.normal(0.0, wm)),
                link_velocity=s.link_velocity + float(self._rng.normal(0.0, wl)))
        return s


def true_plant(cfg: StackConfig):
    """The perturbed plant's parameters (``TRUE_SCALES`` times ``cfg.plant``)."""
    return dataclasses.replace(cfg.plant, **{n: getattr(cfg.plant, n) * s
                                             for n, s in TRUE_SCALES.items()})


def _run_over_can(cfg: StackConfig, plant: SeaPlant, torque: np.ndarray) -> list:
    """The torques open loop through driver + virtual bus + module in lockstep (the
    robot's loop, ``sea_control.sysid.excite.excite``); the driver's StateRecords."""
    driver, module, clock = virtual_pair(cfg)
    module.plant = plant
    dt = cfg.sample_time_s
    try:
        module.boot()
        return excite(driver, torque, before=lambda k: setattr(clock, "t", k * dt),
                      after=lambda k: module.process_pending(), timeout_s=1.0)
    finally:
        driver.close()
        module.bus.shutdown()


def _run_inprocess(plant: SeaPlant, torque: np.ndarray) -> list:
    """The torques straight into the plant (no bus, no quantisation): one
    StateRecord-like row per sample, for tests."""
    rows = []
    for k in range(len(torque) + 1):
        s = plant.state()
        rows.append(SimpleNamespace(
            seq=k, run_id=1, deflection=s.deflection, spring_torque=s.spring_torque,
            motor_angle=s.motor_angle, motor_velocity=s.motor_velocity,
            link_angle=s.link_angle, link_velocity=s.link_velocity,
            applied_motor_torque=plant.applied_torque, answered_command_seq=max(k - 1, 0),
            valid=True, status=0))
        if k < len(torque):
            plant.step(float(torque[k]))
    return rows


def record_excitation(cfg: StackConfig, excitation: Excitation, path: Path,
                      noise_std_rad: float, seed: int = 0, over_can: bool = True,
                      plant_params=None, parameters_file: Path | None = None,
                      velocity_noise_std: tuple[float, float] = (0.0, 0.0)) -> dict:
    """Run ``excitation`` open loop on the perturbed, noisy plant (``plant_params``,
    default ``true_plant(cfg)``; no gravity) and record states and commands to
    ``path``; returns counts. ``over_can``: through driver + bus + module (the
    safety rules and the DBC's quantisation), else straight into the plant. The
    recording stores ``parameters_file`` (default config/sea.yaml): what the robot
    believes, the base of the identification."""
    dt = cfg.sample_time_s
    torque = excitation.samples(dt)
    plant = NoisyEncoderPlant(plant_params or true_plant(cfg), dt, False,
                              simulator=cfg.simulator, noise_std_rad=noise_std_rad,
                              velocity_noise_std=velocity_noise_std, seed=seed)
    t0 = time.perf_counter()
    records = _run_over_can(cfg, plant, torque) if over_can else _run_inprocess(plant, torque)
    wall = time.perf_counter() - t0
    meta = excitation_metadata(excitation, parameters_file or config_dir() / "sea.yaml",
                               "sea_sim.bench.sysid")
    write_recording(path, records, torque, cfg, meta)
    return {"states": len(records), "invalid_states": sum(not r.valid for r in records),
            "wall_s": round(wall, 2),
            "max_abs_spring_torque_nm": float(max(abs(r.spring_torque) for r in records))}


def control_rms(cfg_model: StackConfig, cfg: StackConfig, scenario, noise_std_rad: float,
                seed: int) -> float:
    """RMS [N m] of MPC+DOB with ``cfg_model.plant`` as nominal plant on the
    perturbed plant (the true spring torque K_true theta_d is scored)."""
    truth = true_plant(cfg)
    scales = {f"{n}_scale": getattr(truth, n) / getattr(cfg_model.plant, n) for n in FREE}
    pert = Perturbation(**scales, deflection_noise_std_rad=noise_std_rad, noise_seed=seed)
    r = run(cfg_model, scenario, "mpc_dob", pert, record=True)
    # run() scores K_model theta_d; the physical force is K_true theta_d
    force = r.spring_torque * (truth.spring_stiffness / cfg_model.plant.spring_stiffness)
    return rms_tracking_error(r.reference_torque, force)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--excitation", default="multisine",
                    help="config/scenarios/excitation_<name>.yaml, or a YAML path")
    ap.add_argument("--scenario", default="1", help="Table III row for the control comparison")
    ap.add_argument("--noise", type=float, default=2e-5,
                    help="deflection encoder noise, standard deviation [rad]")
    ap.add_argument("--velocity-noise", type=float, nargs=2, default=(0.0, 0.0),
                    metavar=("MOTOR", "LINK"),
                    help="white noise on the reported motor and link velocities, standard "
                         "deviations [rad/s] (default: none, only the DBC's quantisation)")
    ap.add_argument("--inprocess", action="store_true",
                    help="the excitation straight into the plant: no driver, bus or "
                         "quantisation (faster)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("results"))
    given = list(sys.argv[1:] if argv is None else argv)
    args = ap.parse_args(given)
    if not (args.noise >= 0 and all(v >= 0 for v in args.velocity_noise)):
        print("sysid_bench: --noise and --velocity-noise must be >= 0", file=sys.stderr)
        return 2
    try:
        cfg = load_stack_config()
        excitation = load_excitation(excitation_path(args.excitation))
        excitation.check_sample_time(cfg.sample_time_s)
        scenario = load_scenario_param(args.scenario)
    except ConfigError as err:
        print(f"sysid_bench: {err}", file=sys.stderr)
        return 2
    folder = args.out / "sysid"
    folder.mkdir(parents=True, exist_ok=True)
    mcap = folder / "identification.mcap"
    t0 = time.perf_counter()
    rec_info = record_excitation(cfg, excitation, mcap, args.noise, args.seed,
                                 over_can=not args.inprocess,
                                 velocity_noise_std=tuple(args.velocity_noise))
    t1 = time.perf_counter()
    cmd = [str(mcap), "--out", str(folder), "--json", str(folder / "report.json"),
           "--band", str(excitation.f_min_hz), str(excitation.f_max_hz)]
    status = cli.main(cmd)
    t2 = time.perf_counter()
    if status == 2:
        return 2
    report = json.loads((folder / "report.json").read_text())
    cfg_id = load_layered([config_dir() / "sea.yaml", folder / "identified.yaml"])
    truth = true_plant(cfg)
    cfg_true = cfg.with_section("plant", **{n: getattr(truth, n) for n in FREE})
    rms_id = control_rms(cfg_id, cfg, scenario, args.noise, args.seed)
    rms_true = control_rms(cfg_true, cfg, scenario, args.noise, args.seed)
    rms_base = control_rms(cfg, cfg, scenario, args.noise, args.seed)
    t3 = time.perf_counter()
    params = {n: {"true": getattr(truth, n), "identified": getattr(cfg_id.plant, n),
                  "rel_error": getattr(cfg_id.plant, n) / getattr(truth, n) - 1.0,
                  "ci95": report["parameters"][n]["ci95"],
                  "first_guess": report["parameters"][n]["first_guess"],
                  "data_sheet": getattr(cfg.plant, n)} for n in FREE}
    out = {
        "parameters": params,
        "fit_percent": report["fit_percent"],
        "rms_with_identified_nm": rms_id,
        "rms_with_true_nm": rms_true,
        "rms_with_data_sheet_nm": rms_base,
        "rms_ratio_identified_to_true": rms_id / rms_true,
        "targets": {"max_abs_rel_error": max(abs(p["rel_error"]) for p in params.values()),
                    "every_parameter_within_3_percent":
                        all(abs(p["rel_error"]) <= 0.03 for p in params.values()),
                    "rms_within_5_percent_of_true": abs(rms_id / rms_true - 1.0) <= 0.05},
        "setup": {"excitation": str(excitation_path(args.excitation)),
                  "signal": excitation.signal, "amplitude_nm": excitation.amplitude_nm,
                  "band_hz": [excitation.f_min_hz, excitation.f_max_hz],
                  "duration_s": excitation.duration_s,
                  "deflection_noise_std_rad": args.noise,
                  "velocity_noise_std_rad_s": {"motor": args.velocity_noise[0],
                                               "link": args.velocity_noise[1]},
                  "seed": args.seed,
                  "true_scales": TRUE_SCALES, "control_scenario": scenario.name,
                  "control_mode": "mpc_dob",
                  "path": "in-process plant" if args.inprocess
                  else "CAN driver core + DBC + virtual bus",
                  "outputs_fitted": list(report["output_fit_percent"]),
                  "output_fit_percent": report["output_fit_percent"]},
        "recording": rec_info | {"file": str(mcap)},
        "sysid_exit_status": status,
        "wall_s": {"excitation_run": round(t1 - t0, 1), "sysid": round(t2 - t1, 1),
                   "control_runs": round(t3 - t2, 1)},
        "command": " ".join(["scripts/run.sh python -m sea_sim.bench.sysid", *given]).strip()
        + ("" if given else "  (make sysid)"),
    }
    (args.out / "sysid.json").write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({k: out[k] for k in ("fit_percent", "rms_with_identified_nm",
                                          "rms_with_true_nm", "targets")}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
