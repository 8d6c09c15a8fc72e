# Identification excitation: a multisine on the motor torque, open loop (sea_control.sysid).
# Not a Table III scenario (no force reference): `sysid` fits the recorded run,
# `make sysid` runs it on the simulator (docs/identification.md).
excitation:
  name: multisine
  description: 60 log-spaced sines, 0.1-200 Hz, 0.5 N m peak motor torque, 4 periods
  signal: multisine           # multisine | prbs | chirp
  amplitude_nm: 0.5           # peak motor torque [N m] (Table I: about 11 N m peak spring torque)
  f_min_hz: 0.1               # lowest line [Hz]: the multisine's period is 1 / f_min_hz = 10 s
  f_max_hz: 200.0             # highest line [Hz] (the resonance is near 66 Hz)
  duration_s: 40.0            # record length [s]: four periods
  lines: 60                   # sines, log-spaced on the grid k f_min_hz (duplicates merge)
  ramp_s: 0.5                 # linear fade-in and fade-out [s]
  seed: 1                     # seed of the random phases
