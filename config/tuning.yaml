# Automatic tuning (python -m sea_sim.analysis.tuning): per mode, the free
# parameters below are chosen to minimise the robust objective (below) over
# perturbed plants, or with robust.objective: nominal the weighted mean RMS
# force error over the training scenarios, subject to the margin constraints.
# The start point is config/sea.yaml (the paper's Table II values). The
# training / held_out scenarios are reported, start vs tuned, either way.
tuning:
  training:                      # Table III row -> weight in the objective
    "1": 1.0                     # square reference, step disturbances
    "3": 1.0                     # sine reference, step disturbances
    "5.3": 1.0                   # square, plant J_l x 1.5
    "6.1": 1.0                   # square, plant B_l x 0.75
  held_out: ["2", "4", "5.1", "5.2", "6.2"]   # reported, never optimised on
  duration_s: null               # shorten every scenario [s] (null: the scenario's own 10 s)

  # The robust objective (RobustTuningParams in sea_sim/sea_sim/analysis/tuning.py):
  # the nominal plant plus `plants` seeded draws from the ranges of
  # config/sweep.yaml, each with and without the extra sample of delay
  # (constraints.with_extra_delay), each running `scenarios` for duration_s. The
  # margin constraints must hold on every one of these plants; the objective is
  # the CVaR (mean of the worst cvar_share of the runs) or the worst case of their
  # RMS. objective: nominal tunes on the nominal plant only (training above).
  # Held-out plants (their own seed) are only reported.
  robust:
    objective: cvar              # nominal | worst_case | cvar
    cvar_share: 0.25             # cvar: the worst quarter of the runs
    plants: 3                    # perturbed training plants beside the nominal one
    seed: 11                     # not the sweep's seed: its plants stay unseen
    scenarios: ["1"]             # square reference with step disturbances
    duration_s: 2.0              # one period of the square wave: both edges
    # linear stability only (no run, no margins), with and without the extra sample, on
    # this many draws of `seed` (the first `plants` are the training plants): the heavy
    # links that fail with the extra sample are too rare to be among 3 draws
    stability_plants: 100
    held_out_plants: 10
    held_out_seed: 12
    # margins on each perturbed plant, with and without the extra sample: a modulus
    # margin of 0.25 (|S| <= 12 dB) and the gain and phase margins it implies
    # (1 / 0.75 = 2.5 dB, 2 asin(0.125) = 14 deg). The nominal plant's 6 dB / 30 deg /
    # 6 dB on every plant is out of reach (docs/analysis.md, worst-case tuning).
    plant_min_gain_margin_db: 2.5
    plant_min_phase_margin_deg: 14.0
    plant_max_sensitivity_peak_db: 12.0

  constraints:                   # on the linear loop around the nominal plant (frequency.py)
    min_gain_margin_db: 6.0
    min_phase_margin_deg: 30.0
    max_sensitivity_peak_db: 6.0 # |S| peak: distance of L to -1 at least 0.5
    with_extra_delay: true       # must also hold with one extra sample (separate nodes)
    force_bound_nm: 100.0        # a training run above this |force| is unstable: rejected

  optimizer:
    method: differential_evolution   # differential_evolution (global, seeded) | nelder_mead (local)
    seed: 7
    max_evaluations: 150         # objective evaluations, each runs every robust run (or with
                                 # objective nominal every training scenario: 120 was used);
                                 # 150: 3-6 min per mode on an idle 2-core host
                                 # (differential_evolution: whole generations, at least one)
    popsize: 3                   # differential_evolution: population = popsize x parameters
                                 # (objective nominal: 4 was used)
    workers: 2                   # differential_evolution: parallel evaluations (cores)

  # Free parameters per mode: section.key of config/sea.yaml -> search range;
  # scale log searches log10(value). Q1's cut-off reaches down to 5 Hz: below the
  # resonance of the heaviest link the DOB's loop keeps its margins on every plant
  # (docs/robust-loops.md, "Q1's cut-off"). Only the W_e / W_u ratio matters to the
  # MPC's argmin, and only the disturbance / measurement variance ratio to its
  # Kalman gain, so W_e and the measurement variance stay fixed.
  modes:
    mpc_dob:
      mpc.input_weight: {low: 1.0e-4, high: 0.3, scale: log}
      mpc.estimator_disturbance_variance: {low: 1.0e-6, high: 10.0, scale: log}
      dob.q1_cutoff_hz: {low: 5.0, high: 300.0, scale: log}
    ff_pid_dob:
      ff_pid.kp: {low: 0.3, high: 3000.0, scale: log}
      ff_pid.ki: {low: 0.01, high: 10000.0, scale: log}
      ff_pid.kd: {low: 0.005, high: 5.0, scale: log}
      ff_pid.q2_cutoff_hz: {low: 10.0, high: 150.0, scale: log}
      dob.q1_cutoff_hz: {low: 5.0, high: 300.0, scale: log}
    mpc:
      mpc.input_weight: {low: 1.0e-4, high: 0.3, scale: log}
      mpc.estimator_disturbance_variance: {low: 1.0e-6, high: 10.0, scale: log}
