# Scenario 6.1: square-wave force reference, no external disturbance, plant B_l_x0.75
# (plant only: the controllers keep the nominal model). Labels follow Table III.
scenario:
  name: "6.1"
  description: square reference, no disturbance, plant B_l_x0.75
  duration_s: 10.0
  reference: {shape: square, amplitude_nm: 10.0, period_s: 2.0}
  link_disturbance: {shape: none}
  spring_disturbance: {shape: none}
  gravity: true
  link_inertia_scale: 1.0
  link_damping_scale: 0.75
