# Scenario 4: 1 Hz sine force reference, 1 Hz sinusoidal disturbances.
scenario:
  name: "4"
  description: sine reference, sine disturbances
  duration_s: 10.0
  reference: {shape: sine, amplitude_nm: 10.0, frequency_hz: 1.0}
  link_disturbance: {shape: sine, amplitude_nm: 1.0, frequency_hz: 1.0}
  spring_disturbance: {shape: sine, amplitude_nm: 1.0, frequency_hz: 1.0}
  gravity: true
  link_inertia_scale: 1.0
  link_damping_scale: 1.0
