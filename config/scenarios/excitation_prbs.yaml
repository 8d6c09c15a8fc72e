# Identification excitation: a PRBS on the motor torque, open loop (sea_control.sysid).
# Not a Table III scenario (no force reference); see docs/identification.md.
excitation:
  name: prbs
  description: maximum-length binary sequence, +-0.3 N m, band 0.1-200 Hz
  signal: prbs
  amplitude_nm: 0.3           # +- motor torque [N m]
  f_min_hz: 0.1               # one sequence lasts at least 1 / f_min_hz
  f_max_hz: 200.0             # the clock: the fastest whose band (0.4 of it) reaches this
  duration_s: 40.0
  ramp_s: 0.0
  seed: 1
