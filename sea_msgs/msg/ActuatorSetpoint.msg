# A setpoint from an application, sent at its own rate (1 Hz to 1 kHz),
# asynchronous to the 1 kHz loop (SI units). The controller takes it with
# reference_source: setpoint on ~/setpoint; its age is judged by when it arrived.
uint8 MODE_FORCE=0             # track spring_torque
uint8 MODE_IMPEDANCE=1         # a virtual spring-damper on the link, spring_torque its feed-forward
uint8 MODE_TRANSPARENT=2       # zero spring torque: the link moves freely (the other fields unused)

std_msgs/Header header         # stamp: the time the value is for (the sender's clock; times linear extrapolation; 0: by arrival)
uint8 mode                     # MODE_FORCE, MODE_IMPEDANCE or MODE_TRANSPARENT
float64 spring_torque          # desired spring torque [N m] (impedance: the feed-forward)
float64 link_angle             # impedance: desired link angle theta_d [rad]
float64 link_velocity          # impedance: desired link velocity omega_d [rad/s]
float64 stiffness              # impedance: K_v [N m/rad], 0 .. safety.setpoint_max_stiffness_share x K
float64 damping                # impedance: D_v [N m s/rad], 0 .. safety.setpoint_max_damping_nm_s_per_rad
