"""The impedance loop's linear verdicts (sea_control.analysis.impedance) against the
loop simulated in-process (sea_sim.bench.interaction.run: the controller's own
ControlLoop taking impedance setpoints, the SeaPlant): gains on each side of the
computed stability limit, the port's power against its Re Z, and the shipped
setpoint limits inside the nominal plant's limits."""
import math

import numpy as np
import pytest

from sea_control.analysis import impedance as imp
from sea_control.force_controller import MODES
from sea_control.impedance import Impedance
from sea_control.safety import modes_run_for
from sea_sim.analysis.impedance_limits import DAMPINGS, mode_limits, shipped_inside, sweep_plants
from sea_sim.bench.interaction import LIMIT_SAMPLES, held, port_energy, run

PULSE_NM = 0.5          # on the link, 0.10 .. 0.15 s
DURATION_S = 1.5


def _unlimited(cfg):
    """The setpoint's gain limits out of the way (the gains beyond them are the point)."""
    return cfg.with_section("safety", setpoint_max_stiffness_share=1.0,
                            setpoint_max_damping_nm_s_per_rad=1000.0)


def _late_peak_nm(cfg, mode, stiffness, damping) -> float:
    """|spring torque| at its largest over the last 0.3 s, after a link torque pulse
    at 0.1 s (the impedance about 0 rad brings a stable loop back to zero torque)."""
    law = Impedance(stiffness_nm_per_rad=stiffness, damping_nm_s_per_rad=damping)
    out = run(_unlimited(cfg), mode, DURATION_S, setpoints=held(law, DURATION_S),
              link_torque=lambda p: PULSE_NM if 0.1 <= p.time < 0.15 else 0.0)
    return float(np.max(np.abs(out["spring_torque"][out["t"] >= DURATION_S - 0.3])))


def _side(cfg, mode, stiffness, damping):
    """(linear verdict, simulated verdict): stable when the pulse has died out (below
    1e-3 N m), unstable when an oscillation of more than twice the pulse remains;
    anything between is neither and fails the comparison."""
    linear = imp.judge(cfg, mode, stiffness, damping, check_port=False).stable
    peak = _late_peak_nm(cfg, mode, stiffness, damping)
    simulated = True if peak < 1e-3 else (False if peak > 2 * PULSE_NM else None)
    return linear, simulated


@pytest.mark.parametrize("mode", ["ff_pid_dob", "mpc_dob"])
def test_stiffness_on_each_side_of_the_limit_simulates_as_the_analysis_says(cfg, mode):
    dv = 1.0
    k = imp.stiffness_limit(cfg, mode, dv, passive=False)
    assert k is not None and 0.0 < k < 2.0 * cfg.plant.spring_stiffness
    assert _side(cfg, mode, 0.7 * k, dv) == (True, True)
    assert _side(cfg, mode, 1.4 * k, dv) == (False, False)


def test_damping_on_each_side_of_the_limit_simulates_as_the_analysis_says(cfg):
    mode = "mpc_dob"
    d = imp.damping_limit(cfg, mode, 0.0)
    assert d is not None and d > 0.0
    assert _side(cfg, mode, 0.0, 0.7 * d) == (True, True)
    assert _side(cfg, mode, 0.0, 1.4 * d) == (False, False)


@pytest.mark.parametrize("mode, f_hz", [("ff_pid_dob", 52.0), ("ff_pid_dob", 5.0),
                                         ("mpc_dob", 51.0), ("ff_pid", 52.0)])
def test_the_ports_simulated_power_is_its_linear_real_part(cfg, mode, f_hz):
    # a torque A sin(w t) held over each period: mean power 0.5 A^2 Re(1 / Z)
    amplitude, w = 0.5, 2.0 * math.pi * f_hz
    z = imp.impedance_loop(cfg, mode, 0.0, 0.0).impedance([f_hz])[0]
    out = run(cfg, mode, 2.0, setpoints=held(Impedance.transparent(), 2.0),
              link_torque=lambda p: amplitude * math.sin(w * p.time))
    work = out["link_torque"] * np.diff(np.concatenate([[0.0], out["link_angle"]]))
    cycles = math.floor(f_hz)                      # the last second, whole cycles
    keep = out["t"] >= 2.0 - cycles / f_hz
    power = work[keep].sum() / (cycles / f_hz)
    assert power == pytest.approx(0.5 * amplitude ** 2 * (1.0 / z).real, rel=0.02)


def test_a_port_the_analysis_calls_active_gives_energy_to_a_vibration(cfg):
    # a 2 mrad vibration at 50 Hz through the person's stiffness: the DOB mode's port
    # (Re Z < 0 there) gives energy out, the one without the DOB (Re Z > 0) does not
    for mode, active in (("ff_pid_dob", True), ("ff_pid", False)):
        re = imp.impedance_loop(cfg, mode, 0.0, 1.0).impedance([50.0]).real[0]
        e = port_energy(cfg, mode, 0.0, 1.0, 50.0, duration_s=1.0, amplitude_rad=0.002)
        assert (re < 0) == active and (e["energy_out_j"] > 1e-3) == active, (mode, re, e)


def test_the_shipped_setpoint_limits_are_inside_the_nominal_plants(cfg):
    dampings = sorted(set(DAMPINGS) | {cfg.safety.setpoint_max_damping_nm_s_per_rad})
    limits = {m: mode_limits(cfg, m, dampings, []) for m in MODES}
    for mode in MODES:
        verdict = shipped_inside(cfg, limits, modes_run_for(mode, cfg.safety.timing_fallback_mode),
                                 "nominal")
        assert verdict["inside"], verdict["why"]
    # and a stiffness limit above ff_pid_dob's (about 0.14 K) is not (the check can fail)
    stiff = cfg.with_section("safety", setpoint_max_stiffness_share=0.3)
    limits = {m: mode_limits(stiff, m, dampings, []) for m in ("ff_pid_dob", "ff_pid")}
    assert not shipped_inside(stiff, limits, ("ff_pid_dob", "ff_pid"), "nominal")["inside"]


def test_the_shipped_setpoint_limits_are_inside_the_sweeps_plants(cfg):
    # a gain the schema accepts must be stable on every plant the robustness sweep
    # allows (config/sweep.yaml, the plants make interaction judges), in every mode
    # and every mode it may fall back to
    dampings = sorted(set(DAMPINGS) | {cfg.safety.setpoint_max_damping_nm_s_per_rad})
    plants = sweep_plants(LIMIT_SAMPLES)
    limits = {m: mode_limits(cfg, m, dampings, plants) for m in MODES}
    for mode in MODES:
        verdict = shipped_inside(cfg, limits, modes_run_for(mode, cfg.safety.timing_fallback_mode),
                                 "sweep")
        assert verdict["inside"], verdict["why"]
    # a box inside the nominal limits only (0.12 K, 10 N m s/rad) is not inside these
    nominal_only = cfg.with_section("safety", setpoint_max_stiffness_share=0.12,
                                    setpoint_max_damping_nm_s_per_rad=10.0)
    limits = {"ff_pid_dob": mode_limits(nominal_only, "ff_pid_dob", (0.0,), plants)}
    assert not shipped_inside(nominal_only, limits, ("ff_pid_dob",), "sweep")["inside"]
