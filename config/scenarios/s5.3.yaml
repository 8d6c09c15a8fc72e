# Scenario 5.3: square-wave force reference, no external disturbance, plant J_l_x1.5
# (plant only: the controllers keep the nominal model). Labels follow Table III.
scenario:
  name: "5.3"
  description: square reference, no disturbance, plant J_l_x1.5
  duration_s: 10.0
  reference: {shape: square, amplitude_nm: 10.0, period_s: 2.0}
  link_disturbance: {shape: none}
  spring_disturbance: {shape: none}
  gravity: true
  link_inertia_scale: 1.5
  link_damping_scale: 1.0
