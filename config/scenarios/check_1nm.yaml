# A first run on hardware: a low-amplitude sine (1 N m peak at 0.5 Hz for 20 s) and
# no disturbance, the robot launch's default scenario. A sign or scale error shows
# at 1 N m, not at Table III's 10 N m square wave. The disturbances act only in the
# simulator.
scenario:
  name: check_1nm
  description: first-run check, 1 N m sine at 0.5 Hz
  duration_s: 20.0
  reference: {shape: sine, amplitude_nm: 1.0, frequency_hz: 0.5}
  link_disturbance: {shape: none}
  spring_disturbance: {shape: none}
  gravity: true
  link_inertia_scale: 1.0
  link_damping_scale: 1.0
