"""The DOB's discretisations (dob.form): what each computes, checked independently
of the code that computes it, and the linear loop of each against a simulation."""
import dataclasses

import numpy as np
import pytest

from sea_control.discrete_filter import DiscreteFilter, tustin
from sea_control.dob import DisturbanceObserver
from sea_control.filters import butterworth2
from sea_control.force_controller import ForceController
from sea_control.nominal_model import NominalPlant
from sea_sim.analysis import frequency
from sea_control.analysis.linearize import build_loop
from sea_sim.sim.plant import SeaPlant


# a plant fast against the sample time: its ZOH zeros are a complex pair
FAST_PLANT = dict(motor_inertia=1e-7, motor_damping=1e-9, spring_stiffness=1e6, gear_ratio=1.0,
                  link_inertia=1e-5, link_damping=5.0)


@pytest.mark.parametrize("changes", [{}, FAST_PLANT], ids=["paper", "fast"])
def test_zoh_form_recovers_q_d_times_the_disturbance_exactly_on_the_nominal_plant(cfg, changes):
    """On the ZOH nominal plant theta_d = P_zoh (tau + d), d_hat[k] = (Q_d d)[k] with
    Q_d strictly proper: the estimate at k needs d up to k-1 only, whatever tau is."""
    plant = dataclasses.replace(cfg.plant, **changes)
    nominal, dt = NominalPlant.from_params(plant), cfg.sample_time_s
    a, b, c, _ = nominal.discrete_state_space(dt)
    dob = DisturbanceObserver(nominal, cfg.dob.q1_cutoff_hz, dt, "zoh_previous_torque")
    q_d = dob.q1_filter
    assert q_d.feedthrough == 0.0 and dob.torque_feedthrough == 0.0
    assert q_d.dc_gain == pytest.approx(1.0, rel=1e-12)
    reference = DiscreteFilter(q_d.b, q_d.a, dt)
    rng = np.random.default_rng(7)
    tau, dist = rng.normal(size=600), np.sin(0.05 * np.arange(600)) + 0.3
    x, tau_prev, err = np.zeros((3, 1)), 0.0, []
    for k in range(600):
        d_hat = dob.step(float((c @ x)[0, 0]), tau_prev)
        err.append(d_hat - reference.peek())
        reference.step(dist[k])
        x = a @ x + b * (tau[k] + dist[k])
        tau_prev = tau[k]
    assert np.abs(err).max() < 1e-8 * np.abs(dist).max()
    # the Tustin form on the previous torque is not exact: the check can fail
    other = DisturbanceObserver(nominal, cfg.dob.q1_cutoff_hz, dt, "previous_torque")
    x, tau_prev, reference, err = np.zeros((3, 1)), 0.0, DiscreteFilter(q_d.b, q_d.a, dt), []
    for k in range(600):
        err.append(other.step(float((c @ x)[0, 0]), tau_prev) - reference.peek())
        reference.step(dist[k])
        x = a @ x + b * (tau[k] + dist[k])
        tau_prev = tau[k]
    assert np.abs(err).max() > 1e-3


def test_current_torque_form_solves_the_algebraic_loop_exactly(cfg, scenario):
    """The controller closes d_hat[k] = F theta_d[k] - Q1 tau[k] with tau[k] =
    sat(u_c[k] - d_hat[k]): checked against Q1 and F of its own (Tustin of the
    continuous design) fed the torque of the same sample."""
    # a motor limit the square's edges reach (1.8 N m at 10 N m of spring torque)
    cfg = cfg.with_section("dob", form="current_torque").with_section("plant",
                                                                      motor_torque_limit=1.0)
    dt, k_spring, nominal = cfg.sample_time_s, cfg.plant.spring_stiffness, \
        NominalPlant.from_params(cfg.plant)
    q_num, q_den = butterworth2(cfg.dob.q1_cutoff_hz)
    q1 = tustin(q_num, q_den, dt)
    inverse = tustin(np.polymul(q_num, nominal.den), np.polymul(q_den, nominal.num), dt)
    sc = scenario("1")
    plant, ctrl = SeaPlant(cfg.plant, dt, gravity_on=False, simulator=cfg.simulator), \
        ForceController(cfg, "ff_pid_dob")
    dob = DisturbanceObserver.from_params(ctrl.nominal, cfg.dob, dt)
    assert ctrl.torque_feedthrough == dob.torque_feedthrough == q1.feedthrough > 0.05
    worst, worst_sum, saturated = 0.0, 0.0, 0
    for k in range(800):
        y = plant.deflection
        out = ctrl.step(sc.reference(k * dt) / k_spring, y, dob.step(y, plant.applied_torque))
        d_hat = inverse.step(y) - q1.step(out.motor_torque)
        worst = max(worst, abs(out.disturbance_compensation - d_hat))
        if not out.saturated:
            worst_sum = max(worst_sum, abs(out.controller_output - d_hat - out.motor_torque))
        saturated += out.saturated
        plant.step(out.motor_torque, sc.spring_disturbance, sc.link_disturbance)
    assert worst < 1e-9 and worst_sum < 1e-9
    assert saturated > 0  # the square's edges: the limit case is covered too


@pytest.mark.parametrize("form, mode", [("current_torque", "ff_pid_dob"),
                                        ("zoh_previous_torque", "ff_pid_dob"),
                                        ("current_torque", "mpc_dob")])
def test_the_linear_loop_of_each_form_matches_a_chirp(cfg, form, mode):
    """As test_analysis' chirp check, for the forms other than previous_torque (the
    one that test covers); the previous_torque model must not match."""
    # the MPC at the control period: a time-invariant loop (as test_analysis' check)
    cfg = cfg.with_section("dob", form=form).with_section("mpc", sample_time_s=cfg.sample_time_s)
    f, measured, predicted = frequency.chirp_estimate(cfg, mode, 1.0, sweep_s=0.5, tail_s=0.6)
    band = (f >= 2.0) & (f <= 60.0)
    assert band.sum() > 50
    assert (np.abs(measured[band] - predicted[band]) / np.abs(predicted[band])).max() < 1e-3
    other = build_loop(cfg.with_section("dob", form="previous_torque"), mode).tracking(f[band])
    assert (np.abs(measured[band] - other) / np.abs(other)).max() > 1e-2


def test_zoh_form_refuses_a_plant_it_cannot_match(cfg):
    """A ZOH zero outside the unit circle would make F unstable: refused, naming the key."""
    from sea_control.dob import zoh_matched_filters
    nominal = NominalPlant(num=np.array([-1.0, 1.0]), den=np.array([1.0, 3.0, 3.0, 1.0]))
    with pytest.raises(ValueError, match="dob.form zoh_previous_torque"):
        zoh_matched_filters(nominal, butterworth2(150.0)[1], 1e-3)


def test_dob_forms_writes_its_keys_and_refuses_bad_arguments(tmp_path, capsys):
    from sea_sim.analysis import dob_forms
    assert dob_forms.main(["--forms", "tustin", "--out", str(tmp_path)]) == 2
    assert "--forms: unknown form(s) tustin" in capsys.readouterr().err
    assert dob_forms.main(["--samples", "0", "--out", str(tmp_path)]) == 2
    assert dob_forms.main(["--forms", "current_torque", "--samples", "2", "--no-table3",
                           "--grid-points", "60", "--jobs", "1", "--no-progress",
                           "--q1-scan", "10", "150", "--out", str(tmp_path)]) == 0
    import json
    doc = json.loads((tmp_path / "dob_forms.json").read_text())
    entry = doc["forms"]["current_torque"]
    assert set(entry) == {"nominal", "link_inertia_scan", "sweep_plants", "q1_scan"}
    assert set(entry["q1_scan"]) == {"10", "150"}
    assert set(entry["q1_scan"]["10"]["mpc_dob"]) == {
        "as_drawn_unstable_share", "no_extra_delay_unstable_share",
        "one_sample_delay_unstable_share", "nominal_one_sample_gain_margin_db",
        "nominal_one_sample_phase_margin_deg", "nominal_one_sample_sensitivity_peak_db"}
    assert doc["sweep_config"]["samples"] == 2
    assert doc["engine"] == "batch" and doc["cpu_s"] >= 0.0
    assert doc["wall_s"] > 0.0 and doc["runs"] == 0 and doc["cpu_s_per_run"] is None  # --no-table3
    for mode in ("mpc_dob", "ff_pid_dob"):
        s = entry["sweep_plants"][mode]
        assert s["no_extra_delay"]["plants"] == 2
        assert {"unstable_share", "worst_gain_margin_db", "worst_phase_margin_deg",
                "worst_sensitivity_peak_db"} <= set(s["one_sample_delay"])
        # one extra sample costs gain margin on the nominal plant
        nominal = entry["nominal"][mode]
        assert nominal["one_sample_delay"]["gain_margin_db"] \
            < nominal["no_extra_delay"]["gain_margin_db"]
    # --merge joins runs of one form each; a different sweep set-up is refused
    other = dict(doc, forms={"zoh_previous_torque": entry})
    (tmp_path / "b.json").write_text(json.dumps(other))
    merged = tmp_path / "merged"
    assert dob_forms.main(["--merge", str(tmp_path / "dob_forms.json"), str(tmp_path / "b.json"),
                           "--out", str(merged)]) == 0
    both = json.loads((merged / "dob_forms.json").read_text())
    assert set(both["forms"]) == {"current_torque", "zoh_previous_torque"}
    assert both["runs"] == 0 and both["cpu_s_per_run"] is None
    (tmp_path / "c.json").write_text(json.dumps(dict(other, grid_points=7)))
    assert dob_forms.main(["--merge", str(tmp_path / "dob_forms.json"), str(tmp_path / "c.json"),
                           "--out", str(merged)]) == 2
    assert "'grid_points' differs" in capsys.readouterr().err
    assert dob_forms.main(["--q1-scan", "600", "--out", str(tmp_path)]) == 2
    assert "--q1-scan 600:" in capsys.readouterr().err


def test_dob_forms_counts_its_closed_loop_runs(tmp_path):
    """Table III's runs of a form (all rows x the paper's modes) are its runs; the CPU
    per run is the whole command's CPU over them."""
    import json
    from sea_control.force_controller import PAPER_MODES
    from sea_control.scenario import list_scenarios
    from sea_sim.analysis import dob_forms
    assert dob_forms.main(["--forms", "current_torque", "--samples", "1", "--grid-points",
                           "60", "--jobs", "1", "--no-progress", "--q1-scan", "150",
                           "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "dob_forms.json").read_text())
    assert doc["runs"] == len(list_scenarios()) * len(PAPER_MODES)
    assert doc["cpu_s_per_run"] == pytest.approx(doc["cpu_s"] / doc["runs"], abs=0.01)


def test_q1_scan_a_cutoff_below_the_heavy_links_resonance_keeps_it_stable(cfg, scenario):
    """J_l x 2 (resonance ~46 Hz): with the paper's 150 Hz the DOB loops are unstable
    with one extra sample; at 10 Hz every case is stable."""
    from sea_sim.analysis import dob_forms
    from sea_sim.analysis.perturbed import Perturbation
    heavy = [Perturbation(link_inertia_scale=2.0, extra_delay_samples=1)]
    scan = dob_forms.q1_scan(cfg, heavy, scenario("1"), (10.0, 150.0), grid_points=60)
    for mode in ("mpc_dob", "ff_pid_dob"):
        assert scan["150"][mode]["one_sample_delay_unstable_share"] == 1.0
        assert scan["150"][mode]["as_drawn_unstable_share"] == 1.0
        assert all(scan["10"][mode][f"{k}_unstable_share"] == 0.0
                   for k in ("as_drawn", "no_extra_delay", "one_sample_delay"))
        # the nominal margins it is bought with: more gain margin, not less
        assert scan["10"][mode]["nominal_one_sample_gain_margin_db"] \
            > scan["150"][mode]["nominal_one_sample_gain_margin_db"]
