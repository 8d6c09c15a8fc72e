# Scenario 2: square-wave force reference, 1 Hz sinusoidal disturbances on link and spring.
scenario:
  name: "2"
  description: square reference, sine disturbances
  duration_s: 10.0
  reference: {shape: square, amplitude_nm: 10.0, period_s: 2.0}
  link_disturbance: {shape: sine, amplitude_nm: 1.0, frequency_hz: 1.0}
  spring_disturbance: {shape: sine, amplitude_nm: 1.0, frequency_hz: 1.0}
  gravity: true
  link_inertia_scale: 1.0
  link_damping_scale: 1.0
