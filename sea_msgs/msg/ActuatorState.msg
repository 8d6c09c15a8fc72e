# Measured state of one series elastic actuator at sample k (SI units).

# status bit flags (field `status`)
uint8 STATUS_OK=0
uint8 STATUS_STALE_COMMAND=1   # no command within the timeout: zero torque applied
uint8 STATUS_FAULT=2           # drive / bus fault
uint8 STATUS_INVALID=4         # measurement not valid

std_msgs/Header header
uint64 seq                     # sample index k
uint32 run_id                  # run epoch: a new value each time the plant or driver (re)starts a run; 0 = none
float64 deflection             # spring deflection theta_d [rad]
float64 spring_torque          # spring torque K*theta_d [Nm]
float64 motor_angle            # motor angle [rad], motor side (before the gear)
float64 motor_velocity         # motor angular velocity [rad/s], motor side
float64 link_angle             # link (output) angle [rad]
float64 link_velocity          # link (output) angular velocity [rad/s]
float64 applied_motor_torque   # motor torque actually applied during the period that ended at this sample [Nm]
uint64 answered_command_seq    # seq of the MotorTorqueCommand that produced applied_motor_torque
bool valid                     # false: do not use this sample
uint8 status                   # bit set of STATUS_* (0 = STATUS_OK)
# the controller followed (last: a reader built before it still decodes the fields above)
string controller_id           # its MotorTorqueCommand.controller_id, adopted at arming; empty: none (not armed, or the run closed)
