# Robustness sweep (python -m sea_sim.analysis.sweep): each mode over plant,
# sensor and delay variations. The controllers always keep the nominal model of
# config/sea.yaml; only the simulated plant and its sensor change.
sweep:
  scenario: "1"                  # Table III row to run (its own J_l/B_l scales also apply)
  duration_s: 10.0               # run length [s] (null: the scenario's own)
  modes: [mpc, mpc_dob, ff_pid_dob]
  method: monte_carlo            # monte_carlo: `samples` seeded draws | grid: every combination
  samples: 200                   # Monte-Carlo draws (grid: ignored)
  seed: 2024                     # Monte-Carlo and noise seed: same seed, same samples

  # One entry per varied quantity (the rest stay nominal). Scales multiply the
  # nominal value. distribution: uniform | log_uniform (low, high) | choice
  # (values, drawn with equal probability) | fixed (value). `values` is also
  # the grid for method: grid.
  parameters:
    link_inertia_scale:          # J_l: payload on the link
      {distribution: log_uniform, low: 0.5, high: 2.0, values: [0.5, 1.0, 2.0]}
    link_damping_scale:          # B_l
      {distribution: log_uniform, low: 0.5, high: 2.0, values: [0.5, 1.0, 2.0]}
    spring_stiffness_scale:      # K: spring tolerance (force still read as K_nom theta_d)
      {distribution: uniform, low: 0.8, high: 1.2, values: [0.8, 1.2]}
    motor_inertia_scale:         # J_m: rotor + gear inertia reflected to the motor
      {distribution: log_uniform, low: 0.8, high: 1.25, values: [0.8, 1.25]}
    motor_damping_scale:         # B_m: motor and gear viscous friction (poorly known)
      {distribution: log_uniform, low: 0.5, high: 4.0, values: [0.5, 4.0]}
    deflection_noise_std_rad:    # white noise on the measured deflection [rad];
      {distribution: uniform, low: 0.0, high: 2.0e-5, values: [0.0, 2.0e-5]}  # 2e-5 rad = 0.1 N m
    extra_delay_samples:         # command applied one sample late (separate nodes)
      {distribution: choice, values: [0, 1]}

  unstable:                      # a run is unstable if any of:
    rms_nm: 5.0                  # RMS error above this [N m] (half the 10 N m reference amplitude)
    force_bound_nm: 100.0        # |K_nom theta_d| ever above this [N m] (run stopped), or non-finite
