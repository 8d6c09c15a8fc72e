# Disturbance observer (DOB) output for sample k (SI units).
std_msgs/Header header
uint64 seq                     # sample index k
uint32 run_id                  # run epoch of the ActuatorState this estimate comes from
float64 disturbance_torque     # d_hat [Nm], input-equivalent, motor side
bool valid                     # false while the observer is not (yet) valid
