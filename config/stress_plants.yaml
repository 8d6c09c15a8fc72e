# Stress plants beside Table III's rows (python -m sea_sim.paper.table3 --stress):
# each plant runs every scenario below under every mode, beside the nominal plant,
# and reports the RMS force error of each window_s window, so that a loop that
# rings (a burst, or a steady oscillation) shows up in the window where it does.
# The controllers always keep the nominal model of config/sea.yaml; only the
# simulated plant and its sensor change (sea_sim/sea_sim/analysis/perturbed.py).
# Keys and bounds: StressPlantParams / StressParams in sea_sim/sea_sim/paper/stress.py;
# a key a plant leaves out is nominal (scale 1.0, no noise, no extra delay).
stress:
  scenarios: ["1", "3"]          # Table III rows: square and sine, both with step disturbances
  modes: [mpc, mpc_dob, ff_pid_dob]
  window_s: 2.0                  # one period of the square reference
  force_bound_nm: 100.0          # |K_nom theta_d| above this: stopped, diverged

  # window_rms_tolerance: the target; every window's RMS at most (1 + this) x
  # the same mode's, scenario's and window's RMS on the nominal plant.
  plants:
    link_inertia_x2:     {link_inertia_scale: 2.0, window_rms_tolerance: 0.20}
    link_inertia_x0.5:   {link_inertia_scale: 0.5, window_rms_tolerance: 0.25}
    link_damping_x0.5:   {link_damping_scale: 0.5, window_rms_tolerance: 0.25}
    link_damping_x2:     {link_damping_scale: 2.0, window_rms_tolerance: 0.25}
    spring_stiffness_x0.8: {spring_stiffness_scale: 0.8, window_rms_tolerance: 0.25}
    extra_delay_1:       {extra_delay_samples: 1, window_rms_tolerance: 0.25}
    deflection_noise:    # 2e-5 rad = 0.1 N m at K = 5000 N m/rad, the sweep's largest
      {deflection_noise_std_rad: 2.0e-5, noise_seed: 1, window_rms_tolerance: 0.25}
