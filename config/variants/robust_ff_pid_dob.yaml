# FF+PID+DOB tuned for the plants it may meet, not for the nominal one: the robust
# tuner (docs/analysis.md, "Worst-case tuning"; tuning.robust of config/tuning.yaml)
# over seeded draws from config/sweep.yaml's ranges, each with and without the extra
# sample of delay, a stable linear loop required on 100 of them. Reported on plants it
# never saw: the sweep's 200 (linearly unstable 12 -> 0) and 20 held-out runs (1 -> 0
# unstable, mean RMS 1.345 -> 1.097 N m). Rounded to 4 digits from
#   scripts/run.sh python -m sea_sim.analysis.tuning --modes ff_pid_dob --budget 150
# (2026-12-22). Q1 sits below the resonance of the heaviest link (docs/robust-loops.md,
# "Q1's cut-off"); MPC+DOB has no such point (its tuned Q1 costs it tracking).
# Layered on sea.yaml, never complete by itself:
#   load_layered([config/sea.yaml, config/variants/robust_ff_pid_dob.yaml])
#   --params-file config/sea.yaml --params-file config/variants/robust_ff_pid_dob.yaml
/**:
  ros__parameters:
    dob:
      q1_cutoff_hz: 15.04
    ff_pid:
      kp: 173.8
      ki: 2296.0
      kd: 2.194
      q2_cutoff_hz: 61.69
    safety:
      # the estimate is flagged invalid for about Q1's 2 % settling time after a
      # (re)start: 4 / (0.707 x 2 pi x 15 Hz) = 60 ms
      dob_warmup_s: 0.06
