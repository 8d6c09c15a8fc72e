# Automatic tuning (python -m sea_sim.analysis.tuning): per mode, the free
# parameters below are chosen to minimise the weighted mean RMS force error
# over the training scenarios, subject to the margin constraints. The start
# point is config/sea.yaml (the paper's Table II values).
tuning:
  training:                      # Table III row -> weight in the objective
    "1": 1.0                     # square reference, step disturbances
    "3": 1.0                     # sine reference, step disturbances
    "5.3": 1.0                   # square, plant J_l x 1.5
    "6.1": 1.0                   # square, plant B_l x 0.75
  held_out: ["2", "4", "5.1", "5.2", "6.2"]   # reported, never optimised on
  duration_s: null               # shorten every scenario [s] (null: the scenario's own 10 s)

  constraints:                   # on the linear loop around the nominal plant (frequency.py)
    min_gain_margin_db: 6.0
    min_phase_margin_deg: 30.0
    max_sensitivity_peak_db: 6.0 # |S| peak: distance of L to -1 at least 0.5
    with_extra_delay: true       # must also hold with one extra sample (separate nodes)
    force_bound_nm: 100.0        # a training run above this |force| is unstable: rejected

  optimizer:
    method: differential_evolution   # differential_evolution (global, seeded) | nelder_mead (local)
    seed: 7
    max_evaluations: 120         # objective evaluations, each runs every training scenario
                                 # (differential_evolution: whole generations, at least one)
    popsize: 4                   # differential_evolution: population = popsize x parameters
    workers: 2                   # differential_evolution: parallel evaluations (cores)

  # Free parameters per mode: section.key of config/sea.yaml -> search range;
  # scale log searches log10(value). Only the W_e / W_u ratio matters to the
  # MPC's argmin, and only the disturbance / measurement variance ratio to its
  # Kalman gain, so W_e and the measurement variance stay fixed.
  modes:
    mpc_dob:
      mpc.input_weight: {low: 1.0e-4, high: 0.3, scale: log}
      mpc.estimator_disturbance_variance: {low: 1.0e-6, high: 10.0, scale: log}
      dob.q1_cutoff_hz: {low: 40.0, high: 300.0, scale: log}
    ff_pid_dob:
      ff_pid.kp: {low: 0.3, high: 3000.0, scale: log}
      ff_pid.ki: {low: 0.01, high: 10000.0, scale: log}
      ff_pid.kd: {low: 0.005, high: 5.0, scale: log}
      ff_pid.q2_cutoff_hz: {low: 10.0, high: 150.0, scale: log}
      dob.q1_cutoff_hz: {low: 40.0, high: 300.0, scale: log}
    mpc:
      mpc.input_weight: {low: 1.0e-4, high: 0.3, scale: log}
      mpc.estimator_disturbance_variance: {low: 1.0e-6, high: 10.0, scale: log}
