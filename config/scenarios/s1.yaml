# Scenario 1: square-wave force reference, step disturbances D_l (3.5 s) and D_s (6.5 s).
scenario:
  name: "1"
  description: square reference, step disturbances
  duration_s: 10.0
  reference: {shape: square, amplitude_nm: 10.0, period_s: 2.0}
  link_disturbance: {shape: step, amplitude_nm: 1.0, start_s: 3.5}
  spring_disturbance: {shape: step, amplitude_nm: 1.0, start_s: 6.5}
  gravity: true
  link_inertia_scale: 1.0
  link_damping_scale: 1.0
