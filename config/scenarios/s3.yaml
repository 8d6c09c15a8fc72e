# Scenario 3: 1 Hz sine force reference (6.28 rad/s), step disturbances D_l (3.5 s) and D_s (6.5 s).
scenario:
  name: "3"
  description: sine reference, step disturbances
  duration_s: 10.0
  reference: {shape: sine, amplitude_nm: 10.0, frequency_hz: 1.0}
  link_disturbance: {shape: step, amplitude_nm: 1.0, start_s: 3.5}
  spring_disturbance: {shape: step, amplitude_nm: 1.0, start_s: 6.5}
  gravity: true
  link_inertia_scale: 1.0
  link_damping_scale: 1.0
